"""Ground-station latency on an accelerator: does depthnet_b4 keep up with a 30 Hz 640x480 stream?

    python bench/gpu_latency.py              # CUDA: depthnet_b4 + glpdepth_b4, PyTorch fp32 / fp16 / bf16,
                                             # ONNX Runtime CUDA and TensorRT, fp32 and fp16
    python bench/gpu_latency.py --device cpu --models depthnet_b0 --runs 5   # a quick check anywhere

For each network and precision: the network alone on a prepared 480x640 batch-1 input (median
of ``--runs`` after ``--warmup``, CUDA-synchronised), and the whole per-frame path of the ground
station (`TorchDepthModel.predict`: BGR uint8 frame -> normalised tensor on the device ->
network -> float32 depth on the host), with its rate in Hz. PyTorch fp16 is autocast around
the fp32 network. Then ONNX Runtime's providers (``--providers``; default cuda and tensorrt on
CUDA, cpu on the CPU): CUDA runs the fp32 model and its fp16 variant (fp32 IO), TensorRT
builds fp32 and fp16 engines for one optimisation profile at ``--size``, cached under the
temporary folder. A provider missing from the installed onnxruntime (the registries here
ship the CPU build: onnxruntime-gpu is the swap, docs/runtime.md) gives a row that says why.
Random weights: latency does not depend on them. Part of bench/device_check.sh.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from depthnet.errors import ProviderUnavailableError  # noqa: E402
from depthnet.export.exporter import export_onnx  # noqa: E402
from depthnet.export.variants import convert_fp16  # noqa: E402
from depthnet.models import build_model  # noqa: E402
from depthnet.runtime.cpu import detect  # noqa: E402
from depthnet.runtime.onnx_runtime import OnnxDepthModel  # noqa: E402
from depthnet.runtime.torch_runtime import TorchDepthModel  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchargs.py, also when loaded by path
from benchargs import count  # noqa: E402


def timed(fn, runs: int, warmup: int, device: torch.device) -> list[float]:
    """Milliseconds per call, synchronising the device around each call."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        sync()
        out.append(1000.0 * (time.perf_counter() - t0))
    return out


def onnx_rows(net, model_name: str, tmp: Path, providers, frame, size, args) -> list[dict]:
    """ONNX Runtime rows: each provider with the fp32 model and in fp16 (CUDA: the fp16 variant,
    TensorRT: fp16 engines; the CPU provider has no fp16 kernels worth timing)."""
    path = tmp / f"{model_name}.onnx"
    export_onnx(net, path)
    rows = []
    for provider in providers:
        for precision in ("fp32",) if provider == "cpu" else ("fp32", "fp16"):
            label = f"ORT {provider} {precision}"
            try:
                if provider == "cuda" and precision == "fp16":
                    fp16_path = tmp / f"{model_name}.fp16.onnx"
                    if not fp16_path.exists():
                        convert_fp16(path, fp16_path, keep_output_head_fp32=True)
                    om = OnnxDepthModel(fp16_path, provider)
                else:
                    om = OnnxDepthModel(
                        path,
                        provider,
                        fp16=precision == "fp16",
                        cache_dir=tmp / "trt_cache",
                        profile_size=size,
                    )
            except (ProviderUnavailableError, RuntimeError, ValueError) as e:
                rows.append(dict(model=model_name, path=label, error=str(e)[:300]))
                print(f"{model_name} {label}: unavailable: {str(e)[:300]}", flush=True)
                continue
            xin, _ = om.prepare(frame)
            cpu = torch.device("cpu")  # ORT returns host arrays: its run is synchronous
            row = dict(
                model=model_name,
                path=label,
                providers=om.providers,
                network_ms=statistics.median(
                    timed(lambda om=om, xin=xin: om.run(xin), args.runs, args.warmup, cpu)
                ),
                frame_ms=statistics.median(
                    timed(lambda om=om: om.predict(frame), args.runs, args.warmup, cpu)
                ),
            )
            rows.append(row)
            print(
                f"{model_name} {label} on {om.providers[0]}: network {row['network_ms']:.2f} ms, "
                f"whole frame {row['frame_ms']:.2f} ms",
                flush=True,
            )
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/gpu_latency.py", description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--models", nargs="+", default=["depthnet_b4", "glpdepth_b4"])
    p.add_argument(
        "--precisions",
        nargs="+",
        default=None,
        help="PyTorch precisions (default: fp32 fp16 bf16 on CUDA, fp32 bf16 on CPU)",
    )
    p.add_argument(
        "--providers",
        nargs="+",
        default=None,
        choices=["cpu", "cuda", "tensorrt"],
        help="ONNX Runtime providers (default: cuda tensorrt on CUDA, cpu on CPU)",
    )
    p.add_argument("--size", type=count(32), nargs=2, default=[480, 640], metavar=("H", "W"))
    p.add_argument("--runs", type=count(1), default=50)
    p.add_argument("--warmup", type=count(0), default=10)
    p.add_argument("--no-onnx", action="store_true", help="skip the ONNX Runtime providers")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)

    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda but torch.cuda.is_available() is False", file=sys.stderr)
        return 2
    gpu = device.type == "cuda"
    precisions = args.precisions or (["fp32", "fp16", "bf16"] if gpu else ["fp32", "bf16"])
    providers = args.providers or (["cuda", "tensorrt"] if gpu else ["cpu"])
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    h, w = args.size
    frame = (np.random.default_rng(0).random((h, w, 3)) * 255).astype(np.uint8)
    rows = []
    print(f"device: {name}; torch {torch.__version__}; input {h}x{w}, batch 1", flush=True)
    for model_name in args.models:
        torch.manual_seed(0)
        net = build_model(model_name).eval()
        for precision in precisions:
            if gpu:
                torch.cuda.reset_peak_memory_stats(device)
            autocast = precision == "fp16"  # PyTorch fp16: autocast around the fp32 network
            tm = TorchDepthModel(net, "fp32" if autocast else precision, device=str(device))
            ctx = (
                (lambda: torch.autocast(device.type, dtype=torch.float16))
                if autocast
                else contextlib.nullcontext
            )
            x, _ = tm.prepare(frame)

            def network(tm=tm, x=x, ctx=ctx):
                with ctx():
                    tm.run(x)

            def whole(tm=tm, ctx=ctx):
                with ctx():
                    tm.predict(frame)

            row = dict(
                model=model_name,
                path=f"PyTorch {precision}"
                + (" autocast" if autocast else "")
                + (" channels_last" if tm.channels_last else ""),
                network_ms=statistics.median(timed(network, args.runs, args.warmup, device)),
                frame_ms=statistics.median(timed(whole, args.runs, args.warmup, device)),
            )
            if gpu:
                row["cuda_max_allocated_mib"] = torch.cuda.max_memory_allocated(device) / 2**20
            rows.append(row)
            print(
                f"{model_name} {row['path']}: network {row['network_ms']:.2f} ms, whole frame {row['frame_ms']:.2f} ms",
                flush=True,
            )
            del tm
            if gpu:
                torch.cuda.empty_cache()
        if not args.no_onnx:
            with tempfile.TemporaryDirectory() as tmp:
                rows += onnx_rows(net, model_name, Path(tmp), providers, frame, (h, w), args)

    lines = [
        f"Device: {name}; torch {torch.__version__}; {h}x{w}, batch 1, median of {args.runs} after {args.warmup} warm-up.",
        "",
        "| model | path | network ms | whole frame ms | Hz | 30 Hz |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['model']} | {r['path']} | unavailable: {r['error'][:80]} | | | |")
            continue
        fps = 1000.0 / r["frame_ms"]
        lines.append(
            f"| {r['model']} | {r['path']} | {r['network_ms']:.2f} | {r['frame_ms']:.2f} | {fps:.1f} | {'yes' if fps >= 30 else 'no'} |"
        )
    print("\n" + "\n".join(lines))
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                dict(
                    device=name,
                    torch=torch.__version__,
                    cpu_features=detect(import_torch=True).to_dict(),
                    size=[h, w],
                    rows=rows,
                ),
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
