"""The ground station's loop overlapped: reading, inference and read-out + output in their own threads.

`depthnet.station.runner.run` hands this module its step functions; the stages run as

- **read** (thread ``gs-read``, in-order sources only): the source's next frame, i.e. the file
  or video decode; it reads one frame ahead of the inference;
- **infer** (thread ``gs-infer``): the depth model (``predict``: its pre-processing and the
  network) and, with a detector, the detector on the same frame in a second thread
  (`Overlap`), so the two models run at the same time where the cores allow;
- **output** (the calling thread): the box read-outs, the scale, the controller, the JSON
  line and the video frame, in frame order.

Each hand-off is bounded (`Handoff`, one item): a stage that runs ahead waits, so at most one
frame sits between two stages and nothing is dropped. A newest-frame source
(`depthnet.station.sources.NewestFrameSource`: a camera, a live stream, ``--realtime``)
already decodes in its own reader thread and keeps only the newest frame; reading ahead of the
inference would only age the frame, so there the inference stage takes the newest frame itself
when it is ready for one. Frames, skipped frames (``image`` None) and the end of the source
travel through the stages in order, so an in-order source gives the same lines as the
sequential loop. onnxruntime, PyTorch and OpenCV release the GIL in their kernels, so the
stages overlap in threads; the publication rate becomes that of the slowest stage, normally
the inference, instead of the sum of the stages.

An exception in a stage thread stops the pipeline and is raised again in the calling thread;
Ctrl-C (which only the main thread receives) stops the stage threads before it propagates.

`NewestWorker` is the multi-rate loop's depth worker (``--depth-rate newest``,
`depthnet.station.runner`): the calling thread offers it every frame, it runs the depth model
on the newest frame offered whenever it is free (a one-slot queue: an offer replaces a frame
the worker has not taken yet, and that frame is counted as skipped), and the calling thread
reads its newest result without waiting.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from depthnet.station.sources import Frame

__all__ = ["Handoff", "HandoffClosed", "NewestWorker", "Overlap", "run_newest", "run_stages"]

POLL_S = 0.1  # waits wake up this often, so Ctrl-C and a stop are noticed
JOIN_S = 5.0  # how long a stopped stage thread is waited for (a read blocked on a dead stream)


class HandoffClosed(Exception):
    """The hand-off was closed: the pipeline is stopping."""


class Handoff:
    """A bounded hand-off between two threads: ``put`` waits while it holds ``size`` items,
    ``get`` while it holds none; ``close`` wakes both sides, which then raise `HandoffClosed`
    (a ``get`` still returns the items put before the close)."""

    def __init__(self, size: int = 1) -> None:
        if size < 1:
            raise ValueError(f"a hand-off holds at least one item, got {size}")
        self.size = size
        self._items: deque[Any] = deque()
        self._cond = threading.Condition()
        self._closed = False

    def put(self, item: Any) -> None:
        with self._cond:
            while len(self._items) >= self.size and not self._closed:
                self._cond.wait(POLL_S)
            if self._closed:
                raise HandoffClosed
            self._items.append(item)
            self._cond.notify_all()

    def get(self) -> Any:
        with self._cond:
            while not self._items and not self._closed:
                self._cond.wait(POLL_S)
            if not self._items:
                raise HandoffClosed
            item = self._items.popleft()
            self._cond.notify_all()
            return item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class Overlap:
    """Runs a side task in one worker thread while the caller runs the main task: the detector
    beside the depth model. `run` returns the main task's result once both are done (also when
    the main task raises, so the side task never outlives its frame)."""

    def __init__(self, name: str = "gs-side") -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)

    def run(self, main: Callable[[], Any], side: Callable[[], Any]) -> Any:
        future = self._pool.submit(side)
        try:
            result = main()
        finally:
            side_error = future.exception()
        if side_error is not None:
            raise side_error
        return result

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class NewestWorker:
    """Runs ``work(item)`` in one thread on the newest item offered (module docstring).

    `offer` never waits: it puts the item into the one slot, replacing (and counting in
    ``replaced``) an item the worker has not taken yet. The worker takes the slot's item when it
    is free, runs ``work`` on it and keeps the result as the newest unless it is None (a failed
    item). `latest` returns the newest result (None before the first). An exception raised by
    ``work`` stops the worker and is raised again by the next `offer` or `latest` in the
    caller's thread. `close` stops the worker once its current item is done; an item still in
    the slot then counts as replaced.
    """

    def __init__(self, work: Callable[[Any], Any], name: str = "gs-worker") -> None:
        self._work = work
        self._cond = threading.Condition()
        self._slot: Any = None
        self._has_item = False
        self._latest: Any = None
        self._error: BaseException | None = None
        self._closed = False
        self.offered = self.taken = self.replaced = self.results = 0
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def offer(self, item: Any) -> None:
        with self._cond:
            self._raise()
            self.replaced += self._has_item
            self._slot, self._has_item = item, True
            self.offered += 1
            self._cond.notify_all()

    def latest(self) -> Any:
        with self._cond:
            self._raise()
            return self._latest

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._has_item and not self._closed:
                    self._cond.wait(POLL_S)
                if self._closed:
                    return
                item, self._slot, self._has_item = self._slot, None, False
                self.taken += 1
            try:
                result = self._work(item)
            except BaseException as e:  # noqa: BLE001 - raised again in the caller's thread
                with self._cond:
                    self._error, self._closed = e, True
                return
            if result is not None:
                with self._cond:
                    self._latest = result
                    self.results += 1

    def close(self, timeout: float = JOIN_S) -> None:
        with self._cond:
            self._closed = True
            self.replaced += self._has_item
            self._slot, self._has_item = None, False
            self._cond.notify_all()
        self._thread.join(timeout)


# items passed between the stages, in frame order
_FRAME, _SKIP, _END, _ERROR = "frame", "skip", "end", "error"


def _guard(stage: Callable[[], None], downstream: Handoff) -> Callable[[], None]:
    """The stage's body, with its exception handed downstream (raised again in the output stage)."""

    def body() -> None:
        try:
            stage()
        except HandoffClosed:
            pass
        except BaseException as e:  # noqa: BLE001 - every error reaches the caller's thread
            try:
                downstream.put((_ERROR, e))
            except HandoffClosed:
                pass

    return body


def run_stages(
    read: Callable[[], tuple[Frame | None, str | None]],
    infer: Callable[[Frame], Any],
    publish: Callable[[Frame, Any], None],
    skip: Callable[[Frame], None],
    *,
    read_ahead: bool = True,
) -> str | None:
    """Run the three stages until ``read`` ends; return its end reason.

    ``read()``: the next frame, or (None, why the source ended); ``infer(frame)``: the result
    handed to the output stage, or None for a frame that is dropped (its inference failed);
    ``publish(frame, result)`` and ``skip(frame)`` (frames with ``image`` None) run in the
    calling thread, in frame order. ``read_ahead``: read in a thread of its own, one frame ahead
    (in-order sources); False: the inference stage reads when it is ready (newest-frame sources).
    """
    to_infer, to_output = Handoff(1), Handoff(1)

    def read_stage() -> None:
        while True:
            frame, reason = read()
            if frame is None:
                to_infer.put((_END, reason))
                return
            to_infer.put((_FRAME, frame))

    def next_item() -> tuple[str, Any]:
        if read_ahead:
            return to_infer.get()
        frame, reason = read()
        return (_END, reason) if frame is None else (_FRAME, frame)

    def infer_stage() -> None:
        while True:
            kind, value = next_item()
            if kind != _FRAME:  # the end, or an error of the read stage
                to_output.put((kind, value))
                return
            if value.image is None:
                to_output.put((_SKIP, value))
                continue
            result = infer(value)
            if result is not None:
                to_output.put((_FRAME, (value, result)))

    threads = [threading.Thread(target=_guard(infer_stage, to_output), name="gs-infer", daemon=True)]
    if read_ahead:
        threads.append(threading.Thread(target=_guard(read_stage, to_infer), name="gs-read", daemon=True))
    for t in threads:
        t.start()
    try:
        while True:
            kind, value = to_output.get()
            if kind == _FRAME:
                publish(*value)
            elif kind == _SKIP:
                skip(value)
            elif kind == _ERROR:
                raise value
            else:
                return value
    finally:
        to_infer.close()
        to_output.close()
        for t in threads:
            t.join(JOIN_S)


def run_newest(
    read: Callable[[], tuple[Frame | None, str | None]],
    worker: NewestWorker,
    detect: Callable[[Frame], None],
    publish: Callable[[Frame, Any, float], None],
    skip: Callable[[Frame], None],
) -> str | None:
    """The multi-rate loop in the calling thread until ``read`` ends; returns its end reason.

    Per frame: ``worker.offer(frame)`` first (the depth worker starts on it if it is free),
    ``detect(frame)`` (the frame's boxes), then ``publish(frame, worker.latest(), t0)`` with the
    newest depth result there is (None before the first; ``t0``: when the loop took the frame).
    Frames with ``image`` None go to ``skip``. The worker is closed at the end, and an error of
    its last item is raised here.
    """
    try:
        while True:
            frame, end_reason = read()
            if frame is None:
                break
            if frame.image is None:
                skip(frame)
                continue
            t0 = time.perf_counter()
            worker.offer(frame)
            detect(frame)
            publish(frame, worker.latest(), t0)
    finally:
        worker.close()
    worker.latest()
    return end_reason
