"""int8 with NNCF, OpenVINO's post-training quantiser: plain and accuracy-aware, error vs fp32 (torch-free).

    depthnet quantize model.onnx [--variants int8_nncf int8_nncf_acc] [--images DIR|GLOB|VIDEO ...]
        [--calibration-frames 8] [--accuracy-frames 4] [--eval-frames 16] [--size 480 640]
        [--max-drop 0.005] [--runtime-precisions fp32 [bf16]] [--overflow-fix enable] [--quantize-ends]
        [--json report.json]

Each variant is an OpenVINO IR next to the fp32 model (``model.int8_nncf.xml`` + ``.bin``) with
the fp32 model's metadata and its own ``precision``; it runs on ``--backend openvino``:

* ``int8_nncf``: `nncf.quantize` (post-training: activation ranges from calibration frames,
  int8 weights per channel, bias correction) with NNCF's transformer patterns (LayerNorm,
  Softmax, GELU and the attention's scaling stay in floating point); the network's first
  weighted layer (the patch embedding on the image) and its last (the convolution that gives
  the depth logits) stay floating point too, the common practice for post-training int8: both
  are small, and they are where an int8 rounding costs the most depth accuracy
  (docs/runtime.md has the measured trade). The weights take half the int8 range (NNCF's
  ``OverflowFix.ENABLE``, ``--overflow-fix enable``): without int8 dot products (AVX2,
  AVX-512 without VNNI) the CPU sums pairs of 8-bit products in 16 bits, which saturate on
  full-range weights, so the same IR loses more accuracy there than where it was measured (the
  trained quickstart depthnet_b0 at 240x320: 1.00 % abs rel with VNNI, 2.11 % on AVX2 kernels;
  with the half range 0.95 % and 0.94 %): with it the error record holds on every x86 CPU;
* ``int8_nncf_acc``: `nncf.quantize_with_accuracy_control`: the same quantisation, then the
  quantised layers that cost the most accuracy are reverted to floating point, one at a time,
  until the abs rel against the fp32 model on the accuracy frames is within ``max_drop``. The
  reverted layers run at the runtime's precision hint (fp32 or bf16).

Frames: calibration on unaugmented frames of the train split, the accuracy control on the
val split and the reported error on the test split (held out from both), all procedural
rooms of `depthnet.synthetic` unless the caller passes other frames; ``--images`` takes the
three disjoint sets from the user's own images and videos instead
(`depthnet.export.variants.frames_from_images`: frames of the camera the model will see, the
better calibration for a model trained on real data). The error is measured against the fp32
model run by ONNX Runtime (`depthnet.export.variants.depth_error`: abs rel
and the share of pixels within 1.25); a variant above ``RECOMMENDED_MAX_ABS_REL`` is marked
not recommended. Only errors measured on trained weights say anything about accuracy.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from depthnet.errors import InputError, ModelInputError
from depthnet.export.variants import depth_error, frames_from_images, median_ms, merge_errors, sample_frames
from depthnet.files import check_output_path
from depthnet.runtime.contract import DeployMetadata, file_sha256
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.runtime.openvino_runtime import (
    OpenVinoDepthModel,
    bf16_supported,
    read_ov_metadata,
    shared_core,
    signal_stack_kept,
    write_ov_metadata,
)

NNCF_PRECISIONS = {
    "int8_nncf": "NNCF post-training int8 (OpenVINO)",
    "int8_nncf_acc": "NNCF accuracy-aware int8: layers that cost accuracy stay floating point",
}
RECOMMENDED_MAX_ABS_REL = 0.01  # abs rel vs the same model's fp32: above it a variant is not recommended
DEFAULT_MAX_DROP = (
    0.005  # accuracy control target (abs rel vs fp32), half the limit: the margin for unseen frames
)
#: NNCF's overflow fix (weights in half the int8 range): all layers | the first only | none
OVERFLOW_FIX = ("enable", "first_layer_only", "disable")
DEFAULT_OVERFLOW_FIX = "enable"


def nncf_variant_path(onnx_path: str | Path, precision: str) -> Path:
    """``model.onnx`` -> ``model.int8_nncf.xml`` (the weights in ``model.int8_nncf.bin``)."""
    onnx_path = Path(onnx_path)
    return onnx_path.with_name(f"{onnx_path.stem}.{precision}.xml")


def fp32_agreement(compiled_model, items) -> tuple[float, list[float]]:
    """NNCF validation function: 1 - abs rel of the model's depth against the fp32 depth.

    `items` are ``(model_input, fp32_depth)`` pairs; a map with non-finite pixels scores 0.
    The fp32 model scores 1, so ``max_drop`` (absolute) is the largest abs rel allowed.
    """
    values = []
    for x, ref in items:
        err = depth_error(ref, compiled_model(x)[0])
        values.append(0.0 if err["nonfinite"] or not np.isfinite(err["abs_rel"]) else 1.0 - err["abs_rel"])
    return float(np.mean(values)), values


WEIGHTED_OPS = ("Convolution", "GroupConvolution", "MatMul", "ConvolutionBackpropData")


def end_layers(model) -> list[str]:
    """Friendly names of the first and the last weighted layer (`WEIGHTED_OPS`) of an
    OpenVINO model, in execution order: those `nncf_options` keeps in floating point."""
    names = [op.get_friendly_name() for op in model.get_ordered_ops() if op.get_type_name() in WEIGHTED_OPS]
    return list(dict.fromkeys(names[:1] + names[-1:]))


def nncf_options(
    model,
    subset_size: int,
    *,
    model_type: str | None = "transformer",
    fast_bias_correction: bool = True,
    float_ends: bool = True,
    overflow_fix: str = DEFAULT_OVERFLOW_FIX,
) -> dict[str, Any]:
    """The keyword arguments of `nncf.quantize` for depthnet's int8 variants (the deploy bench
    quantises with the same ones; `quantize_nncf` renames ``advanced_parameters`` for
    `nncf.quantize_with_accuracy_control`). ``overflow_fix``: one of `OVERFLOW_FIX`."""
    import nncf

    if overflow_fix not in OVERFLOW_FIX:
        raise ValueError(f"overflow_fix must be one of {OVERFLOW_FIX}, got {overflow_fix!r}")
    options: dict[str, Any] = {
        "subset_size": int(subset_size),
        "fast_bias_correction": fast_bias_correction,
        "advanced_parameters": nncf.AdvancedQuantizationParameters(
            overflow_fix=nncf.OverflowFix(overflow_fix)
        ),
    }
    if model_type == "transformer":
        options["model_type"] = nncf.ModelType.TRANSFORMER
    elif model_type is not None:
        raise ValueError(f"model_type must be 'transformer' or None, got {model_type!r}")
    if float_ends:
        options["ignored_scope"] = nncf.IgnoredScope(names=end_layers(model))
    return options


def quantize_nncf(
    src: str | Path,
    dst: str | Path,
    calibration_frames: Sequence[np.ndarray],
    *,
    accuracy_frames: Sequence[np.ndarray] | None = None,
    max_drop: float = DEFAULT_MAX_DROP,
    model_type: str | None = "transformer",
    fast_bias_correction: bool = True,
    float_ends: bool = True,
    overflow_fix: str = DEFAULT_OVERFLOW_FIX,
    max_iterations: int | None = None,
) -> dict[str, Any]:
    """Quantise the fp32 model `src` (ONNX or IR) to an int8 OpenVINO IR at `dst`.

    Without ``accuracy_frames``: `nncf.quantize` on the calibration frames (``int8_nncf``).
    With them: `nncf.quantize_with_accuracy_control`, reverting layers until the abs rel
    against fp32 on those frames is <= ``max_drop`` (``int8_nncf_acc``; ``max_iterations``
    caps the number of reverted layers). Frames are BGR uint8 at the size to calibrate at.
    ``float_ends=False`` quantises the first and the last weighted layer too, ``overflow_fix``
    sets NNCF's (`nncf_options`). Returns ``{"path", "precision", "quantize_s",
    "fake_quantize", "overflow_fix"}`` (the number of FakeQuantize nodes left: the accuracy
    control's reverted layers are missing from it).
    """
    import nncf
    import openvino as ov

    if not calibration_frames:
        raise ValueError("NNCF quantisation needs calibration frames")
    fp32 = OpenVinoDepthModel(src, "fp32", shape="dynamic", cache=False)  # prepares inputs, gives references
    calib = nncf.Dataset([fp32.graph_input(f) for f in calibration_frames])
    model = shared_core().read_model(str(src))
    meta: DeployMetadata = read_ov_metadata(model, source=str(src))
    options = nncf_options(
        model,
        len(calibration_frames),
        model_type=model_type,
        fast_bias_correction=fast_bias_correction,
        float_ends=float_ends,
        overflow_fix=overflow_fix,
    )
    t0 = time.perf_counter()
    with signal_stack_kept():  # NNCF compiles each model it runs on a Core of its own
        if accuracy_frames:
            items = [(x, fp32.run(x)) for x in (fp32.graph_input(f) for f in accuracy_frames)]
            restorer = nncf.quantization.advanced_parameters.AdvancedAccuracyRestorerParameters()
            if max_iterations is not None:
                restorer.max_num_iterations = int(max_iterations)
            quantized = nncf.quantize_with_accuracy_control(
                model,
                calib,
                nncf.Dataset(items, lambda item: item[0]),
                fp32_agreement,
                max_drop=float(max_drop),
                drop_type=nncf.DropType.ABSOLUTE,
                advanced_accuracy_restorer_parameters=restorer,
                advanced_quantization_parameters=options.pop("advanced_parameters"),
                **options,
            )
            precision = "int8_nncf_acc"
        else:
            quantized = nncf.quantize(model, calib, **options)
            precision = "int8_nncf"
    seconds = time.perf_counter() - t0
    meta.precision = precision
    write_ov_metadata(quantized, meta)
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    ov.save_model(quantized, str(dst), compress_to_fp16=False)  # the float layers keep fp32 weights
    fake_quantize = sum(op.get_type_name() == "FakeQuantize" for op in quantized.get_ops())
    return {
        "path": str(dst),
        "precision": precision,
        "quantize_s": seconds,
        "fake_quantize": fake_quantize,
        "overflow_fix": overflow_fix,
    }


def measure_variant(
    fp32_path: str | Path, variant_path: str | Path, frames: Sequence[np.ndarray], precision: str = "fp32"
) -> dict[str, float]:
    """Error of an OpenVINO variant (run with the `precision` hint) against the fp32 ONNX model
    in ONNX Runtime, over BGR frames (`depth_error`, merged by `merge_errors`)."""
    reference = OnnxDepthModel(fp32_path)
    test = OpenVinoDepthModel(variant_path, precision, size=frames[0].shape[:2], cache=False)
    return merge_errors([depth_error(reference.predict(f), test.predict(f)) for f in frames])


class SpeedReference:
    """The float path `auto` gives OpenVINO on this CPU instead of an int8 variant (the fp32
    model with the bf16 hint where bf16 is native, else fp32), compiled once at ``size``;
    `speed` times a variant against it for the variant's error record."""

    def __init__(self, fp32_path: str | Path, size: tuple[int, int]):
        from depthnet.runtime.cpu import detect

        features = detect()
        self.cpu_class = features.class_label
        self.hint = features.float_precision
        self.size = tuple(size)
        self.float = OpenVinoDepthModel(fp32_path, self.hint, size=self.size, cache=False)

    def speed(self, variant_path: str | Path, frame: np.ndarray) -> dict[str, Any]:
        """`depthnet.runtime.auto.speed_record` of the variant against the float path, on `frame`."""
        from depthnet.runtime.auto import speed_record

        int8 = OpenVinoDepthModel(variant_path, self.hint, size=self.size, cache=False)
        x_int8, x_float = int8.prepare(frame)[0], self.float.prepare(frame)[0]
        ms = median_ms({"int8": lambda: int8.run(x_int8), "float": lambda: self.float.run(x_float)})
        return speed_record(self.cpu_class, ms["int8"], ms["float"], f"openvino {self.hint}")


def make_nncf_variants(
    fp32_path: str | Path,
    variants: Sequence[str] = ("int8_nncf", "int8_nncf_acc"),
    *,
    calibration_frames: Sequence[np.ndarray],
    accuracy_frames: Sequence[np.ndarray] = (),
    eval_frames: Sequence[np.ndarray] = (),
    runtime_precisions: Sequence[str] = ("fp32",),
    max_drop: float = DEFAULT_MAX_DROP,
    **options: Any,
) -> dict[str, dict[str, Any]]:
    """Write each NNCF variant next to the fp32 model and measure it on ``eval_frames`` with
    each runtime precision hint; returns ``{"int8_nncf+fp32": {"path", "abs_rel", ...}}``."""
    unknown = [v for v in variants if v not in NNCF_PRECISIONS]
    if unknown:
        raise ValueError(f"unknown NNCF variants {unknown}; expected some of {list(NNCF_PRECISIONS)}")
    if "int8_nncf_acc" in variants and not accuracy_frames:
        raise ValueError("int8_nncf_acc needs accuracy frames (held out from the calibration frames)")
    results = {}
    reference = SpeedReference(fp32_path, eval_frames[0].shape[:2]) if eval_frames else None
    for variant in variants:
        info = quantize_nncf(
            fp32_path,
            nncf_variant_path(fp32_path, variant),
            calibration_frames,
            accuracy_frames=accuracy_frames if variant == "int8_nncf_acc" else None,
            max_drop=max_drop,
            **options,
        )
        for precision in runtime_precisions:
            row = dict(info, runtime_precision=precision)
            if eval_frames:
                row.update(measure_variant(fp32_path, info["path"], eval_frames, precision))
                row["recommended"] = bool(row["abs_rel"] <= RECOMMENDED_MAX_ABS_REL and row["nonfinite"] == 0)
            results[f"{variant}+{precision}"] = row
        measured = [r for k, r in results.items() if k.startswith(f"{variant}+") and "abs_rel" in r]
        if measured:  # the record `depthnet.runtime.auto` looks for: the worst hint's, and the speed
            from depthnet.runtime.auto import measured_on, write_error_record

            worst = max(measured, key=lambda r: r["abs_rel"])
            speed = reference.speed(info["path"], eval_frames[0])
            for r in measured:
                r["speed"] = speed
            write_error_record(
                info["path"],
                worst,
                frames=len(eval_frames),
                reference="fp32 ONNX Runtime",
                speed=speed,
                measured_on=measured_on(),
                model_sha256=file_sha256(fp32_path),
            )
    return results


def format_nncf_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    lines = [
        "| variant | float layers | abs rel vs fp32 | share within 1.25 | max abs (m) | FakeQuantize | recommended |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results.values():
        fq = r["fake_quantize"]
        if "abs_rel" not in r:
            lines.append(f"| {r['precision']} | {r['runtime_precision']} | not measured | | | {fq} | |")
            continue
        lines.append(
            f"| {r['precision']} | {r['runtime_precision']} | {100 * r['abs_rel']:.3f}% | "
            f"{100 * r['delta_1.25']:.2f}% | {r['max_abs']:.4f} | {fq} | "
            f"{'yes' if r['recommended'] else 'no'} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="depthnet quantize", description=__doc__.split("\n")[0])
    p.add_argument("model", help="the fp32 ONNX model that `depthnet export` wrote")
    p.add_argument(
        "--variants", nargs="+", default=["int8_nncf", "int8_nncf_acc"], choices=list(NNCF_PRECISIONS),
        help="int8_nncf: plain post-training int8; int8_nncf_acc: layers that cost accuracy reverted to float",
    )  # fmt: skip
    p.add_argument(
        "--images", nargs="+", metavar="DIR|GLOB|FILE|VIDEO",
        help="your own frames: images and videos (folders searched recursively, globs, files) for the "
        "calibration, the accuracy control and the held-out error, disjoint sets (default: procedural synthetic rooms)",
    )  # fmt: skip
    p.add_argument(
        "--size", type=int, nargs=2, default=[480, 640], metavar=("H", "W"),
        help="the frame size the variants are calibrated and measured at (the camera's)",
    )  # fmt: skip
    p.add_argument(
        "--calibration-frames",
        type=int,
        default=8,
        help="frames for the activation ranges (synthetic: train split)",
    )
    p.add_argument(
        "--accuracy-frames",
        type=int,
        default=4,
        help="frames for the accuracy control (synthetic: val split)",
    )
    p.add_argument(
        "--eval-frames", type=int, default=16,
        help="held-out frames for the reported error, the one auto reads (synthetic: test split; scenes vary, "
        "4 frames can miss 1 %%)",
    )  # fmt: skip
    p.add_argument(
        "--max-drop", type=float, default=DEFAULT_MAX_DROP, help="accuracy control: abs rel vs fp32"
    )
    p.add_argument(
        "--runtime-precisions", nargs="+", choices=["fp32", "bf16"],
        help="OpenVINO precision hints the variants' float layers are measured in (default: fp32, and bf16 where "
        "the CPU runs it: AMX or AVX512-BF16)",
    )  # fmt: skip
    p.add_argument(
        "--overflow-fix", choices=OVERFLOW_FIX, default=DEFAULT_OVERFLOW_FIX,
        help="NNCF's overflow fix: weights in half the int8 range in every layer (enable: the error then holds on "
        "CPUs without int8 dot products, AVX2 and AVX-512 without VNNI, whose 16-bit sums saturate), the first only, or none",
    )  # fmt: skip
    p.add_argument(
        "--quantize-ends",
        action="store_true",
        help="quantise the first and the last weighted layer too (default: they stay floating point)",
    )
    p.add_argument("--seed", type=int, default=0, help="which synthetic rooms / how --images are dealt")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)
    if min(args.calibration_frames, args.accuracy_frames, args.eval_frames) < 1 or not 0 < args.max_drop < 1:
        p.error("frame counts must be >= 1 and --max-drop in (0, 1)")
    if args.runtime_precisions is None:
        args.runtime_precisions = ["fp32"] + (["bf16"] if bf16_supported() else [])
    elif "bf16" in args.runtime_precisions and not bf16_supported():  # before the minutes of quantising
        p.error("--runtime-precisions bf16: OpenVINO runs no bf16 on this CPU (it needs AMX or AVX512-BF16)")
    model = Path(args.model)
    if not model.is_file() or model.suffix.lower() != ".onnx":
        raise ModelInputError(f"{model}: not an ONNX file (the fp32 model that `depthnet export` wrote)")
    for variant in args.variants:  # found before the work: the variants go next to the model
        check_output_path(nncf_variant_path(model, variant), f"the {variant} variant", replace=True)
    if args.json:
        check_output_path(args.json, "--json", replace=True)
    h, w = args.size
    # the accuracy-control frames serve only the accuracy-aware variant's search
    accuracy_frames = args.accuracy_frames if "int8_nncf_acc" in args.variants else 0
    counts = (args.calibration_frames, accuracy_frames, args.eval_frames)
    if args.images:
        try:
            (calib, accuracy, held_out), skipped = frames_from_images(args.images, counts, h, w, args.seed)
        except (FileNotFoundError, ValueError) as e:  # found before the work, named as the flag
            raise InputError(f"--images: {e}") from e
        for line in skipped:
            print(f"skipped an unreadable image or frame: {line}", file=sys.stderr)
        source = f"frames of --images ({len(skipped)} unreadable files or frames skipped)"
    else:
        calib, accuracy, held_out = (
            sample_frames(n, h, w, args.seed, split=split)
            for n, split in zip(counts, ("train", "val", "test"))
        )
        source = "synthetic frames (train / val / test rooms)"
    results = make_nncf_variants(
        args.model,
        args.variants,
        calibration_frames=calib,
        accuracy_frames=accuracy,
        eval_frames=held_out,
        runtime_precisions=args.runtime_precisions,
        max_drop=args.max_drop,
        float_ends=not args.quantize_ends,
        overflow_fix=args.overflow_fix,
    )
    print(
        f"NNCF int8 vs fp32 (ONNX Runtime) on {len(held_out)} held-out {source} at {h}x{w} "
        f"(calibrated on {len(calib)}, accuracy control on {len(accuracy)}, all disjoint):"
    )
    print(format_nncf_table(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
