"""The ground station's optional depth video: [frame | colourised depth] side by side, with the boxes.

The video is a by-product: a writer that cannot open or write never stops the runner. It
never fails silently either: `VideoSink` counts every frame that did not reach the file
(``frames_lost``; all of them when the writer never opened, or when the file is missing or
empty after closing) and keeps the first reason (``error``), which the runner reports once
and the summary and the exit status of the CLI carry. `probe_video_writer` checks before the
first frame that OpenCV can write this container at all.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from depthnet.distance import clip_box
from depthnet.errors import OutputPathError
from depthnet.viz import colorize_depth, draw_boxes, label_scale, open_video_writer


def fourcc_for(path: str | Path) -> int:
    """MJPG for ``.avi``, mp4v for everything else (``.mp4``)."""
    return cv2.VideoWriter_fourcc(*("MJPG" if Path(path).suffix.lower() == ".avi" else "mp4v"))


def probe_video_writer(path: str | Path, fps: float = 30.0) -> None:
    """OutputPathError unless OpenCV opens a writer for `path`'s container (tested in a temporary
    folder with a tiny frame: the destination is not touched; `check_output_path` checks it)."""
    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="depthnet-video-check-") as tmp:
        probe = Path(tmp) / f"probe{path.suffix}"
        writer = cv2.VideoWriter(str(probe), fourcc_for(path), float(fps), (64, 32))
        opened = writer.isOpened()
        if opened:
            writer.write(np.zeros((32, 64, 3), np.uint8))
        writer.release()
    if not opened:
        raise OutputPathError(
            f"--video {path}: OpenCV cannot write a {path.suffix or 'suffix-less'} video here "
            "(use .mp4 for mp4v or .avi for MJPG)"
        )


class VideoSink:
    """Side-by-side [frame | depth] video, depth coloured over a fixed 0..range metres."""

    def __init__(self, path: str | Path, fps: float, depth_range: float, cmap: str = "magma") -> None:
        self.path, self.fps, self.depth_range, self.cmap = Path(path), float(fps), float(depth_range), cmap
        self.writer = None
        self.size: tuple[int, int] | None = None
        self.frames_written = 0
        self.frames_lost = 0
        self.error: str | None = None  # the first failure
        self.never_opened = False
        self.written: Path | None = None  # the file written: `path`, or its named mp4v fallback

    def _fail(self, reason: str) -> bool:
        self.frames_lost += 1
        self.error = self.error or reason
        return False

    def canvas(self, frame: np.ndarray, depth: np.ndarray, records: Sequence[dict[str, Any]]) -> np.ndarray:
        h, w = frame.shape[:2]
        shown = [
            (clip_box(r["box"], (h, w)), r) for r in records
        ]  # as measured: clipped, outside ones not drawn
        boxes = [b for b, _ in shown if b is not None]
        labels = [
            f"{r['label']} " + ("--" if r["distance"] is None else f"{r['distance']:.2f} m")
            for b, r in shown
            if b is not None
        ]
        left = draw_boxes(frame, boxes, labels) if boxes else frame
        right = colorize_depth(depth, self.depth_range, self.cmap)
        right = draw_boxes(right, boxes, labels) if boxes else right
        canvas = np.hstack([left, right])
        s, thickness = label_scale(frame.shape)  # the range label scales with the frame, as the box labels
        cv2.putText(
            canvas,
            f"0-{self.depth_range:g} m",
            (frame.shape[1] + round(13 * s), round(33 * s)),
            cv2.FONT_HERSHEY_SIMPLEX,
            s * 5 / 6,
            (255, 255, 255),
            max(1, thickness - 1),
            cv2.LINE_AA,
        )
        return canvas

    def write(self, frame: np.ndarray, depth: np.ndarray, records: Sequence[dict[str, Any]]) -> bool:
        """Add one frame; False (and the frame counted in ``frames_lost``) when it could not be written."""
        if self.never_opened:  # no retry per frame: every later frame is lost the same way
            return self._fail(self.error or "the video writer did not open")
        try:
            canvas = self.canvas(frame, depth, records)
            if self.writer is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self.size = (canvas.shape[1], canvas.shape[0])
                try:  # H.264 where OpenCV can write it, else a named mp4v file (viz)
                    self.writer, self.written = open_video_writer(self.path, self.fps, self.size)
                except OSError as e:
                    self.never_opened = True
                    return self._fail(str(e))
            if (canvas.shape[1], canvas.shape[0]) != self.size:
                canvas = cv2.resize(canvas, self.size, interpolation=cv2.INTER_AREA)
            self.writer.write(canvas)
        except (cv2.error, OSError, ValueError) as e:
            return self._fail(f"{type(e).__name__}: {e}")
        self.frames_written += 1
        return True

    def close(self) -> None:
        """Release the writer; frames written to a file that is then missing or empty count as lost."""
        if self.writer is None:
            return
        with contextlib.suppress(cv2.error):
            self.writer.release()
        self.writer = None
        target = self.written or self.path
        if self.frames_written and (not target.is_file() or target.stat().st_size == 0):
            self.frames_lost += self.frames_written
            self.error = self.error or f"{target} is missing or empty after closing the writer"
            self.frames_written = 0
