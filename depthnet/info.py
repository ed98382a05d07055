"""``depthnet info``: this machine's CPU features, what ``auto`` picks on it, and the runtimes'
versions (base install only: torch is neither needed nor imported).

    depthnet info [--json] [--model PATH]

With ``--model``, the choice for that file (its measured int8 variants included); without, the
choice for each kind of model (a checkpoint, an ONNX file, an OpenVINO IR) and for each
installed runtime.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from collections.abc import Sequence
from importlib import metadata
from typing import Any

from depthnet import __version__
from depthnet.runtime.auto import installed_backends, measured_int8, resolve
from depthnet.runtime.cpu import MODEL_KINDS, choose, detect

RUNTIMES = ("onnxruntime", "openvino", "nncf", "torch", "py-cpuinfo", "numpy", "opencv-python-headless")
_EXAMPLE = {"checkpoint": "model.pt", "onnx": "model.onnx", "openvino_ir": "model.xml"}


def versions() -> dict[str, str | None]:
    """Installed distribution versions (from the package metadata: nothing is imported)."""
    out: dict[str, str | None] = {"python": platform.python_version(), "depthnet": __version__}
    for name in RUNTIMES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def report(model: str | None = None, import_torch: bool = False) -> dict[str, Any]:
    """The record `main` prints: features, choices, versions."""
    features = detect(import_torch)
    installed = installed_backends()
    choices: dict[str, Any] = {}
    for kind in MODEL_KINDS:
        c = choose(features, installed, kind)
        choices[kind] = c._asdict()
    per_backend = {}
    for backend in sorted(installed & {"onnxruntime", "openvino"}):
        c = choose(features, {backend}, "onnx")
        per_backend[backend] = c._asdict()
    out = {
        "cpu": features.to_dict(),
        "installed_backends": sorted(installed),
        "auto": choices,
        "auto_per_backend": per_backend,
        "versions": versions(),
    }
    if model:
        out["model"] = resolve(model, "auto", "auto", features=features, installed=installed).to_dict()
        out["model"]["measured_int8"] = measured_int8(model)
    return out


def text(rec: dict[str, Any]) -> str:
    cpu = rec["cpu"]
    peaks = ", ".join(f"{k} {v:.0f}" for k, v in cpu["peak_gflops"].items() if v)
    lines = [
        f"cpu       {cpu['name']} ({cpu['arch']}, {cpu['vendor'] or 'vendor unknown'})",
        f"cores     {cpu['physical_cores']} physical, {cpu['logical_cpus']} logical; clock "
        + (f"{cpu['hz'] / 1e9:.2f} GHz" if cpu["hz"] else "unknown"),
        f"class     {cpu['class_label']}",
        f"vector    {cpu['vector']}{' + FMA' if 'fma' in cpu['flags'] else ''}",
        f"bf16      {cpu['native_bf16'] or 'emulated (no AMX-BF16 / AVX512-BF16): slower than fp32'}",
        f"int8      {cpu['int8_dot'] or 'no dot-product instructions (AVX2 multiply-adds)'}",
        f"flags     {', '.join(cpu['flags']) or '-'}",
        f"openvino  {', '.join(cpu['openvino_caps']) if cpu['openvino_caps'] else 'not installed'}",
        f"torch     {cpu['torch_capability'] or 'not consulted (not imported)'}",
        f"peak      {peaks} GFLOP/s (GOP/s int8): vector lanes x 2 x {cpu['fma_units']} FMA units x cores x clock",
        f"sources   {', '.join(cpu['sources']) or 'none'}",
        "",
        f"auto      (installed runtimes: {', '.join(rec['installed_backends'])})",
    ]
    for kind, c in rec["auto"].items():
        lines.append(f"  {_EXAMPLE[kind]:<11} -> {c['backend']} {c['precision']}: {c['reason']}")
    for backend, c in rec["auto_per_backend"].items():
        lines.append(f"  --backend {backend:<11} -> {c['precision']}")
    if "model" in rec:
        m = rec["model"]
        lines.append(f"  {m['path']} -> {m['backend']} {m['precision']}: {m['reason']}")
    lines += ["", "versions  " + ", ".join(f"{k} {v}" for k, v in rec["versions"].items() if v)]
    missing = [k for k, v in rec["versions"].items() if v is None]
    if missing:
        lines.append(f"missing   {', '.join(missing)}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="depthnet info", description=(__doc__ or "").split("\n")[0])
    p.add_argument("--json", action="store_true", help="print the record as JSON")
    p.add_argument("--model", help="also the auto choice for this model file")
    p.add_argument("--torch", action="store_true", help="also PyTorch's CPU capability (imports torch)")
    args = p.parse_args(argv)
    rec = report(args.model, import_torch=args.torch)
    print(json.dumps(rec, indent=2, default=str) if args.json else text(rec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
