"""A trained network from whatever holds it, and the checkpoint -> Hub folder export.

`from_pretrained(path)` takes a depthnet checkpoint (``.pt``) or a ``save_pretrained`` folder and
returns the network: `depthnet.load` (the estimator) and the ``torch.hub`` entry points of the
repository's ``hubconf.py`` go through it. `export_pretrained` writes the folder
of `depthnet.models.hub` from a checkpoint, with the model card's recipe from the checkpoint's
resolved config; ``depthnet export ckpt_path=... format=pretrained output=DIR [results=...]``
runs it (`run_pretrained_export`).
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from depthnet.checkpoint import load_checkpoint
from depthnet.models import DepthNetwork, ModelConfig, build_model_from_config
from depthnet.models.hub import CARD_NAME, CONFIG_NAME, WEIGHTS_NAME
from depthnet.state_dict import load_state_dict_checked

__all__ = ["EXPORT_FORMATS", "export_pretrained", "from_pretrained", "run_pretrained_export"]

#: ``format`` values of configs/export.yaml.
EXPORT_FORMATS = ("onnx", "pretrained")
#: checkpoint entries the model card reports (where the network was saved in its training).
_TRAINING_KEYS = ("step", "epoch", "best_metric", "best_step", "monitor")


def network_from_checkpoint(ckpt: Mapping[str, Any], source: str | Path = "checkpoint"):
    """The network a loaded checkpoint (`load_checkpoint`) describes, rebuilt from its
    ``model_config`` alone and loaded strictly, in eval mode (`from_pretrained` reads the file)."""
    try:
        config = ModelConfig.from_dict(dict(ckpt["model_config"]))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: invalid model_config: {e}") from e
    model = build_model_from_config(config)
    load_state_dict_checked(model, ckpt["model"], source=str(source))
    return model.eval()


def from_pretrained(path: str | os.PathLike, map_location: Any = "cpu") -> DepthNetwork:
    """The trained network (an ``nn.Module`` in eval mode on `map_location`) of a
    ``save_pretrained`` folder (config.json + model.safetensors, bit-exact) or a depthnet training
    checkpoint (``RUN/checkpoints/best.pt``). Local files only: nothing is downloaded.

    Args:
        path: the folder or the checkpoint file.
        map_location: where the weights go (``"cpu"``, ``"cuda"``, a torch.device).

    Returns:
        The `DepthNetwork`, rebuilt from the saved config alone.

    Raises:
        FileNotFoundError: nothing at `path`.
        ValueError: not a depthnet folder or checkpoint (the message says what it is), or weights
            that do not match the network.
    """
    path = Path(path)
    if path.is_dir() or (not path.exists() and not path.suffix):
        # a folder, or a name without a suffix that is nothing here (a hub id?): the folder
        # reader's message says what a saved folder holds and that nothing is downloaded
        return DepthNetwork.from_pretrained(path, map_location=map_location)
    ckpt = load_checkpoint(path, map_location=map_location)
    return network_from_checkpoint(ckpt, path).to(map_location)


def export_pretrained(
    ckpt_path: str | os.PathLike,
    output: str | os.PathLike,
    *,
    results: str | os.PathLike | Mapping[str, Any] | None = None,
    license: str | None = None,
) -> Path:
    """The ``save_pretrained`` folder of the checkpoint `ckpt_path` at `output`: the card's
    recipe is the checkpoint's resolved training config (``config``), its training state the
    step / epoch / best metric, its metrics those of `results` (an evaluator results.json)."""
    ckpt = load_checkpoint(ckpt_path)
    model = network_from_checkpoint(ckpt, ckpt_path)
    training = {k: ckpt[k] for k in _TRAINING_KEYS if k in ckpt}
    return model.save_pretrained(
        output, results=results, recipe=ckpt.get("config"), training=training or None, license=license
    )


def run_pretrained_export(
    cfg, model: torch.nn.Module | None = None, echo: Callable[[str], None] | None = None
):
    """``depthnet export format=pretrained``: `export_pretrained` from ``cfg.ckpt_path`` (or
    ``model.save_pretrained`` of a given `model`) to the folder ``cfg.output``; the ONNX options
    do not apply. Returns the folder."""
    echo = echo or print
    if cfg.get("format") not in EXPORT_FORMATS:
        raise ValueError(f"format must be one of {EXPORT_FORMATS}, got {cfg.get('format')!r}")
    output = Path(cfg.output)
    if output.suffix.lower() == ".onnx":
        raise ValueError(f"format=pretrained writes a folder: give output=DIR, not a model file ({output})")
    results = cfg.get("results")
    source = str(cfg.ckpt_path) if model is None else type(model).__name__
    try:
        if model is None:
            folder = export_pretrained(cfg.ckpt_path, output, results=results)
        else:
            folder = model.save_pretrained(output, results=results)
    except OSError as e:
        if isinstance(e, FileNotFoundError):  # a missing checkpoint or results file: named already
            raise
        raise ValueError(f"output {e.filename or output}: writing failed ({e.strerror or e})") from e
    echo(f"wrote {folder}: {CONFIG_NAME}, {WEIGHTS_NAME}, {CARD_NAME} (from {source})")
    if importlib.util.find_spec("huggingface_hub") is not None:
        echo(f"upload it with: hf upload USER/REPO {folder} .")
    return folder
