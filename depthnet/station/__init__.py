"""The ground station (torch-free): frame sources (`sources`), box streams (`boxes`, `box_stream`),
command transports (`transport`), the per-frame runner (`runner`, `pipeline`), the follow step
around it (`live`), its summary and video, and the command line (`cli`, `options`).

The measurement of a target and the controller are the follow core's (`depthnet.follow`), shared
with `depthnet simulate`. Where to add a video source: `sources`; a box stream: `box_stream`.
"""
