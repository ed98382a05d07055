"""The Foxglove layout of the live view (docs/foxglove_layout.json), built with foxglove-sdk's
layout types so that its format is the SDK's own.

Left, one above the other: the camera with the annotations (boxes, track ids, distances, the
target green and thick) and the colourised depth. Right: the 3D scene (the drone and, in the
simulator, the people, map frame) above the controller's mode and command (``/control``) and the
safety report (``/safety``) as raw messages. The same layout opens a flight record
(``--record``) of the ground station or the simulator: its topics ``/camera/image`` and
``/drone/pose`` are named alike (the depth there is the 32FC1 image, coloured by the panel).

    python -m depthnet.view.layout > docs/foxglove_layout.json
"""

from __future__ import annotations

import json


def layout():
    """The layout (a `foxglove.layouts.Layout`; module docstring)."""
    import foxglove.layouts as fl

    camera = fl.ImagePanel(
        title="camera: boxes, track ids, distances (target green)",
        config=fl.ImageConfig(
            image_mode=fl.ImageModeConfig(
                image_topic="/camera/image",
                annotations={"/camera/annotations": fl.ImageAnnotationSettings(visible=True)},
            )
        ),
    )
    depth = fl.ImagePanel(
        title="depth (near red, far blue)",
        config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic="/depth/image")),
    )
    scene = fl.ThreeDeePanel(
        title="drone and people (map frame)",
        config=fl.ThreeDeeConfig(
            follow_tf="map",
            topics={
                "/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                "/drone/pose": fl.BaseRendererPoseTopicSettings(visible=True),
            },
        ),
    )
    control = fl.RawMessagesPanel(
        title="mode and command", config=fl.RawMessagesConfig(topic_path="/control", expansion="all")
    )
    safety = fl.RawMessagesPanel(
        title="safety", config=fl.RawMessagesConfig(topic_path="/safety", expansion="all")
    )
    left = fl.SplitContainer(
        direction="column", items=[fl.SplitItem(proportion=3, content=camera), fl.SplitItem(content=depth)]
    )
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=2, content=scene),
            fl.SplitItem(content=control),
            fl.SplitItem(content=safety),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=3, content=left), fl.SplitItem(proportion=2, content=right)],
        )
    )


def layout_json() -> str:
    """The layout as the indented JSON of docs/foxglove_layout.json."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")


__all__ = ["layout", "layout_json"]
