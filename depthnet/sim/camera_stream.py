"""The simulated vehicle's camera on loopback: an MJPEG HTTP stream and the depth camera's code.

`MjpegServer` serves ``/stream.mjpg`` (``multipart/x-mixed-replace``, one JPEG a part: what
OpenCV's VideoCapture, the ground station's ``--source URL``, reads frame by frame). A depth map
is coded as grey levels of `DEPTH_CODE_STEP` metres (`encode_depth`), as an RGB-D camera's depth
stream; `write_depth_decoder` writes the ONNX model that turns such a frame back into metres,
with a depthnet export's metadata, so that the ground station's ``--model`` runs it unchanged.
"""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np

#: metres per grey level of the depth camera (255 levels: 0 - 10.2 m)
DEPTH_CODE_STEP = 0.04
LOOPBACK = ("127.0.0.1", "localhost")


def loopback(where: str, host: str) -> str:
    if host not in LOOPBACK:
        raise ValueError(
            f"{where}: the simulated vehicle serves loopback only (127.0.0.1), got host {host!r}"
        )
    return host


def host_port(where: str, text: str) -> tuple[str, int]:
    """``HOST:PORT`` (a loopback host) -> (host, port); ValueError naming ``where``."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"{where}: expected HOST:PORT (e.g. 127.0.0.1:8090), got {text!r}")
    return loopback(where, host), int(port)


def encode_depth(depth: np.ndarray) -> np.ndarray:
    """A depth map (m) as a BGR uint8 frame of grey levels, `DEPTH_CODE_STEP` m a level."""
    grey = np.clip(np.rint(depth / DEPTH_CODE_STEP), 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def write_depth_decoder(path: str | Path) -> Path:
    """Write the ONNX model that turns a ``camera="depth"`` frame back into metres (the mean of
    the three channels x 255 x `DEPTH_CODE_STEP`), with the metadata of a depthnet export
    (`depthnet.runtime.contract`), so ``depthnet ground-station --model`` runs it. Needs the
    ``onnx`` package (the [export] extra)."""
    try:
        import onnx
        from onnx import TensorProto, helper
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError(
            "--write-decoder needs the onnx package: pip install 'depthnet[export]'", name="onnx"
        ) from e
    from depthnet.runtime.contract import DeployMetadata, write_metadata

    scale = 255.0 * DEPTH_CODE_STEP
    graph = helper.make_graph(
        [
            helper.make_node("ReduceMean", ["image"], ["grey"], axes=[1], keepdims=1),
            helper.make_node("Mul", ["grey", "scale"], ["depth"]),
        ],
        "depth_code_decoder",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 3, "height", "width"])],
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["batch", 1, "height", "width"])],
        [helper.make_tensor("scale", TensorProto.FLOAT, [], [scale])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    config = {"arch": "depthcode", "encoder": "grey_decoder", "max_depth": 255 * DEPTH_CODE_STEP}
    meta = DeployMetadata.create(
        {**config, "input_mean": [0.0, 0.0, 0.0], "input_std": [1.0, 1.0, 1.0]},
        embed_preprocessing=False,
        resize_to_multiple=False,
        exporter="depthnet.sim.mavlink_vehicle.write_depth_decoder",
        opset=17,
    )
    write_metadata(model, meta)
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


class MjpegServer(ThreadingHTTPServer):
    """``/stream.mjpg`` on loopback: every client gets the newest frame each time one is
    published (a slow client skips frames, never queues them). The newest client's handler
    sends each frame's boxes line (``on_frame(k, boxes)``) just before writing frame ``k``."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], on_frame=None) -> None:
        super().__init__(address, _MjpegHandler)
        self.on_frame = on_frame
        self.cond = threading.Condition()
        self.seq, self.jpeg, self.boxes = 0, b"", []
        self.closed = False
        self.clients = 0  # connections so far; the newest one sends the boxes
        self.frames_written = 0
        self.serving = False

    def publish(self, jpeg: bytes, boxes: list[dict[str, Any]]) -> None:
        with self.cond:
            self.seq += 1
            self.jpeg, self.boxes = jpeg, boxes
            self.cond.notify_all()

    def next_frame(self, seq: int, timeout: float = 0.5):
        with self.cond:
            self.cond.wait_for(lambda: self.seq != seq or self.closed, timeout)
            return self.seq, self.jpeg, self.boxes

    def serve(self) -> threading.Thread:
        """Serve in a daemon thread (until `close`)."""
        self.serving = True
        t = threading.Thread(target=self.serve_forever, name="mjpeg server", daemon=True)
        t.start()
        return t

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()
        if self.serving:  # shutdown() waits for a serve_forever that runs
            self.shutdown()
        self.server_close()


class _MjpegHandler(BaseHTTPRequestHandler):
    server: MjpegServer

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base class's name
        pass

    def do_GET(self) -> None:
        if self.path.split("?")[0] != "/stream.mjpg":
            self.send_error(404, "the stream is /stream.mjpg")
            return
        srv = self.server
        with srv.cond:
            srv.clients += 1
            me = srv.clients
        self.send_response(200)
        self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
        self.send_header("Cache-Control", "no-cache")
        self.end_headers()
        seq, k = srv.seq, 0
        try:
            while not srv.closed:
                new, jpeg, boxes = srv.next_frame(seq)
                if new == seq or not jpeg:
                    continue
                seq = new
                if srv.on_frame is not None and me == srv.clients:
                    srv.on_frame(k, boxes)
                head = f"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                self.wfile.write(head.encode() + jpeg + b"\r\n")
                self.wfile.flush()
                k += 1
                srv.frames_written += 1
        except (BrokenPipeError, ConnectionResetError, OSError):
            return


__all__ = ["DEPTH_CODE_STEP", "MjpegServer", "encode_depth", "host_port", "loopback", "write_depth_decoder"]
