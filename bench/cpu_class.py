"""Every measurement of a CPU class's row in docs/benchmarks.md ("By CPU class"), in one run.

    python bench/cpu_class.py --ckpt runs/quickstart/train/checkpoints/best.pt
                              --onnx runs/quickstart/model.onnx [--out cpu_class_report]
                              [--skip quantize,loop_random] [--smoke]

On a machine of a CPU class the tables lack (an AVX2-only EPYC, an AMX Xeon), after
``bash scripts/install.sh && bash scripts/quickstart.sh``, this runs one after the other, each
as its own process with its log under ``--out``:

1. ``info``: `depthnet info --model ONNX --json` (the CPU's features and what ``auto`` runs);
2. ``quantize``: `depthnet quantize ONNX` (both NNCF int8 variants of the trained model with
   their error on 16 held-out frames and their speed on this CPU);
3. ``int8_variants``: ``bench/int8_variants.py ONNX --profile`` (the variants against every
   float path, side by side, with the per-layer profiles: why int8 gains what it gains);
4. ``quick``: ``bench/deploy.py --quick --ckpt CKPT`` (depthnet_b4 and depthnet_b0 at 480x640:
   fp32 and int8 paths, the ``auto`` choice, GLPN-B4 eager, the floors; the trained
   depthnet_b0's int8 error; its wall time is the ``--quick`` figure of the row);
5. ``loop_model``: ``bench/loop.py --model ONNX --precision auto fp32`` (and bf16 where the
   CPU has it natively): the loop rates of the trained model as the ground station runs it;
6. ``loop_random``: ``bench/loop.py --backend openvino --models depthnet_b0 depthnet_b2
   depthnet_b4``: the loop rates of the three sizes.

``--out/summary.md`` lists each step's command, exit status and wall time and the CPU line, and
each step's JSON lies beside it; a failing step is reported and the next one runs. ``--smoke``
runs every step at 64x96 with one round (under two minutes): a check that the chain works on this
machine before the real run (10 minutes on the 2-core EPYC of docs/benchmarks.md). Nothing is downloaded: the
checkpoint and the model are the ones you point to.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
STEPS = ("info", "quantize", "int8_variants", "quick", "loop_model", "loop_random")
SMOKE = {  # 64x96, one round: every step in under two minutes (tests/test_bench_cpu_class.py)
    "quantize": [
        "--size",
        "64",
        "96",
        "--calibration-frames",
        "1",
        "--accuracy-frames",
        "1",
        "--eval-frames",
        "1",
    ]
    + ["--variants", "int8_nncf"],
    "int8_variants": ["--size", "64", "96", "--runs", "1", "--warmup", "0", "--pause", "0"],
    "quick": ["--model", "glpdepth_b0", "--height", "64", "--width", "96", "--no-glpn", "--runs", "1"]
    + ["--floor-size", "256", "--floor-max-s", "0.05"],
    "loop": ["--size", "64", "96", "--detector-side", "64", "--runs", "1", "--warmup", "0", "--seconds", "0"],
}


def commands(args, native_bf16: bool) -> dict[str, list[str]]:
    """The command line of each step (module docstring), ``--smoke`` sizes added."""
    py, out, onnx = sys.executable, Path(args.out), str(args.onnx)
    smoke = SMOKE if args.smoke else {}
    precisions = ["auto", "fp32", *(["bf16"] if native_bf16 else [])]
    loop_models = ["depthnet_b0"] if args.smoke else ["depthnet_b0", "depthnet_b2", "depthnet_b4"]
    return {
        "info": [py, "-m", "depthnet", "info", "--model", onnx, "--json"],
        "quantize": [py, "-m", "depthnet", "quantize", onnx, "--json", str(out / "quantize.json")]
        + smoke.get("quantize", []),
        "int8_variants": [py, str(BENCH / "int8_variants.py"), onnx, "--profile"]
        + ["--json", str(out / "int8_variants.json")]
        + smoke.get("int8_variants", []),
        "quick": [py, str(BENCH / "deploy.py"), "--quick", "--ckpt", str(args.ckpt)]
        + ["--json", str(out / "quick.json")]
        + smoke.get("quick", []),
        "loop_model": [py, str(BENCH / "loop.py"), "--model", onnx, "--precision", *precisions]
        + ["--json", str(out / "loop_model.json"), "--out-md", str(out / "loop_model.md")]
        + smoke.get("loop", []),
        "loop_random": [py, str(BENCH / "loop.py"), "--backend", "openvino", "--models", *loop_models]
        + ["--json", str(out / "loop_random.json"), "--out-md", str(out / "loop_random.md")]
        + smoke.get("loop", []),
    }


def run_step(name: str, cmd: list[str], out: Path) -> dict:
    """One step as its own process, its output in ``out/<name>.log`` (``info``: its standard
    output, the JSON record, in ``out/info.json``)."""
    log = out / f"{name}.log"
    print(f"[{time.strftime('%H:%M:%S')}] {name}: {' '.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    with open(log, "w") as f, open(out / "info.json" if name == "info" else os.devnull, "w") as record:
        stdout = record if name == "info" else f
        rc = subprocess.run(cmd, stdout=stdout, stderr=f if name == "info" else subprocess.STDOUT).returncode
    wall = time.perf_counter() - t0
    print(f"    exit {rc} in {wall:.0f} s (log {log})", flush=True)
    return {"step": name, "command": cmd, "rc": rc, "wall_s": wall, "log": str(log)}


def summary(results: list[dict], cpu_line: str, load: tuple[float, float]) -> str:
    lines = [
        f"CPU: {cpu_line}",
        f"load average {load[0]:.1f} at the start, {load[1]:.1f} at the end",
        "",
        "| step | exit | wall s | log | command |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        cmd = " ".join(Path(c).name if c == sys.executable else c for c in r["command"])
        lines.append(f"| {r['step']} | {r['rc']} | {r['wall_s']:.0f} | {Path(r['log']).name} | `{cmd}` |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/cpu_class.py", description=__doc__.split("\n")[0])
    p.add_argument("--ckpt", required=True, help="a trained depthnet checkpoint (the quickstart's best.pt)")
    p.add_argument("--onnx", required=True, help="the same model exported (the quickstart's model.onnx)")
    p.add_argument("--out", default="cpu_class_report", help="folder for the logs, JSONs and summary.md")
    p.add_argument("--skip", default="", help=f"comma-separated steps to leave out, of {', '.join(STEPS)}")
    p.add_argument("--smoke", action="store_true", help="every step at 64x96, one round (under two minutes)")
    args = p.parse_args(argv)
    skip = {s for s in args.skip.split(",") if s}
    if skip - set(STEPS):
        p.error(f"--skip: unknown steps {sorted(skip - set(STEPS))}; the steps are {', '.join(STEPS)}")
    for flag, path in (("--ckpt", args.ckpt), ("--onnx", args.onnx)):
        if not Path(path).is_file():
            p.error(f"{flag}: {path}: no such file")
    if Path(args.onnx).suffix.lower() != ".onnx":
        p.error(f"--onnx: {args.onnx}: not an .onnx file")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.md").write_text("")  # found before the work: the folder takes files
    except OSError as e:
        p.error(f"--out: {out}: cannot write there ({e.strerror or e})")

    from depthnet.runtime.cpu import detect

    features = detect()
    cpu_line = features.describe()
    print(f"cpu: {cpu_line}", flush=True)
    load0 = os.getloadavg()[0]
    results = [run_step(n, c, out) for n, c in commands(args, features.native_bf16).items() if n not in skip]
    load1 = os.getloadavg()[0]
    text = summary(results, cpu_line, (load0, load1))
    (out / "summary.md").write_text(text)
    (out / "summary.json").write_text(
        json.dumps({"cpu": features.to_dict(), "load_average": [load0, load1], "steps": results}, indent=2)
    )
    print(text)
    failed = [r["step"] for r in results if r["rc"] != 0]
    if failed:
        print(f"failed steps: {', '.join(failed)} (their logs are in {out})", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
