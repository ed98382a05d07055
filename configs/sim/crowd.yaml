# Three people: the target stands 3 m ahead between two bystanders, then walks left behind a
# screen, out of the drone's view, and comes back out beyond it; one bystander walks behind
# the others. The drone goes to SEARCH while the target is hidden and must re-acquire the same
# person, not the nearest bystander (depthnet.sim.people).
defaults:
  - paper
  - _self_

name: crowd
duration_s: 30.0
room:
  furniture:
    - {x: [7.3, 8.0], y: [2.5, 4.5], height: 1.8, kind: cabinet}
    - {x: [5.8, 7.2], y: [7.4, 8.0], height: 0.9, kind: sideboard}
    - {x: [0.6, 1.8], y: [6.6, 7.6], height: 0.75, kind: table}
    - {x: [0.0, 0.5], y: [0.5, 2.0], height: 1.2, kind: shelf}
    - {x: [4.7, 4.9], y: [3.0, 4.2], height: 2.0, kind: screen}
pedestrian:
  start: [5.5, 2.5]
  speed: 0.8
  waypoints: [[5.5, 5.6]]
  start_time_s: 10.0
people:
  - start: [6.0, 1.4]      # stands right of the target
  - start: [6.6, 4.0]
    speed: 0.4
    waypoints: [[6.6, 1.2]]
    loop: true
    start_time_s: 4.0
boxes:
  min_visible: 0.35
