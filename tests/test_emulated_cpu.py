"""`depthnet info` on an AVX2-only CPU emulated by qemu-user (`bench/emulate_avx2.sh`): the real
reports of py-cpuinfo, OpenVINO and PyTorch on a CPU without AVX-512, VNNI and BF16, and the
``auto`` choice they lead to. Skipped without qemu-user, root or an x86_64 host (`.ci/run`
installs qemu-user where it can)."""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    shutil.which("qemu-x86_64") is None or platform.machine() != "x86_64" or os.geteuid() != 0,
    reason="needs qemu-user (qemu-x86_64), root and an x86_64 host",
)


def emulated(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(ROOT / "bench" / "emulate_avx2.sh"), "--", *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHON": sys.executable},
    )


def test_an_avx2_only_cpu_is_reported_as_such_by_every_runtime_and_auto_picks_fp32():
    child = emulated(sys.executable, "-m", "depthnet", "info", "--json", "--torch")
    if child.returncode != 0 and "unshare" in child.stderr:  # a container that refuses namespaces
        pytest.skip(f"unshare refused: {child.stderr.strip()[-200:]}")
    assert child.returncode == 0, child.stderr
    record = json.loads(child.stdout)
    cpu = record["cpu"]
    assert (cpu["cpu_class"], cpu["vector"], cpu["native_bf16"], cpu["int8_dot"]) == (
        "avx2",
        "AVX2",
        None,
        None,
    )
    assert "BF16" not in cpu["openvino_caps"] and "FP32" in cpu["openvino_caps"]  # OpenVINO's own report
    assert cpu["torch_capability"] == "AVX2"  # PyTorch's dispatch level
    assert not any(f.startswith("avx512") for f in cpu["flags"])
    auto = record["auto"]
    assert (auto["onnx"]["backend"], auto["onnx"]["precision"]) == ("openvino", "fp32")
    assert (auto["checkpoint"]["backend"], auto["checkpoint"]["precision"]) == ("torch", "fp32")
    assert auto["onnx"]["reason"].startswith("AVX2 only:")


def test_the_emulation_refuses_a_missing_command():
    child = emulated()
    assert child.returncode == 2 and "usage:" in child.stderr
