"""The operator's live view: a Foxglove WebSocket server (`depthnet.view.server.LiveView`) fed by
the ground station and the simulator once per step. Needs the ``[view]`` extra (foxglove-sdk);
importing this package alone does not."""
