# The odometry gives no pose twice while the drone follows a walking pedestrian (an EKF that lost
# its position): for 1.5 s from t = 10 s, and from t = 14 s on. The supervisor holds the drone at
# once each time (odometry_lost_hold), flies on when the pose is back, and lands it
# safety.link_land_s (5 s) into the second gap.
defaults:
  - walking
  - _self_

name: odometry
duration_s: 22.0
drone:
  odometry_gaps: [[10.0, 11.5], [14.0, 22.0]]
