"""Drone adapters: the one interface between the ground station's safety supervisor and a vehicle.

``depthnet ground-station --drone URL`` opens one by its URL scheme (`open_drone`):
``none`` (compute and record, send nothing), ``udp://HOST:PORT`` (the project's JSON datagrams),
``mavlink:CONNECTION`` (PX4 / ArduPilot over pymavlink) and ``tello://HOST[:PORT]`` (the Tello SDK
text protocol; its video: `depthnet.station.tello_video.tello_source`). docs/flying.md is the
user's guide. Where to add a drone: a module here with a `DroneAdapter` subclass, registered
with `register` under its URL scheme.
"""

from depthnet.drone.base import DRONES, DroneAdapter, DroneError, NoDrone, clamp_command, open_drone, register

__all__ = ["DRONES", "DroneAdapter", "DroneError", "NoDrone", "clamp_command", "open_drone", "register"]
