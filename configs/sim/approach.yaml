# The pedestrian walks straight at the drone at 0.4 m/s from 4 m and stops 1.2 m from the drone's
# start: the safety supervisor keeps the drone at least safety.min_distance (1 m) from it, also
# with controller.d_desired=0.5 (the controller asks for less; the supervisor holds the line).
defaults:
  - paper
  - _self_

name: approach
duration_s: 16.0
pedestrian:
  start: [6.5, 4.0]        # 4 m ahead of the drone, in view
  heading_deg: 180.0
  speed: 0.4
  waypoints: [[3.7, 4.0]]  # 1.2 m from the drone's start
  start_time_s: 2.0
drone:
  start: [2.5, 4.0]
  yaw_deg: 0.0
