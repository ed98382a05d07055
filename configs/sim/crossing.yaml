# Two people: the target stands 3 m ahead; from 6 s on a second person walks back and forth
# between the drone and its target, hiding it for a moment at each crossing
# (depthnet.sim.people; the goal: no identity switch, no time spent following the wrong person).
defaults:
  - paper
  - _self_

name: crossing
duration_s: 24.0
pedestrian:
  start: [5.5, 2.5]        # 3 m straight ahead of the drone's start
people:
  - start: [4.6, 0.8]
    speed: 0.8
    waypoints: [[4.6, 4.4]]
    loop: true
    start_time_s: 6.0
boxes:
  min_visible: 0.35        # a sliver of a hidden person gives no box
