"""The GPU path of the deployment, tested up to the GPU: ONNX Runtime's CUDA and TensorRT providers
with their options (fp16, one optimisation profile at the frame size, the engine cache on disk),
the session that would be created with them, and bench/gpu_latency.py's rows for providers this
onnxruntime lacks. The tests that need a GPU skip with the reason (the CPU wheel of onnxruntime
has no CUDA provider: onnxruntime-gpu is the swap, docs/runtime.md)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from depthnet.errors import ProviderUnavailableError
from depthnet.export.exporter import export_onnx
from depthnet.models import build_model
from depthnet.runtime.onnx_runtime import (
    PROVIDERS,
    OnnxDepthModel,
    make_session,
    profile_shape,
    provider_options,
    trt_cache_dir,
)

ROOT = Path(__file__).resolve().parents[1]
NO_CUDA_EP = (
    "onnxruntime has no CUDAExecutionProvider: the CPU wheel (pip install onnxruntime-gpu to run this)"
)
NO_TRT_EP = "onnxruntime has no TensorrtExecutionProvider (onnxruntime-gpu with the TensorRT libraries)"


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    torch.manual_seed(0)
    net = build_model("depthnet_b0").eval()
    d = tmp_path_factory.mktemp("gpu")
    plain, frame = d / "plain.onnx", d / "frame.onnx"
    export_onnx(net, plain)
    export_onnx(net, frame, embed_preprocessing=True)
    return plain, frame


def test_provider_options_per_provider():
    assert provider_options("cpu") == [{}]
    cuda = provider_options("cuda", device_id=1)
    assert cuda == [{"device_id": 1, "cudnn_conv_algo_search": "EXHAUSTIVE"}, {}]
    trt = provider_options(
        "tensorrt", input_name="image", input_shape=(1, 3, 480, 640), fp16=True, cache_dir="/engines"
    )
    assert len(trt) == len(PROVIDERS["tensorrt"]) == 3
    assert trt[0] == {
        "device_id": 0,
        "trt_fp16_enable": True,
        "trt_engine_cache_enable": True,
        "trt_engine_cache_path": "/engines",
        "trt_timing_cache_enable": True,
        "trt_timing_cache_path": "/engines",
        "trt_profile_min_shapes": "image:1x3x480x640",
        "trt_profile_opt_shapes": "image:1x3x480x640",
        "trt_profile_max_shapes": "image:1x3x480x640",
    }
    assert trt[1] == cuda[0] | {"device_id": 0} and trt[2] == {}
    plain = provider_options("tensorrt")[0]
    assert plain == {"device_id": 0, "trt_fp16_enable": False}  # no cache, no profile unless asked
    with pytest.raises(ValueError, match="provider must be one of"):
        provider_options("rocm")


def test_profile_shape_reads_the_graph_input(models):
    plain, frame = models
    assert profile_shape(plain, (480, 640)) == ("image", (1, 3, 480, 640))
    assert profile_shape(frame, (480, 640)) == ("frame", (480, 640, 3))
    assert trt_cache_dir(plain) == plain.with_name("plain.trt_cache")


class _FakeSession:
    """What `ort.InferenceSession` was asked for; runs on the CPU provider."""

    calls: list[dict] = []

    def __init__(self, path, sess_options=None, providers=None, provider_options=None):
        _FakeSession.calls.append({"providers": providers, "provider_options": provider_options})
        self._real = _REAL_SESSION(path, sess_options=sess_options, providers=["CPUExecutionProvider"])

    def __getattr__(self, name):
        return getattr(self._real, name)


_REAL_SESSION = ort.InferenceSession


def test_tensorrt_session_up_to_the_gpu(models, monkeypatch, tmp_path):
    """With a TensorRT-enabled onnxruntime the session gets the engine options; here the provider
    list is faked and the session itself runs on the CPU."""
    plain, _ = models
    monkeypatch.setattr(
        ort,
        "get_available_providers",
        lambda: ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"],
    )
    monkeypatch.setattr(ort, "InferenceSession", _FakeSession)
    _FakeSession.calls.clear()
    model = OnnxDepthModel(plain, "tensorrt", fp16=True, profile_size=(70, 100))
    call = _FakeSession.calls[-1]
    assert call["providers"] == PROVIDERS["tensorrt"]
    trt = call["provider_options"][0]
    cache = trt_cache_dir(plain)
    assert trt["trt_fp16_enable"] is True and trt["trt_engine_cache_path"] == str(cache) and cache.is_dir()
    # the profile is the network size of the frame size (70x100 -> 64x96), which becomes static
    assert trt["trt_profile_opt_shapes"] == "image:1x3x64x96" and model.static_size == (64, 96)
    frame = (np.random.default_rng(0).random((70, 100, 3)) * 255).astype(np.uint8)
    assert model.prepare(frame)[0].shape == (1, 3, 64, 96) and model.predict(frame).shape == (70, 100)
    # a given cache folder; CUDA gets its own options and no profile
    OnnxDepthModel(plain, "tensorrt", cache_dir=tmp_path / "engines")
    assert _FakeSession.calls[-1]["provider_options"][0]["trt_engine_cache_path"] == str(tmp_path / "engines")
    cuda = OnnxDepthModel(plain, "cuda")
    assert _FakeSession.calls[-1]["provider_options"][0] == provider_options("cuda")[0]
    assert cuda.static_size is None


def test_missing_gpu_providers_say_how_to_get_them(models):
    plain, _ = models
    available = ort.get_available_providers()
    if "CUDAExecutionProvider" in available:
        pytest.skip("this onnxruntime has the CUDA provider: see test_cuda_provider_runs")
    with pytest.raises(ProviderUnavailableError, match="onnxruntime-gpu"):
        make_session(plain, "cuda")
    with pytest.raises(ProviderUnavailableError, match="TensorRT"):
        OnnxDepthModel(plain, "tensorrt")


def test_cuda_provider_runs(models):
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        pytest.skip(NO_CUDA_EP)
    plain, _ = models
    frame = (np.random.default_rng(0).random((64, 96, 3)) * 255).astype(np.uint8)
    ref = OnnxDepthModel(plain).predict(frame)
    gpu = OnnxDepthModel(plain, "cuda")
    assert gpu.providers[0] == "CUDAExecutionProvider"
    assert float(np.max(np.abs(gpu.predict(frame) - ref))) < 1e-2


def test_tensorrt_provider_runs(models, tmp_path):
    if "TensorrtExecutionProvider" not in ort.get_available_providers():
        pytest.skip(NO_TRT_EP)
    plain, _ = models
    frame = (np.random.default_rng(0).random((64, 96, 3)) * 255).astype(np.uint8)
    ref = OnnxDepthModel(plain).predict(frame)
    trt = OnnxDepthModel(plain, "tensorrt", fp16=True, cache_dir=tmp_path, profile_size=(64, 96))
    assert trt.providers[0] == "TensorrtExecutionProvider"
    assert float(np.mean(np.abs(trt.predict(frame) - ref) / ref)) < 0.01
    assert any(tmp_path.iterdir())  # the engine was cached


def _gpu_latency():
    spec = importlib.util.spec_from_file_location("gpu_latency", ROOT / "bench" / "gpu_latency.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: bench/gpu_latency.py on the CPU at a tiny size, one timed run
TINY_CPU_RUN = (
    "--device",
    "cpu",
    "--models",
    "depthnet_b0",
    "--size",
    "64",
    "96",
    "--runs",
    "1",
    "--warmup",
    "0",
)


def test_gpu_latency_reports_missing_providers(tmp_path):
    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime has the CUDA provider: the rows would be measured")
    out = tmp_path / "latency.json"
    argv = list(TINY_CPU_RUN)
    rc = _gpu_latency().main(
        [*argv, "--precisions", "fp32", "--providers", "cuda", "tensorrt", "--json", str(out)]
    )
    assert rc == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["path"] for r in rows] == [
        "PyTorch fp32",
        "ORT cuda fp32",
        "ORT cuda fp16",
        "ORT tensorrt fp32",
        "ORT tensorrt fp16",
    ]
    assert rows[0]["network_ms"] > 0
    assert all("not available" in r["error"] and "onnxruntime-gpu" in r["error"] for r in rows[1:3])
    assert all("TensorRT" in r["error"] for r in rows[3:])


def test_gpu_latency_fp16_autocast_row(tmp_path):
    """PyTorch fp16 is autocast around the fp32 network: on the CPU the code path runs too."""
    out = tmp_path / "fp16.json"
    argv = list(TINY_CPU_RUN)
    assert _gpu_latency().main([*argv, "--precisions", "fp16", "--no-onnx", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["path"] == "PyTorch fp16 autocast" and row["frame_ms"] > 0
