"""ONNX export of depthnet networks: export, checks, parity with PyTorch, the CLI's job (torch).

`export/onnx_export.py` (config ``configs/export.yaml``) is a thin CLI over `run_export`. The
models it writes follow the contract of `depthnet.runtime.contract`; the ground station and
``bench/deploy.py`` read them back through `depthnet.runtime.OnnxDepthModel`.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

import depthnet.data
from depthnet.calibration import LinearCorrection
from depthnet.camera import SIZE_MULTIPLE
from depthnet.checkpoint import check_finite_weights
from depthnet.errors import (
    ExportError,
    ModelInputError,
    ParityError,
    ProviderUnavailableError,
)
from depthnet.export.graph import DeployGraph
from depthnet.export.variants import (
    check_precisions,
    format_precision_table,
    make_reduced_precision,
    precision_variant_path,
    sample_frames,
)
from depthnet.files import check_output_path
from depthnet.follow.correction import inverted_correction_warning
from depthnet.inference import frame_to_tensor, normalize, predict_depth
from depthnet.logs import FILE_ONLY, logging_to
from depthnet.models.pretrained import from_pretrained, run_pretrained_export
from depthnet.runtime.contract import (
    DEPTH_OUTPUT,
    FRAME_INPUT,
    IMAGE_INPUT,
    DeployMetadata,
    file_sha256,
    write_metadata,
)
from depthnet.runtime.onnx_runtime import make_session
from depthnet.runtime.openvino_runtime import openvino_available, report_openvino_parity

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_PARITY_ATOL",
    "EXPORTERS",
    "MIN_OPSET",
    "ExportError",
    "ExportReport",
    "ModelInputError",
    "ParityError",
    "ProviderUnavailableError",
    "check_onnx",
    "export_onnx",
    "parity_check",
    "run_export",
]

EXPORTERS = ("torchscript", "dynamo")
MIN_OPSET = 17  # LayerNormalization entered the ONNX standard in opset 17 (ONNX operator changelog)
DEFAULT_PARITY_ATOL = 1e-3  # metres


@contextlib.contextmanager
def _quiet_export():
    """torch.onnx prints pages of progress/diagnostics; keep them out of the CLI output."""
    loggers = [
        logging.getLogger(n)
        for n in ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript", "torch.fx")
    ]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def export_onnx(
    model: nn.Module,
    output: str | Path,
    *,
    exporter: str = "torchscript",
    opset: int = MIN_OPSET,
    embed_preprocessing: bool = False,
    resize_to_multiple: bool = False,
    correction=None,
    example_size: Sequence[int] = (64, 96),
    checkpoint: str | Path | None = None,
) -> DeployMetadata:
    """Export `model` (a `DepthNetwork`, eval mode) to ONNX with dynamic batch/height/width and
    the depthnet metadata; returns the metadata written. The graph outputs the raw depth;
    `correction` (a `LinearCorrection`) is stored in the metadata only, for the runner's
    read-out distances. Checks are separate (`check_onnx`, `parity_check`)."""
    import onnx

    if exporter not in EXPORTERS:
        raise ValueError(f"exporter must be one of {EXPORTERS}, got {exporter!r}")
    if isinstance(opset, bool) or not isinstance(opset, int) or opset < MIN_OPSET:
        raise ValueError(f"opset must be an integer >= {MIN_OPSET} (LayerNormalization), got {opset!r}")
    h, w = (int(v) for v in example_size)
    if h % SIZE_MULTIPLE or w % SIZE_MULTIPLE:
        raise ValueError(f"example_size must be multiples of {SIZE_MULTIPLE}, got {h}x{w}")
    model = model.eval()
    graph = DeployGraph(
        model,
        embed_preprocessing=embed_preprocessing,
        resize_to_multiple=resize_to_multiple,
    ).eval()
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)

    if embed_preprocessing:
        example = torch.randint(0, 256, (h, w, 3), dtype=torch.uint8)
        input_name, in_axes, out_axes = FRAME_INPUT, {0: "height", 1: "width"}, {2: "height", 3: "width"}
    else:
        # batch 2: torch.export specialises a size-1 dimension to a constant
        example = torch.randn(2, 3, h, w)
        input_name = IMAGE_INPUT
        in_axes = {0: "batch", 2: "height", 3: "width"}
        out_axes = dict(in_axes)

    with torch.no_grad(), _quiet_export():
        if exporter == "torchscript":
            torch.onnx.export(
                graph,
                (example,),
                str(output),
                dynamo=False,
                opset_version=int(opset),
                input_names=[input_name],
                output_names=[DEPTH_OUTPUT],
                dynamic_axes={input_name: in_axes, DEPTH_OUTPUT: out_axes},
                do_constant_folding=True,
            )
        else:
            Dim = torch.export.Dim
            if resize_to_multiple:
                hd, wd = Dim("height", min=SIZE_MULTIPLE, max=8192), Dim("width", min=SIZE_MULTIPLE, max=8192)
            else:  # the network needs multiples of 32: declare them as such
                hd = SIZE_MULTIPLE * Dim("height_blocks", min=1, max=256)
                wd = SIZE_MULTIPLE * Dim("width_blocks", min=1, max=256)
            if embed_preprocessing:
                shapes = {"x": {0: hd, 1: wd}}
            else:
                shapes = {"x": {0: Dim("batch", min=1, max=1024), 2: hd, 3: wd}}
            program = torch.onnx.export(
                graph,
                (example,),
                dynamo=True,
                opset_version=int(opset),
                input_names=[input_name],
                output_names=[DEPTH_OUTPUT],
                dynamic_shapes=shapes,
                optimize=True,
                verbose=False,
            )
            program.save(str(output))

    proto = onnx.load(str(output))
    actual_opset = max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx"))
    meta = DeployMetadata.create(
        model.config.to_dict(),
        embed_preprocessing=embed_preprocessing,
        resize_to_multiple=resize_to_multiple,
        correction=correction,
        exporter=exporter,
        opset=actual_opset,
        checkpoint="" if checkpoint is None else Path(checkpoint).name,
        checkpoint_sha256="" if checkpoint is None else file_sha256(checkpoint),
    )
    _rename_dims(proto, meta)
    write_metadata(proto, meta)
    proto.doc_string = (
        f"depthnet {meta.model_name} monocular depth (metres); see metadata_props and docs/deployment.md"
    )
    onnx.save(proto, str(output))
    return meta


def _rename_dims(proto, meta: DeployMetadata) -> None:
    """Give the dynamic dimensions the same readable names whatever the exporter; the output is
    (batch, 1, height, width) for the frame model too (its batch is 1 at run time)."""
    names = ["height", "width", None] if meta.embedded_preprocessing else ["batch", None, "height", "width"]
    for value, dims in (
        (proto.graph.input[0], names),
        (proto.graph.output[0], ["batch", 1, "height", "width"]),
    ):
        for dim, name in zip(value.type.tensor_type.shape.dim, dims):
            if name is not None and not dim.HasField("dim_value"):
                setattr(dim, "dim_value" if isinstance(name, int) else "dim_param", name)


def check_onnx(path: str | Path) -> None:
    """``onnx.checker.check_model(full_check=True)`` (also runs strict shape inference)."""
    import onnx

    onnx.checker.check_model(onnx.load(str(path)), full_check=True)


def parity_check(
    model: nn.Module,
    onnx_path: str | Path,
    meta: DeployMetadata,
    sizes: Iterable[Sequence[int]],
    *,
    atol: float = DEFAULT_PARITY_ATOL,
    seed: int = 0,
    provider: str = "cpu",
    batch: int = 1,
) -> list[dict[str, Any]]:
    """Max |ORT - PyTorch| (metres) per input size.

    The PyTorch side is the package's inference path, not the export wrapper:
    ``predict_depth(model, images01, resize_to_multiple=...)`` on the [0, 1] RGB batch, with
    `frame_to_tensor` for the uint8 BGR frame models (raw depth; with the correction only for
    a model whose graph applies it, ``correction_embedded``; this exporter never embeds it).
    """
    session = make_session(onnx_path, provider)
    correction = meta.correction if meta.correction_in_graph else None
    gen = torch.Generator().manual_seed(seed)
    rows = []
    for i, (h, w) in enumerate(sizes):
        h, w = int(h), int(w)
        if meta.embedded_preprocessing:
            frame = torch.randint(0, 256, (h, w, 3), dtype=torch.uint8, generator=gen).numpy()
            images01 = frame_to_tensor(frame)
            feed, b = frame, 1
        else:
            b = batch if i == 0 else max(1, batch + 1)  # a second batch size checks the dynamic batch axis
            images01 = torch.rand(b, 3, h, w, generator=gen)
            feed = normalize(images01, meta.input_mean, meta.input_std).numpy()
        ref = predict_depth(
            model, images01, resize_to_multiple=meta.resize_in_graph, correction=correction
        ).numpy()
        t0 = time.perf_counter()
        out = session.run(None, {session.get_inputs()[0].name: feed})[0]
        ms = 1000 * (time.perf_counter() - t0)
        if out.shape != ref.shape:
            raise ParityError(f"ONNX output shape {out.shape} != PyTorch {ref.shape} for input {h}x{w}")
        err = float(np.max(np.abs(out.astype(np.float64) - ref)))
        rows.append(
            {"height": h, "width": w, "batch": b, "max_abs_m": err, "ok": bool(err <= atol), "ort_ms": ms}
        )
    return rows


# ----------------------------------------------------------------------------- the CLI's job
@dataclass
class ExportReport:
    output: str
    metadata: dict[str, str]
    export_s: float
    checked: bool
    parity: list[dict[str, Any]] = field(default_factory=list)
    parity_ok: bool = True
    openvino_parity: list[dict[str, Any]] = field(default_factory=list)
    precisions: dict[str, dict[str, Any]] = field(default_factory=dict)


def _discard(path: Path, error: BaseException) -> str:
    """Remove a partial file after `error`; a failure to remove it is noted on `error`, never raised
    over it (the cleanup never masks the original error). Returns the note ("" when removed)."""
    try:
        path.unlink(missing_ok=True)
    except OSError as e:
        note = f" (the partial file {path} could not be removed: {e.strerror or e})"
        error.add_note(note.strip(" ()"))
        return note
    return ""


def _check_outputs(cfg, output: Path, precisions: list[str]) -> None:
    """Every path the export will write, checked before the checkpoint is even loaded."""
    check_output_path(output, "output", replace=True)  # written as <output>.tmp, renamed into place
    for precision in precisions:
        check_output_path(precision_variant_path(output, precision), f"output ({precision} variant)")
    if cfg.get("report"):
        check_output_path(cfg.report, "report")


def run_export(
    cfg, model: nn.Module | None = None, echo: Callable[[str], None] | None = None
) -> ExportReport | Path:
    """`_run_export` with its lines logged next to the model it leaves, ``<output stem>.log`` (or
    ``<stem>.parity_failed.log``; none when no model is left), and, unless `echo` takes them, on
    the console (`depthnet.logs`). ``format=pretrained`` writes the Hugging Face Hub folder
    instead (`depthnet.models.pretrained.run_pretrained_export`) and returns it."""
    if cfg.get("format", "onnx") != "onnx":
        return run_pretrained_export(cfg, model, echo)
    output = Path(cfg.output)
    check_output_path(output, "output", replace=True)  # before the log file beside it is opened
    log_tmp, keep = output.with_name(f"{output.stem}.log.tmp"), output.with_suffix(".log")
    try:
        with logging_to(log_tmp, console=echo is None):
            try:
                return _run_export(cfg, model, lambda m: (log.info("%s", m), echo and echo(m)))
            except ParityError as e:  # the CLI prints the error line; the log keeps it too
                keep = output.with_name(f"{output.stem}.parity_failed.log")
                log.error("%s", e, extra=FILE_ONLY)
                raise
            except BaseException:
                keep = None
                raise
    finally:  # the log's own cleanup never masks the error that stopped the export
        with contextlib.suppress(OSError):
            if keep is None or not log_tmp.exists():
                log_tmp.unlink(missing_ok=True)
            else:
                log_tmp.replace(keep)


def _run_export(cfg, model: nn.Module | None, echo: Callable[[str], None]) -> ExportReport:
    """Everything ``export/onnx_export.py`` does, from a composed ``configs/export.yaml``.

    Checks the options and every output path (OutputPathError) first, loads ``cfg.ckpt_path``
    (unless `model` is given; weights with NaN/inf are refused), exports, checks, runs the
    parity check and the reduced-precision variants (calibration frames from the ``data``
    config's train split, error frames from its val split; synthetic rooms by default). The
    model is written to ``<output>.tmp`` and moved to ``output`` only when the checks pass; on
    a parity failure it is kept as ``<output stem>.parity_failed.onnx`` and `ParityError` is
    raised. Whatever fails, the ``.tmp`` file is removed, and a failure to remove it never
    replaces the original error.
    """
    precisions = check_precisions(cfg.precisions or [])  # before the minutes of export and parity
    output = Path(cfg.output)
    _check_outputs(cfg, output, precisions)
    correction = LinearCorrection.from_yaml(cfg.calibration) if cfg.get("calibration") else None
    warning = inverted_correction_warning(correction, str(cfg.get("calibration")))
    if warning:
        echo(warning)
    ckpt_path = None
    if model is None:
        ckpt_path = cfg.ckpt_path
        model = from_pretrained(ckpt_path)
    check_finite_weights(model.state_dict(), str(ckpt_path or type(model).__name__))
    model = model.eval()
    tmp = output.with_name(output.name + ".tmp")

    t0 = time.perf_counter()
    try:
        meta = export_onnx(
            model,
            tmp,
            exporter=cfg.exporter,
            opset=cfg.opset,
            embed_preprocessing=cfg.embed_preprocessing,
            resize_to_multiple=cfg.resize_to_multiple,
            correction=correction,
            example_size=tuple(cfg.example_size),
            checkpoint=ckpt_path,
        )
        export_s = time.perf_counter() - t0
        echo(
            f"exported {meta.model_name} ({meta.encoder}) with the {cfg.exporter} exporter, opset {meta.opset}, "
            f"input {meta.input_name}: {meta.input_dtype} {meta.input_layout} {meta.color_order}, in {export_s:.1f} s"
        )
        if correction is not None:
            echo(
                f"correction c_o={correction.c_o:g}, c_s={correction.c_s:g} stored in the metadata: the graph "
                "outputs the raw depth, the ground station corrects the read-out distances"
            )
        report = ExportReport(output=str(output), metadata=meta.to_props(), export_s=export_s, checked=False)
        if cfg.check:
            check_onnx(tmp)
            report.checked = True
            echo("onnx.checker.check_model(full_check=True): ok")
    except BaseException as e:
        note = _discard(tmp, e)  # no half-written or unchecked model is left behind
        if not isinstance(e, Exception) or isinstance(e, ValueError):  # Ctrl-C; bad options: exit 2
            raise
        raise ExportError(
            f"exporting {ckpt_path or type(model).__name__} to {output} failed: {type(e).__name__}: {e}{note}"
        ) from e

    try:
        if cfg.parity.enabled:
            _parity(cfg, model, tmp, meta, output, report, echo)
            _openvino_parity(cfg, tmp, meta, output, report, echo)
        try:
            os.replace(tmp, output)  # same folder: atomic
        except OSError as e:
            raise ExportError(f"writing {output} failed ({e.strerror or e}); no model was written") from e
    except BaseException as e:
        if not isinstance(e, ParityError):  # a parity failure keeps the model aside itself
            _discard(tmp, e)
        raise
    echo(f"wrote {output}")

    try:
        if precisions:
            report.precisions = _reduced_precision(cfg, output, precisions, echo)
        if cfg.get("report"):
            Path(cfg.report).parent.mkdir(parents=True, exist_ok=True)
            Path(cfg.report).write_text(json.dumps(asdict(report), indent=2))
            echo(f"wrote {cfg.report}")
    except OSError as e:
        name = e.filename or cfg.get("report") or output.parent
        raise ExportError(f"{name}: writing failed ({e.strerror or e}); {output} itself was written") from e
    return report


def _parity(cfg, model, tmp: Path, meta, output: Path, report: ExportReport, echo) -> None:
    """The parity check of `run_export` on the unchecked ``tmp`` model; ParityError keeps it aside."""
    rows = parity_check(
        model,
        tmp,
        meta,
        cfg.parity.sizes,
        atol=cfg.parity.atol,
        seed=cfg.parity.seed,
        provider=cfg.provider,
        batch=cfg.parity.batch,
    )
    report.parity = rows
    report.parity_ok = all(r["ok"] for r in rows)
    for r in rows:
        echo(
            f"parity {r['height']}x{r['width']} batch {r['batch']}: max |ORT - PyTorch| = {r['max_abs_m']:.2e} m "
            f"(tolerance {cfg.parity.atol:g}) {'ok' if r['ok'] else 'FAILED'}"
        )
    if not report.parity_ok:
        failed = output.with_name(f"{output.stem}.parity_failed{output.suffix}")
        try:
            os.replace(tmp, failed)
        except OSError as e:
            error = ParityError(
                f"parity check failed; the model could not be kept as {failed} ({e.strerror or e})"
            )
            raise error from e
        raise ParityError(f"parity check failed; model kept for inspection as {failed}")


def _openvino_parity(cfg, tmp: Path, meta, output: Path, report: ExportReport, echo) -> None:
    """OpenVINO fp32 vs ONNX Runtime fp32 (``parity.openvino``: auto = when openvino is installed)."""
    wanted = cfg.parity.get("openvino", "auto")
    if wanted not in (True, False, "auto"):
        tmp.unlink(missing_ok=True)
        raise ValueError(f"parity.openvino must be true, false or auto, got {wanted!r}")
    if wanted is False or (wanted == "auto" and not openvino_available()):
        return
    report.openvino_parity = report_openvino_parity(tmp, meta, cfg.parity, echo, provider=cfg.provider)
    if not all(r["ok"] for r in report.openvino_parity):
        failed = output.with_name(f"{output.stem}.parity_failed{output.suffix}")
        os.replace(tmp, failed)  # same folder
        raise ParityError(f"OpenVINO parity check failed; model kept for inspection as {failed}")


def _reduced_precision(cfg, output: Path, precisions: list[str], echo) -> dict[str, dict[str, Any]]:
    """The reduced-precision variants of `run_export`, with their error table."""
    q = cfg.quantization
    size = tuple(int(v) for v in q.size)
    data_cfg = cfg.get("data")
    data_name = data_cfg.name if data_cfg is not None else "synthetic"

    def frames(n: int, split: str) -> list[np.ndarray]:
        if n <= 0:
            return []
        dataset = (
            depthnet.data.build_dataset(data_cfg, split, augment=False) if data_cfg is not None else None
        )  # full, unaugmented frames
        return sample_frames(n, *size, split=split, dataset=dataset)

    calib = frames(q.calibration_frames, "train") if "int8_static" in precisions else []
    evals = frames(q.eval_frames, "val")
    results = make_reduced_precision(
        output,
        precisions,
        calibration_frames=calib,
        eval_frames=evals,
        int8_ops=list(q.int8_ops) if q.int8_ops else None,
        provider=cfg.provider,
        fp16_head_fp32=bool(q.fp16_head_fp32),
    )
    for r in results.values():
        echo(f"wrote {r['path']}")
    echo(
        f"reduced precision vs fp32 on {len(evals)} {data_name} val frames at {size[0]}x{size[1]}"
        + (f" (int8_static calibrated on {len(calib)} {data_name} train frames)" if calib else "")
        + ":"
    )
    echo(format_precision_table(results))
    return results
