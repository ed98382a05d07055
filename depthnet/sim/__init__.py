"""Closed-loop simulation of the pedestrian-following drone (``depthnet simulate``).

The loop of [Part 2 §2.5 and §3] closed on the built-in renderer: the drone's
camera view of a room with a pedestrian -> boxes (the renderer's, or a YOLO detector's) -> depth
(the true depth, or a network's) -> read-out -> the P-type tracking controller -> planar drone
dynamics. Modules:

- `depthnet.sim.world`: the room and the pedestrian's path (`RoomConfig`, `PedestrianConfig`,
  `World`);
- `depthnet.sim.drone`: first-order-lag dynamics with rate limits and disturbances
  (`DroneConfig`, `DisturbanceConfig`, `Drone`);
- `depthnet.sim.loop`: one control step and the run (`SimConfig`, `Simulation`, `OracleDepth`,
  `ModelDepth`);
- `depthnet.sim.metrics`: the run's summary (`summarize`, `SUMMARY_KEYS`);
- `depthnet.sim.figures`: trajectory, distance, bearing / yaw and mode figures (matplotlib);
- `depthnet.sim.cli`: the hydra task `main(cfg)` (configs/simulate.yaml, scenarios configs/sim/).

Torch-free unless a checkpoint is loaded as the depth model. Description: docs/simulation.md.
"""

from depthnet.sim.drone import DisturbanceConfig, Drone, DroneConfig
from depthnet.sim.loop import DetectionConfig, ModelDepth, OracleDepth, SimConfig, Simulation
from depthnet.sim.metrics import SUMMARY_KEYS, settle_distance, summarize
from depthnet.sim.world import PedestrianConfig, PedestrianPath, RoomConfig, World

__all__ = [
    "SUMMARY_KEYS",
    "DetectionConfig",
    "DisturbanceConfig",
    "Drone",
    "DroneConfig",
    "ModelDepth",
    "OracleDepth",
    "PedestrianConfig",
    "PedestrianPath",
    "RoomConfig",
    "SimConfig",
    "Simulation",
    "World",
    "settle_distance",
    "summarize",
]
