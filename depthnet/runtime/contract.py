"""The metadata contract of an exported model: what the ONNX file promises its runtimes (torch-free).

ONNX input contracts (see docs/deployment.md):

* ``embed_preprocessing=false``: input ``image`` float32 ``(batch, 3, height, width)``, RGB,
  normalised ``(x / 255 - input_mean) / input_std`` exactly as `depthnet.inference.model_input`;
  height and width multiples of 32 (any size >= 32 with ``resize_to_multiple=true``).
* ``embed_preprocessing=true``: input ``frame`` uint8 ``(height, width, 3)``, BGR, one OpenCV
  camera frame as it comes; the graph holds `FramePreprocess` (BGR->RGB, /255, normalisation).
* Output ``depth`` float32 ``(batch, 1, height, width)`` metres (batch 1 for ``frame``), at the
  input's size: the raw depth of the network. A calibration given at export is stored as
  ``correction_c_o`` / ``correction_c_s`` for the runner, which corrects the *read-out
  distances* with it (D_c = c_o + c_s * D [Part 2 eq. 3]). A model whose graph applies it to the
  whole map says so with ``correction_embedded=true``; `OnnxDepthModel.predict` undoes it
  (D = (D_c - c_o) / c_s), so the read-out is corrected once for every model.

With ``resize_to_multiple=true`` the graph resizes the input bilinearly to the nearest multiple
of 32 (ties to even, = `depthnet.camera.fit_size`) and the depth back to the input size,
exactly like ``predict_depth(resize_to_multiple=True)``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import depthnet
from depthnet.calibration import LinearCorrection
from depthnet.camera import SIZE_MULTIPLE
from depthnet.errors import ModelInputError

IMAGE_INPUT, FRAME_INPUT, DEPTH_OUTPUT = "image", "frame", "depth"


def config_sha256(model_config: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON (sorted keys, no spaces) of ``ModelConfig.to_dict()``."""
    text = json.dumps(dict(model_config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def file_sha256(path: str | Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _bool(text: str) -> bool:
    if text not in ("true", "false"):
        raise ValueError(f"expected 'true' or 'false', got {text!r}")
    return text == "true"


def _opt_float(text: str) -> float | None:
    return None if text in ("", "none") else float(text)


@dataclass
class DeployMetadata:
    """The ``metadata_props`` of an exported model: the ONNX side of the deployment contract.

    Every value is stored as a string (ONNX metadata is string -> string): booleans as
    ``true``/``false``, tuples as JSON lists, missing correction coefficients as ``""``.
    """

    model_name: str  # registry name, e.g. depthnet_b4
    arch: str  # depthnet | glpdepth
    encoder: str  # MiT variant, mit_b0 .. mit_b5
    max_depth: float  # metres; the sigmoid output is scaled by it
    input_mean: tuple[float, float, float]  # RGB, applied to [0, 1] input
    input_std: tuple[float, float, float]
    color_order: str  # colour order of the ONNX *input*: RGB (image) or BGR (frame)
    input_layout: str  # NCHW (image) or HWC (frame)
    input_dtype: str  # float32 or uint8
    input_name: str
    output_name: str
    embedded_preprocessing: bool
    resize_in_graph: bool
    size_multiple: int  # H, W must be multiples of it unless resize_in_graph
    correction_embedded: bool  # the graph output is D_c (the exporter writes false: it never embeds it)
    correction_c_o: float | None  # the calibration given at export, for the read-out distances
    correction_c_s: float | None
    config_sha256: str
    model_config: str  # JSON of ModelConfig.to_dict()
    depthnet_version: str
    exporter: str
    opset: int
    precision: str  # fp32 | fp16 | int8_dynamic | int8_static (PyTorch runtime: fp32 | bf16)
    checkpoint: str = ""
    checkpoint_sha256: str = ""

    @classmethod
    def create(
        cls,
        model_config: Mapping[str, Any],
        *,
        embed_preprocessing: bool,
        resize_to_multiple: bool,
        correction=None,
        exporter: str,
        opset: int,
        precision: str = "fp32",
        checkpoint: str = "",
        checkpoint_sha256: str = "",
    ) -> DeployMetadata:
        cfg = dict(model_config)
        name = f"{cfg['arch']}_{cfg['encoder'].split('_')[1]}"
        return cls(
            model_name=name,
            arch=cfg["arch"],
            encoder=cfg["encoder"],
            max_depth=float(cfg["max_depth"]),
            input_mean=tuple(float(v) for v in cfg["input_mean"]),
            input_std=tuple(float(v) for v in cfg["input_std"]),
            color_order="BGR" if embed_preprocessing else str(cfg.get("color_order", "RGB")),
            input_layout="HWC" if embed_preprocessing else "NCHW",
            input_dtype="uint8" if embed_preprocessing else "float32",
            input_name=FRAME_INPUT if embed_preprocessing else IMAGE_INPUT,
            output_name=DEPTH_OUTPUT,
            embedded_preprocessing=bool(embed_preprocessing),
            resize_in_graph=bool(resize_to_multiple),
            size_multiple=SIZE_MULTIPLE,
            correction_embedded=False,  # the graph outputs the raw depth; the runner corrects read-outs
            correction_c_o=None if correction is None else float(correction.c_o),
            correction_c_s=None if correction is None else float(correction.c_s),
            config_sha256=config_sha256(cfg),
            model_config=json.dumps(cfg, sort_keys=True),
            depthnet_version=depthnet.__version__,
            exporter=exporter,
            opset=int(opset),
            precision=precision,
            checkpoint=str(checkpoint),
            checkpoint_sha256=checkpoint_sha256,
        )

    def to_props(self) -> dict[str, str]:
        out = {}
        for key, value in asdict(self).items():
            if isinstance(value, bool):
                out[key] = "true" if value else "false"
            elif isinstance(value, (tuple, list)):
                out[key] = json.dumps(list(value))
            elif value is None:
                out[key] = ""
            else:
                out[key] = str(value)
        return out

    @classmethod
    def from_props(cls, props: Mapping[str, str], source: str = "model") -> DeployMetadata:
        """Parse ``metadata_props``; ModelInputError naming the missing/bad key otherwise."""
        parsers: dict[str, Callable[[str], Any]] = {
            "max_depth": float,
            "input_mean": lambda s: tuple(float(v) for v in json.loads(s)),
            "input_std": lambda s: tuple(float(v) for v in json.loads(s)),
            "embedded_preprocessing": _bool,
            "resize_in_graph": _bool,
            "correction_embedded": _bool,
            "size_multiple": int,
            "opset": int,
            "correction_c_o": _opt_float,
            "correction_c_s": _opt_float,
        }
        optional = {"checkpoint", "checkpoint_sha256"}
        values = {}
        for f in cls.__dataclass_fields__:
            if f not in props:
                if f in optional:
                    continue
                raise ModelInputError(
                    f"{source}: ONNX metadata has no {f!r} entry: not a depthnet export "
                    "(export it with export/onnx_export.py)"
                )
            try:
                values[f] = parsers.get(f, str)(props[f])
            except (ValueError, TypeError, json.JSONDecodeError) as e:
                raise ModelInputError(f"{source}: bad metadata {f}={props[f]!r}: {e}") from e
        meta = cls(**values)
        given = (meta.correction_c_o is not None, meta.correction_c_s is not None)
        if meta.correction_embedded and not all(given):
            raise ModelInputError(f"{source}: metadata says the correction is embedded but gives no c_o/c_s")
        if any(given) and not all(given):
            raise ModelInputError(f"{source}: metadata gives only one of correction_c_o / correction_c_s")
        if meta.correction_embedded and meta.correction_c_s == 0:
            raise ModelInputError(
                f"{source}: the graph applies a correction with c_s = 0: its output is the constant "
                f"c_o = {meta.correction_c_o:g} m, the depth cannot be recovered; re-export without calibration=..."
            )
        return meta

    @property
    def correction(self) -> LinearCorrection | None:
        """The `LinearCorrection` given at export (for the read-out distances), or None."""
        if self.correction_c_o is None or self.correction_c_s is None:
            return None
        return LinearCorrection(self.correction_c_o, self.correction_c_s)

    @property
    def correction_in_graph(self) -> bool:
        """True for a model whose graph outputs the corrected map D_c (``correction_embedded``)."""
        return bool(self.correction_embedded)


def write_metadata(model_proto, meta: DeployMetadata) -> None:
    """Replace the model's ``metadata_props`` with `meta` (other keys are kept)."""
    props = {p.key: p.value for p in model_proto.metadata_props}
    props.update(meta.to_props())
    del model_proto.metadata_props[:]
    for key, value in props.items():
        entry = model_proto.metadata_props.add()
        entry.key, entry.value = key, value


def props_of(model_proto) -> dict[str, str]:
    """The ``metadata_props`` of a loaded ModelProto as a dict."""
    return {p.key: p.value for p in model_proto.metadata_props}


def read_metadata(path: str | Path) -> DeployMetadata:
    """The `DeployMetadata` of an ONNX file (weights are not loaded)."""
    import onnx  # optional at import time: the contract itself needs only the standard library

    proto = onnx.load(str(path), load_external_data=False)
    return DeployMetadata.from_props(props_of(proto), source=str(path))
