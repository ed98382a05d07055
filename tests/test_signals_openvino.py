"""Signals after OpenVINO models are loaded and released (depthnet.runtime.openvino_runtime.shared_core).

OpenVINO 2026.5's CPU plugin gives the thread that loads it an alternate signal stack and, when
released, puts back the one it found; two Cores released in the order they were made leave the
main thread's alternate stack on freed memory, and the next signal handler (CPython installs
them with SA_ONSTACK) crashes the process with a segmentation fault. Each case runs in a child
process: it loads and releases OpenVINO models in that order, reads the alternate stack with
``sigaltstack`` (ctypes) and checks it against /proc/self/maps, then takes a SIGINT (a caught
KeyboardInterrupt) and a SIGTERM (its handler's clean exit, status 143).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("openvino")

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="sigaltstack, /proc/self/maps")
ROOT = Path(__file__).resolve().parents[1]

#: the calling thread's alternate signal stack: "disabled", "mapped" (inside one readable and
#: writable mapping of /proc/self/maps) or "UNMAPPED <address>+<size>"
PROBE = r"""
import ctypes


class StackT(ctypes.Structure):
    _fields_ = [("ss_sp", ctypes.c_void_p), ("ss_flags", ctypes.c_int), ("ss_size", ctypes.c_size_t)]


def alt_stack() -> str:
    s = StackT()
    if ctypes.CDLL(None).sigaltstack(None, ctypes.byref(s)) != 0:
        raise OSError("sigaltstack failed")
    if s.ss_flags & 2:  # SS_DISABLE
        return "disabled"
    lo, hi = s.ss_sp, s.ss_sp + s.ss_size
    with open("/proc/self/maps") as maps:
        for line in maps:
            span, perms = line.split()[:2]
            a, b = (int(x, 16) for x in span.split("-"))
            if a <= lo and hi <= b and perms.startswith("rw"):
                return "mapped"
    return f"UNMAPPED {lo:#x}+{s.ss_size}"
"""
_probe: dict = {}
exec(PROBE, _probe)
alt_stack = _probe["alt_stack"]

#: the models, by case; each leaves `before` and `after` (the stack's state) and releases them all
LOADS = {
    # the user's sequence: two models loaded, released in the order they were made
    "depthnet.load twice, released in order": """
import numpy as np
import depthnet
frame = np.zeros((64, 96, 3), np.uint8)
a = depthnet.load(MODEL, backend="openvino")
a.predict(frame)
b = depthnet.load(MODEL, backend="openvino")
b.predict(frame)
before = alt_stack()
del a
del b
""",
    # code with OpenVINO Cores of its own (NNCF's engines), released in the order they were made
    "two Cores of their own in signal_stack_kept": """
import openvino as ov
from depthnet.runtime.openvino_runtime import OpenVinoDepthModel, signal_stack_kept
depth = OpenVinoDepthModel(MODEL, shape="dynamic", cache=False)
with signal_stack_kept():
    a = ov.Core()
    ca = a.compile_model(a.read_model(MODEL), "CPU")
    b = ov.Core()
    cb = b.compile_model(b.read_model(MODEL), "CPU")
    before = alt_stack()
    del ca, a
    del cb, b
del depth
""",
    # NNCF's accuracy control: one Core per model it compiles (quantize_nncf keeps the stack)
    "quantize_nncf with accuracy control": """
from depthnet.export.nncf_quant import quantize_nncf
from depthnet.export.variants import sample_frames
from depthnet.runtime.openvino_runtime import shared_core
frames = sample_frames(2, 32, 32, split="train")
shared_core()
before = alt_stack()
quantize_nncf(TINY, OUT, frames, accuracy_frames=frames, max_drop=1e-6)
""",
}

SIGNALS = """
import gc, os, signal, sys, time
gc.collect()
print("stack before release:", before, flush=True)
print("stack after release:", alt_stack(), flush=True)
try:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(10)
    print("no KeyboardInterrupt", flush=True)
    sys.exit(3)
except KeyboardInterrupt:
    print("KeyboardInterrupt caught", flush=True)


def on_sigterm(signum, frame):
    print("SIGTERM handled", flush=True)
    sys.exit(143)


signal.signal(signal.SIGTERM, on_sigterm)
os.kill(os.getpid(), signal.SIGTERM)
time.sleep(10)
sys.exit(4)
"""


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    import torch

    from depthnet.export.exporter import export_onnx
    from depthnet.models import build_model

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("sig") / "m.onnx"
    export_onnx(build_model("depthnet_b0").eval(), path)
    return path


@pytest.fixture(scope="module")
def tiny(model) -> Path:
    """Two 3x3 convolutions with the depthnet metadata of `model`: NNCF quantises it in seconds."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    weights = [
        numpy_helper.from_array((0.3 * rng.standard_normal(shape)).astype(np.float32), name)
        for name, shape in (("w1", (8, 3, 3, 3)), ("w2", (1, 8, 3, 3)))
    ]
    nodes = [
        helper.make_node("Conv", ["x", "w1"], ["h"], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["h"], ["r"]),
        helper.make_node("Conv", ["r", "w2"], ["c"], pads=[1, 1, 1, 1]),
        helper.make_node("Sigmoid", ["c"], ["y"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 1, "h", "w"])],
        initializer=weights,
    )
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    proto.metadata_props.extend(onnx.load(str(model)).metadata_props)
    path = model.with_name("tiny.onnx")
    onnx.save(proto, str(path))
    return path


def run_child(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    # Ctrl-C raises KeyboardInterrupt in the child whatever SIGINT disposition it inherits
    head = "import signal\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n"
    return subprocess.run(
        [sys.executable, "-c", head + code], cwd=cwd, env=env, capture_output=True, text=True, timeout=240
    )


@pytest.mark.parametrize("case", list(LOADS))
def test_signals_after_openvino_models_are_released(case, model, tiny, tmp_path):
    paths = f"MODEL, TINY, OUT = {str(model)!r}, {str(tiny)!r}, {str(tmp_path / 'tiny.int8.xml')!r}"
    code = f"{PROBE}\n{paths}\n{LOADS[case]}\n{SIGNALS}"
    proc = run_child(code, tmp_path)
    said = f"exit status {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert proc.returncode != -11, f"segmentation fault: {said}"
    assert "stack before release: mapped" in proc.stdout, said  # the CPU plugin's stack is in use
    after = [ln for ln in proc.stdout.splitlines() if ln.startswith("stack after release:")]
    assert after and after[0].split(": ", 1)[1] in ("mapped", "disabled"), said
    assert "KeyboardInterrupt caught" in proc.stdout, said
    assert "SIGTERM handled" in proc.stdout and proc.returncode == 143, said


def test_the_probe_tells_a_freed_stack():
    """The probe itself: a stack of the child's own reads as mapped, then as unmapped once freed."""
    code = (
        PROBE
        + """
libc = ctypes.CDLL(None)
libc.mmap.restype = ctypes.c_void_p
libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
libc.munmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
addr = libc.mmap(None, 65536, 3, 0x22, -1, 0)  # PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS
assert libc.sigaltstack(ctypes.byref(StackT(addr, 0, 65536)), None) == 0
print(alt_stack())
assert libc.munmap(addr, 65536) == 0
print(alt_stack())
"""
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    lines = proc.stdout.splitlines()
    assert len(lines) == 2 and lines[0] == "mapped" and lines[1].startswith("UNMAPPED"), proc.stderr
    assert alt_stack() in ("mapped", "disabled")  # this process's own, read in-process
