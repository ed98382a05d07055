"""Frame sources of the ground station: an image folder, a video file / camera / stream URL, synthetic rooms.

Every source yields `Frame` objects; a frame that cannot be read is delivered as a skipped
frame (``image`` None, ``skip_reason`` set) so the runner can count it. ``end_reason`` says why
a source stopped. Each frame carries its capture time (``capture_time``, `time.perf_counter`
seconds, stamped when the frame is decoded) so the runner's latency runs from capture to
publication; the folder source also records the file name.

Files, folders and recorded media read in order, one frame per request, never dropping one.
Live sources (a camera index, a stream URL whose container reports no frame count) and, with
``realtime=True``, any source played at its frame rate are wrapped by `open_source` in
`NewestFrameSource`: a reader thread keeps only the newest frame, the frames the runner had no
time for are dropped and counted.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from depthnet.errors import InputError
from depthnet.follow.types import Detection
from depthnet.runtime.frames import IMAGE_EXTENSIONS, as_bgr
from depthnet.station.boxes import DEFAULT_FPS
from depthnet.synthetic import frame_seed, render_scene

__all__ = [
    "DEFAULT_FPS",
    "IMAGE_EXTENSIONS",
    "CaptureSource",
    "FolderSource",
    "Frame",
    "FrameSource",
    "NewestFrameSource",
    "SourceError",
    "SyntheticSource",
    "as_bgr",
    "open_source",
]


class SourceError(InputError, RuntimeError):
    """The frame source cannot be opened."""


@dataclass
class Frame:
    index: int  # position in the source (skipped frames included)
    timestamp: float  # seconds
    image: np.ndarray | None  # BGR uint8 HxWx3, None when unreadable
    skip_reason: str | None = None
    detections: list[Detection] | None = None  # known boxes (synthetic source)
    gt_depth: np.ndarray | None = None
    camera: dict[str, Any] | None = None  # K, pitch_down_deg (positive down), focal (synthetic source)
    capture_time: float | None = None  # time.perf_counter() when the frame was captured / decoded
    file: str | None = None  # the image file's name (folder source)


class FrameSource:
    """Iterable of `Frame`; ``end_reason`` says why it stopped, ``fps`` the nominal frame rate."""

    name = "source"
    fps = DEFAULT_FPS
    end_reason = "end of source"

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        pass


class FolderSource(FrameSource):
    """Image files of a folder in name order; unreadable files are delivered as skipped frames."""

    def __init__(self, folder: str | Path, fps: float | None = None) -> None:
        self.folder = Path(folder)
        self.files = sorted(
            p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()
        )
        if not self.files:
            raise SourceError(f"{self.folder}: no image files ({', '.join(IMAGE_EXTENSIONS)})")
        self.fps = float(fps or DEFAULT_FPS)
        self.name = f"folder {self.folder} ({len(self.files)} images)"

    def __iter__(self) -> Iterator[Frame]:
        for i, path in enumerate(self.files):
            try:
                raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            except cv2.error:
                raw = None
            image, reason = as_bgr(raw)
            skip = None if image is not None else f"{reason}: {path.name}"
            yield Frame(i, i / self.fps, image, skip, capture_time=time.perf_counter(), file=path.name)
        self.end_reason = "end of folder"


class CaptureSource(FrameSource):
    """cv2.VideoCapture on a video file, a camera index or a stream URL.

    A failed read is delivered as a skipped frame. A video file ends when the decoder reaches
    the frame count; a camera/stream ends ("stream lost") after ``max_failures`` failed reads in
    a row. Timestamps: frame index / fps for files, seconds since the start for streams.
    ``live``: a camera index, or a stream whose container reports no frame count (RTSP, an MJPEG
    camera); a URL of recorded media (a file served over HTTP, frame count known) is not live.
    ``capture``: an opened VideoCapture-like object (read, get, isOpened, release) used instead
    of opening ``src`` (tests, custom drivers).
    """

    def __init__(self, src: str, fps: float | None = None, max_failures: int = 30, capture=None) -> None:
        self.src = src
        self.is_file = Path(src).is_file()
        target = int(src) if src.isdigit() else src
        self.cap = capture if capture is not None else cv2.VideoCapture(target)
        if not self.cap.isOpened():
            kind = "video file" if self.is_file else ("camera index" if src.isdigit() else "stream/URL")
            raise SourceError(f"cannot open {kind} {src!r} with cv2.VideoCapture")
        reported = self.cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps or (reported if reported and 0 < reported < 1000 else DEFAULT_FPS))
        reported_count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.total = reported_count if self.is_file else 0
        self.live = not self.is_file and (src.isdigit() or reported_count <= 0)
        self.max_failures = int(max_failures)
        self.name = f"{'video' if self.is_file else 'stream'} {src}"

    def __iter__(self) -> Iterator[Frame]:
        start = time.perf_counter()
        index, failures = 0, 0
        while True:
            try:
                ok, raw = self.cap.read()
            except cv2.error:
                ok, raw = False, None
            captured = time.perf_counter()
            ts = index / self.fps if self.is_file else captured - start
            image, reason = as_bgr(raw) if ok else (None, "unreadable")
            if image is not None:
                failures = 0
                yield Frame(index, ts, image, capture_time=captured)
            else:
                # end of a file: our own count reached the frame count (a corrupt frame does not
                # advance CAP_PROP_POS_FRAMES, so that alone would stay one behind after it)
                if self.is_file and (
                    self.total <= 0
                    or index >= self.total
                    or self.cap.get(cv2.CAP_PROP_POS_FRAMES) >= self.total
                ):
                    self.end_reason = "end of video"
                    return
                failures += 1
                yield Frame(index, ts, None, reason, capture_time=captured)
                if failures >= self.max_failures:
                    self.end_reason = f"stream lost ({failures} failed reads in a row)"
                    return
            index += 1

    def close(self) -> None:
        self.cap.release()


class SyntheticSource(FrameSource):
    """Procedural rooms (`depthnet.data.synthetic.render_scene`) with their visible boxes,
    ground-truth depth and camera: the demo runs with nothing downloaded."""

    def __init__(
        self,
        num_frames: int = 30,
        height: int = 480,
        width: int = 640,
        seed: int = 0,
        min_box_pixels: int = 200,
    ) -> None:
        # the renderer's module also defines a torch Dataset: imported only for this source

        self._frame_seed, self._render_scene = frame_seed, render_scene
        self.num_frames, self.height, self.width, self.seed = (
            int(num_frames),
            int(height),
            int(width),
            int(seed),
        )
        self.min_box_pixels = int(min_box_pixels)
        self.fps = DEFAULT_FPS
        self.name = f"synthetic rooms {height}x{width}"

    def __iter__(self) -> Iterator[Frame]:
        for i in range(self.num_frames):
            rgb, depth, meta = self._render_scene(
                self._frame_seed(self.seed, "test", i), self.height, self.width
            )
            dets = [
                Detection(tuple(float(v) for v in b["bbox"]), label=b["kind"], score=1.0)
                for b in meta["boxes"]
                if b["bbox"] is not None and b["pixels"] >= self.min_box_pixels
            ]
            camera = {
                "K": np.asarray(meta["K"]),
                "pitch_down_deg": float(meta["pitch_down_deg"]),
                "focal": float(meta["fx"]),
                "camera_height": float(meta["camera_height"]),
            }
            image = np.ascontiguousarray(rgb[:, :, ::-1])
            yield Frame(i, i / self.fps, image, None, dets, depth, camera, capture_time=time.perf_counter())
        self.end_reason = "end of synthetic sequence"


class NewestFrameSource(FrameSource):
    """A reader thread on ``inner`` that keeps only the newest frame: a live source never queues.

    The thread reads ``inner`` as fast as it delivers (a camera or a live stream paces itself);
    with ``pace=True`` it releases each frame at its timestamp on the wall clock (a file or a
    folder played in real time), stamping ``capture_time`` with the release time. The runner
    takes the newest frame when it is ready for one; a frame replaced before it was taken is
    dropped (``dropped``; frames left unread at close count too), so ``captured = delivered +
    dropped``. Frame indices keep counting every captured frame, so drops show as gaps. An error
    raised by ``inner`` ends the source with ``end_reason`` naming it.
    """

    def __init__(self, inner: FrameSource, *, pace: bool = False, join_timeout: float = 2.0) -> None:
        self.inner, self.pace, self.join_timeout = inner, bool(pace), float(join_timeout)
        self.fps = inner.fps
        self.name = f"{inner.name}, {'played in real time, ' if pace else ''}newest frame only"
        self.captured = self.delivered = self.dropped = 0
        self._slot: Frame | None = None
        self._done = False
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _read(self) -> None:
        start = None
        try:
            for frame in self.inner:
                if self.pace:
                    now = time.perf_counter()
                    start = now - frame.timestamp if start is None else start
                    if self._stop.wait(max(0.0, start + frame.timestamp - now)):
                        break
                    frame.capture_time = time.perf_counter()
                elif frame.capture_time is None:
                    frame.capture_time = time.perf_counter()
                if self._stop.is_set():
                    break
                with self._cond:
                    self.captured += 1
                    self.dropped += self._slot is not None
                    self._slot = frame
                    self._cond.notify_all()
            self.end_reason = self.inner.end_reason
        except Exception as e:  # a failing driver ends the source, it never kills the runner silently
            self.end_reason = f"source failed ({type(e).__name__}: {e})"
        finally:
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def __iter__(self) -> Iterator[Frame]:
        if self._thread is None:
            self._thread = threading.Thread(target=self._read, name=f"reader {self.name}", daemon=True)
            self._thread.start()
        while True:
            with self._cond:
                while self._slot is None and not self._done:
                    self._cond.wait(0.1)  # a timeout keeps Ctrl-C responsive
                frame, self._slot = self._slot, None
                if frame is None:
                    return
                self.delivered += 1
            yield frame

    def stats(self) -> dict[str, int]:
        with self._cond:
            return {"captured": self.captured, "delivered": self.delivered, "dropped": self.dropped}

    def close(self) -> None:
        """Stop the reader, then release ``inner`` (not while a read may still be in progress)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.join_timeout)
            if self._thread.is_alive():  # a read blocked on a dead stream: leave the daemon thread be
                return
        with self._cond:
            self.dropped += self._slot is not None
            self._slot = None
        self.inner.close()


def open_source(
    src: str,
    *,
    fps: float | None = None,
    max_frames: int | None = None,
    synthetic_size: tuple[int, int] = (480, 640),
    seed: int = 0,
    realtime: bool = False,
) -> FrameSource:
    """``synthetic``, an image folder, a video file, a camera index or a stream URL.

    A live capture (`CaptureSource.live`) is wrapped in a `NewestFrameSource`; so is any other
    source with ``realtime``, played at its frame rate (``fps``, else the video's, else 30).
    """
    if src == "synthetic":
        source: FrameSource = SyntheticSource(max_frames or 30, *synthetic_size, seed=seed)
    elif Path(src).is_dir():
        source = FolderSource(src, fps)
    elif not Path(src).exists() and not src.isdigit() and "://" not in src:
        raise SourceError(
            f"source {src!r}: no such file or folder (and not a camera index, URL or 'synthetic')"
        )
    else:
        source = CaptureSource(src, fps)
    if getattr(source, "live", False):
        return NewestFrameSource(source)
    if realtime:
        return NewestFrameSource(source, pace=True)
    return source
