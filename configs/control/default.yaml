# @package _global_
# The controller and the safety supervisor of `depthnet simulate` (the group `control`; the
# ground station's flags are the same settings: docs/tracking.md). Every value here is null:
# the default is the dataclass field's, written once in depthnet/follow/controller.py
# (ControllerConfig) and depthnet/follow/safety.py (SafetyConfig); `depthnet simulate --cfg job`
# shows the keys, docs/simulation.md the defaults. Set a key to override it, e.g.
# controller.d_desired=0.5 safety.max_speed=0.3. One validation (depthnet/follow/config.py) checks
# both groups: a bad value is `depthnet simulate: error: KEY: ...`, exit status 2.

controller:              # depthnet.follow.controller.ControllerConfig (the paper's P-type controller)
  preset: default        # default (settles at d_desired) | paper (the printed o_desired = [D, D]: settles at sqrt(2) D)
  k_psi: null            # yaw gain K_psi
  k_p: null              # position gain K_p
  d_desired: null        # m, the stand-off distance
  offset: null           # standoff | paper | bearing | [x, y]
  detect_threshold: null # detections to enter TRACK
  lost_threshold: null   # misses to go back to SEARCH
  search_yaw_deg: null   # deg, one search rotation
  search_wait_s: null    # s between search rotations
  iou_keep: null         # IoU that keeps the last target
  frame: null            # map (odometry: the simulator's pose) | body
  follow_ids: null       # follow one track id (null: true when the tracker runs, sim.tracker)
  id_memory: null        # steps a lost target's id stays wanted (null: the tracker's track_buffer)
  # the target policy is the top-level key `target` (the ground station's --target)

safety:                  # depthnet.follow.safety.SafetyConfig (the supervisor between controller and drone)
  max_speed: null        # m/s, the fastest setpoint; a position setpoint at most max_speed x 1 s away
  max_yaw_rate: null     # deg/s
  min_distance: null     # m, horizontal, drone centre to the estimated person
  geofence: null         # m around the start pose
  distance_jump: null    # m between two frames of the same target: yaw only
  obstacle_distance: null  # m, no motion towards a nearer depth point
  blind_speed: null      # m/s outside the camera's field of view
  lost_land_s: null      # s without a target: land
  frame_timeout_s: null  # s without a frame: hold
  link_land_s: null      # s without a frame: land
  tau_s: null            # s, the velocity law's position time constant
  tau_yaw_s: null        # s, its yaw time constant
  guard_tau_s: null      # s, the barriers' time constant (min_distance, obstacle)
  obstacle_band: null    # m above and below the camera where a depth point is an obstacle
  obstacle_memory_s: null  # s an obstacle point out of view is remembered
