"""Helpers for the training tests: compose the real configs (configs/train.yaml) and shrink them."""

from __future__ import annotations

from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = str(ROOT / "configs")

#: quickstart shrunk: depthnet_b0 at 64x96, 8 training frames (4 steps per epoch at batch 2)
TINY = [
    "experiment=quickstart",
    "data.height=64",
    "data.width=96",
    "data.num_train=8",
    "data.num_val=3",
    "data.num_test=3",
    "trainer.batch_size=2",
    "trainer.max_steps=6",
    "trainer.val_every_steps=3",
    "trainer.val_batch_size=2",
    "trainer.ckpt_every_steps=2",
    "trainer.progress_bar=false",
    "logger.log_every_steps=1",
    "logger.image_every_steps=3",
    "logger.num_images=2",
]


def make_cfg(run_dir: Path, *overrides: str, tiny: bool = True) -> DictConfig:
    """The composed training config with `overrides`, writing into `run_dir`."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=[*(TINY if tiny else []), *overrides], return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        cfg.paths.root_dir = str(run_dir)
        cfg.paths.output_dir = str(run_dir)
        del cfg.hydra
    return cfg


def state_dicts_equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> list[str]:
    """Keys whose tensors differ (empty when all are bit-identical)."""
    assert a.keys() == b.keys()
    return [k for k in a if not torch.equal(a[k], b[k])]


def tb_scalars(tb_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """All scalars of the event files in `tb_dir` (not its sub-folders): tag -> [(step, value)]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list[tuple[int, float]]] = {}
    for f in sorted(tb_dir.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0, "images": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
    return out


def tb_image_tags(tb_dir: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: set[str] = set()
    for f in tb_dir.glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(f), size_guidance={"images": 0})
        acc.Reload()
        tags |= set(acc.Tags()["images"])
    return tags
