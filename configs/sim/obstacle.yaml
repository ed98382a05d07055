# A pillar (0.3 x 0.3 m, floor to ceiling) on the drone's way to its stand-off point: the depth
# map shows it, the supervisor removes the motion towards it nearer than safety.obstacle_distance
# (0.8 m); the drone slides past or stops, never closer than 0.5 m.
defaults:
  - paper
  - _self_

name: obstacle
duration_s: 20.0
pedestrian:
  start: [7.0, 4.0]
  heading_deg: 180.0
drone:
  start: [1.5, 4.0]
  yaw_deg: 0.0
room:
  furniture:
    - {x: [7.3, 8.0], y: [2.5, 4.5], height: 1.8, kind: cabinet}
    - {x: [0.6, 1.8], y: [6.6, 7.6], height: 0.75, kind: table}
    - {x: [3.3, 3.6], y: [4.1, 4.4], height: 2.8, kind: pillar}
