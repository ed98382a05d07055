"""Flight records: every step of a run in one MCAP file of ROS 2 messages, read back and replayed.

- `writer`: `FlightRecorder`, `open_record` (the topics and metadata records);
- `reader`: `read_record`;
- `replay`: ``depthnet replay`` (the follow core re-run on a record, commands compared);
- `sim`: the simulator's observer writing a record;
- `session`: SIGTERM as Ctrl-C, so a record is finished whichever stops a run.

Needs the ``[view]`` extra (mcap, mcap-ros2-support); importing this package alone does not.
"""
