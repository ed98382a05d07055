# The frames stop for 7 s from t = 10 s (a frozen video link): the drone keeps flying its last
# setpoint, the supervisor holds it after safety.frame_timeout_s (1 s) and lands it after
# safety.link_land_s (5 s) without a frame.
defaults:
  - paper
  - _self_

name: stall
duration_s: 20.0
detection:
  stalls: [[10.0, 17.0]]
