# The detector sees nothing from t = 10 s on: the controller searches (45 deg turns), and the
# safety supervisor lands the drone safety.lost_land_s (30 s) after the last detection.
defaults:
  - paper
  - _self_

name: blackout
duration_s: 44.0
detection:
  blackouts: [[10.0, 1000.0]]
