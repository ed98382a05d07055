"""The follow core: what the ground station and the simulator share to follow a person.

Pure computation on numpy arrays (numpy and the standard library; scipy where a module says so),
importable without torch, OpenCV, ONNX Runtime, OpenVINO, hydra or matplotlib:

- `types`: the target's types (`Detection`, `Measurement`, `VelocityCommand`, `Telemetry`) and
  `iou`, `wrap_angle`;
- `measure`: the one measurement of a box in a depth map (read-out, correction, D_XY, bearing);
- `correction`: the linear correction of read-out distances [Part 2 §2.3, eq. 3];
- `controller`: the P-type tracking controller with its SEARCH / TRACK counters [Part 2 §2.5, §3.1].

Where to add a read-out: `depthnet.distance.READOUTS`; a safety rule or a tracker: a module here.
"""
