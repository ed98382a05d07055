"""Trained networks saved and loaded in the Hugging Face Hub layout (``save_pretrained`` /
``from_pretrained``, as transformers, timm and Depth-Anything-V2 share models).

A saved network is a folder of three files::

    config.json        the `ModelConfig` dict (`ModelConfig.to_dict()`), nothing else
    model.safetensors  the state dict (safetensors, metadata ``format: pt``), bit-exact
    README.md          the model card: YAML front matter (library_name, tags, license,
                       pipeline_tag, datasets) + metrics, training recipe, intended use, licence

`PretrainedMixin` gives `DepthNetwork` both methods. Loading reads a local folder only, never
the network: a Hub repository is fetched first (``hf download USER/REPO --local-dir DIR``).
Folders of other libraries, missing files and weights that do not fit the config are refused
with errors naming the file. The card is written by `depthnet.models.card`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import torch

from depthnet.files import write_atomic
from depthnet.models.card import model_card, read_results
from depthnet.models.config import ModelConfig
from depthnet.state_dict import check_finite_weights, load_state_dict_checked

__all__ = [
    "CARD_NAME",
    "CONFIG_NAME",
    "WEIGHTS_NAME",
    "PretrainedMixin",
    "is_pretrained_dir",
    "read_config",
    "read_weights",
    "save_pretrained",
]

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
CARD_NAME = "README.md"

#: keys by which other libraries' config.json files are recognised (transformers, timm).
_FOREIGN_KEYS = ("model_type", "architectures", "architecture", "pretrained_cfg", "_name_or_path")

T = TypeVar("T", bound="PretrainedMixin")


def _safetensors():
    """safetensors.torch, an optional dependency (the ``train`` extra); when missing, the
    ModuleNotFoundError names it (and the CLI the extra to install)."""
    import safetensors.torch

    return safetensors.torch


def is_pretrained_dir(path: str | os.PathLike) -> bool:
    """True for a folder holding ``config.json`` and ``model.safetensors`` (`depthnet.load` tells
    a saved folder from a checkpoint or an ONNX file with it; the contents are checked on load)."""
    path = Path(path)
    return path.is_dir() and (path / CONFIG_NAME).is_file() and (path / WEIGHTS_NAME).is_file()


def _local_folder(path: str | os.PathLike) -> Path:
    """`path` as an existing local folder, else an error that says what it is instead."""
    folder = Path(path)
    if not folder.exists():
        text = os.fspath(path)
        if text.count("/") == 1 and not text.startswith((".", "/", "~")):
            raise FileNotFoundError(
                f"{text}: no such local folder. depthnet never downloads: fetch the Hub repository first "
                f"(hf download {text} --local-dir DIR) and pass DIR"
            )
        raise FileNotFoundError(f"{folder}: no such folder (a folder written by save_pretrained)")
    if not folder.is_dir():
        raise ValueError(
            f"{folder} is a file; from_pretrained takes the folder save_pretrained writes ({CONFIG_NAME}, "
            f"{WEIGHTS_NAME}, {CARD_NAME}). A training checkpoint is loaded with "
            "depthnet.from_pretrained (a checkpoint file works too), or turned into such a folder with "
            f"depthnet export ckpt_path={folder} format=pretrained output=DIR"
        )
    return folder


def _contents(folder: Path) -> str:
    names = sorted(p.name for p in folder.iterdir())
    return ", ".join(names[:8]) + (" ..." if len(names) > 8 else "") if names else "nothing"


def read_config(folder: str | os.PathLike) -> ModelConfig:
    """The `ModelConfig` of a saved folder's ``config.json``; the config of another library
    (transformers, timm) or a broken file is refused naming the file."""
    folder = _local_folder(folder)
    path = folder / CONFIG_NAME
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: {folder} is not a folder written by save_pretrained (it holds: {_contents(folder)})"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a valid JSON file ({e})") from e
    if not isinstance(data, dict):
        raise ValueError(
            f"{path}: expected a JSON object (the ModelConfig fields), got {type(data).__name__}"
        )
    foreign = [k for k in _FOREIGN_KEYS if k in data]
    if foreign:
        kind = data.get("model_type") or data.get("architecture") or data.get("architectures")
        raise ValueError(
            f"{path} is the config of a model of another library ({', '.join(foreign)}: {kind!r}), not a "
            "depthnet model config; load that folder with its own library (transformers' "
            "AutoModel.from_pretrained, timm.create_model)"
        )
    try:
        return ModelConfig.from_dict(data)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path} is not a depthnet model config: {e}") from e


def read_weights(folder: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The state dict in a saved folder's ``model.safetensors`` (on the CPU)."""
    folder = _local_folder(folder)
    path = folder / WEIGHTS_NAME
    if not path.is_file():
        hint = ""
        if (folder / "pytorch_model.bin").is_file():
            hint = " (pytorch_model.bin is there: depthnet folders hold the weights as model.safetensors)"
        raise FileNotFoundError(f"{path} not found{hint}; the folder holds: {_contents(folder)}")
    try:
        return _safetensors().load_file(str(path), device="cpu")
    except Exception as e:  # SafetensorError, a truncated header, not a safetensors file ...
        raise ValueError(f"{path}: cannot read the weights ({type(e).__name__}: {e})") from e


def save_pretrained(
    model: torch.nn.Module,
    save_directory: str | os.PathLike,
    *,
    results: str | os.PathLike | Mapping[str, Any] | None = None,
    recipe: Mapping[str, Any] | None = None,
    training: Mapping[str, Any] | None = None,
    license: str | None = None,
) -> Path:
    """Write `model` (a `DepthNetwork`) to `save_directory` as config.json + model.safetensors +
    README.md (the model card), read back bit-exact by `depthnet.from_pretrained`.

    Args:
        model: the network (a `DepthNetwork`, or anything with its ``config`` and state dict).
        save_directory: the folder; created if missing. A folder holding another library's
            config.json is not overwritten.
        results: an evaluator ``results.json`` (path or dict): its metrics table goes into the
            card; one evaluated with another model config is refused.
        recipe: the resolved training config (a checkpoint's ``config`` entry) for the card's recipe.
        training: the checkpoint's ``step``, ``epoch``, ``best_metric``, ``best_step``, ``monitor``.
        license: the card's licence id; by default ``mit`` for a network trained from random
            initialisation and ``other`` (the SegFormer licence, `depthnet.models.card`) otherwise.

    Returns:
        The folder.

    Raises:
        ValueError: weights with NaN/inf values, a path that is a file, a foreign folder.

    Every file is written atomically (`depthnet.files.write_atomic`).
    """

    config: ModelConfig = model.config
    folder = Path(save_directory)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{folder}: exists and is not a folder; save_pretrained writes a folder")
    if (folder / CONFIG_NAME).is_file():
        read_config(folder)  # refuses to overwrite the folder of another library
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    check_finite_weights(state, type(model).__name__)
    results = read_results(results, config) if results is not None else None
    card = model_card(
        config,
        params=sum(p.numel() for p in model.parameters()),
        results=results,
        recipe=recipe,
        training=training,
        license=license,
    )
    folder.mkdir(parents=True, exist_ok=True)
    metadata = {"format": "pt", "library": "depthnet", "model": config.name}
    write_atomic(folder / WEIGHTS_NAME, lambda p: _safetensors().save_file(state, str(p), metadata=metadata))
    write_atomic(folder / CARD_NAME, lambda p: p.write_text(card, encoding="utf-8"))
    text = json.dumps(config.to_dict(), indent=2) + "\n"
    write_atomic(folder / CONFIG_NAME, lambda p: p.write_text(text, encoding="utf-8"))
    return folder


class PretrainedMixin:
    """``save_pretrained(DIR)`` and ``from_pretrained(DIR)`` for a network class whose
    constructor takes a `ModelConfig` and which keeps it as ``self.config``."""

    config: ModelConfig

    def save_pretrained(self, save_directory: str | os.PathLike, **card: Any) -> Path:
        """`save_pretrained` of this network (``results=``, ``recipe=``, ``training=``,
        ``license=`` go into the model card)."""
        return save_pretrained(self, save_directory, **card)

    @classmethod
    def from_pretrained(cls: type[T], directory: str | os.PathLike, map_location: Any = "cpu") -> T:
        """The network saved in the local folder `directory`, in eval mode on `map_location`;
        the weights are loaded bit-exact and must fit the config (every key, every shape)."""

        folder = _local_folder(directory)
        config = read_config(folder)
        state = read_weights(folder)
        model = cls(config)
        try:
            load_state_dict_checked(model, state, source=str(folder / WEIGHTS_NAME))
        except ValueError as e:
            raise ValueError(f"{e}\n  (the network is the {config.name} of {folder / CONFIG_NAME})") from e
        return model.to(map_location).eval()
