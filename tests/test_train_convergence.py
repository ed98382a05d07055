"""Real learning: the quickstart recipe (experiment=quickstart, unchanged) trained on CPU must
beat the best constant-depth predictor on held-out synthetic frames by a wide margin."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import open_dict
from train_utils import make_cfg

from depthnet.data import build_dataset
from depthnet.inference import predict_depth
from depthnet.metrics import DepthMetricAccumulator
from depthnet.models.pretrained import from_pretrained
from depthnet.training import loop

NUM_HELD_OUT = 64


def _metrics(cfg, preds: torch.Tensor, gts: torch.Tensor) -> dict:
    acc = DepthMetricAccumulator(
        min_depth=cfg.data.min_depth, max_depth=cfg.data.max_depth, crop=cfg.data.eval_crop
    )
    acc.update_batch(preds, gts)
    return acc.compute()


def best_constants(cfg, gts: torch.Tensor, train_depths: torch.Tensor) -> dict[str, dict]:
    """Constant-depth predictors: the median training depth, and the constants that are best
    *on the held-out frames themselves* for abs rel and for d1 (an oracle: no constant does better)."""
    median = float(train_depths[train_depths > 0].median())
    out = {"train_median": {"depth": median, **_metrics(cfg, torch.full_like(gts, median), gts)}}
    grid = np.exp(np.linspace(np.log(0.3), np.log(cfg.data.max_depth), 120))
    scores = [(c, _metrics(cfg, torch.full_like(gts, float(c)), gts)) for c in grid]
    c, m = min(scores, key=lambda s: s[1]["abs_rel"])
    out["oracle_abs_rel"] = {"depth": float(c), **m}
    c, m = max(scores, key=lambda s: s[1]["d1"])
    out["oracle_d1"] = {"depth": float(c), **m}
    return out


@pytest.mark.slow
def test_quickstart_beats_the_best_constant_depth(tmp_path):
    cfg = make_cfg(
        tmp_path,
        "experiment=quickstart",
        "trainer.progress_bar=false",
        "logger.image_every_steps=null",
        tiny=False,
    )
    summary = loop.main(cfg)
    assert summary["steps"] == cfg.trainer.max_steps

    model = from_pretrained(tmp_path / "checkpoints" / "last.pt")
    with open_dict(cfg):
        cfg.data.num_test = NUM_HELD_OUT
    held_out = build_dataset(cfg.data, "test")  # never seen in training or model selection
    images = torch.stack([held_out[i]["image"] for i in range(len(held_out))])
    gts = torch.stack([held_out[i]["depth"] for i in range(len(held_out))])
    train = build_dataset(cfg.data, "train")
    train_depths = torch.stack([train[i]["depth"] for i in range(200)])

    model_m = _metrics(cfg, predict_depth(model, images), gts)
    const = best_constants(cfg, gts, train_depths)
    best_const_abs_rel = min(c["abs_rel"] for c in const.values())
    best_const_d1 = max(c["d1"] for c in const.values())
    print(
        f"\nquickstart after {summary['steps']} steps ({summary['seconds']:.0f} s): "
        f"abs_rel {model_m['abs_rel']:.4f}  d1 {model_m['d1']:.4f}  rmse {model_m['rmse']:.3f}"
    )
    for name, c in const.items():
        print(
            f"constant {name} ({c['depth']:.2f} m): abs_rel {c['abs_rel']:.4f}  d1 {c['d1']:.4f}  rmse {c['rmse']:.3f}"
        )

    assert model_m["abs_rel"] <= 0.5 * best_const_abs_rel
    assert model_m["d1"] >= best_const_d1 + 0.2
