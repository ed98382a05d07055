"""Scale-invariant log loss [Eigen 2014; Part 2 eq. 1-2].

    d_i = log y_i - log y*_i
    L   = (1/n) sum d_i^2 - (lambda/n^2) (sum d_i)^2

over the n valid pixels (ground truth > ``min_depth`` and finite). The network's paper uses
lambda = 1/2; its eq. 2 prints the second term as (1/2n^2)(sum d_i^2), a typo for
(1/2n^2)(sum d_i)^2: with the square inside the sum the loss would be (1 - 1/2n) times a plain
log-MSE and not scale invariant at all. The code uses (sum d_i)^2, as Eigen et al. do.

Two ways to pool the n pixels:

* per image (``per_image=True``): L of each image over its own pixels, averaged over the images
  that have a valid pixel (Eigen's definition, one image = one scene);
* over the batch (``per_image=False``): one L over every valid pixel of the batch, as the
  reference implementations of GLPDepth and BTS compute it. GLPDepth's ``SiLogLoss``
  (code/utils/criterion.py) takes ``valid = target > 0`` over the whole batch and returns
  sqrt(mean d^2 - 0.5 mean(d)^2) with d = log gt - log pred; BTS's ``silog_loss``
  (pytorch/bts.py, mask ``depth_gt > 0.1`` for NYU in bts_main.py) returns
  10 sqrt(mean d^2 - 0.85 mean(d)^2) with d = log pred - log gt. The sign of d does not change
  either value. Batch pooling weights an image by its number of valid pixels and lets the
  scale-invariance term see one mean over all images of the batch.

Presets (`LOSS_PRESETS`):

* ``paper``    lambda 0.5, no sqrt, scale 1, per image, gt > 1e-3 m (the network's paper).
* ``glpdepth`` lambda 0.5, sqrt, scale 1, pooled over the batch, gt > 0 (Kim et al., GLPDepth, 2022).
* ``bts``      lambda ("variance focus") 0.85, sqrt, scale 10, pooled over the batch, gt > 0.1 m
  (Lee et al., BTS, 2019).

Always computed in float32 with autocast disabled; log arguments are clamped so
predictions approaching 0 give finite values and gradients, and a batch without a valid pixel
gives 0 (the references would return NaN) with the graph kept.
"""

from __future__ import annotations

import torch
from torch import nn

from depthnet.camera import MIN_DEPTH

LOSS_PRESETS: dict[str, dict] = {
    "paper": dict(lambd=0.5, sqrt=False, scale=1.0, per_image=True, min_depth=MIN_DEPTH),
    "glpdepth": dict(lambd=0.5, sqrt=True, scale=1.0, per_image=False, min_depth=0.0),
    "bts": dict(lambd=0.85, sqrt=True, scale=10.0, per_image=False, min_depth=0.1),
}


class SILogLoss(nn.Module):
    """Scale-invariant log loss with masking.

    Args:
        lambd: weight of the scale-invariance term (0 = plain log-MSE, 1 = fully scale invariant).
        sqrt: return sqrt(L) (GLPDepth/BTS) instead of L (Eigen / the network's paper).
        scale: multiply the result (BTS uses 10).
        min_depth: ground truth <= min_depth (or non-finite) is invalid.
        per_image: compute L per image over its own n pixels and average over images that
            have valid pixels (Eigen's definition); False pools all valid pixels of the batch
            (GLPDepth, BTS).
        eps: clamp for the log arguments.
    """

    def __init__(
        self,
        lambd: float = 0.5,
        sqrt: bool = False,
        scale: float = 1.0,
        min_depth: float = MIN_DEPTH,
        per_image: bool = True,
        eps: float = 1e-6,
    ) -> None:
        super().__init__()
        if not 0.0 <= lambd <= 1.0:
            raise ValueError(f"SILogLoss: lambd must be in [0, 1], got {lambd}")
        self.lambd, self.sqrt, self.scale = float(lambd), bool(sqrt), float(scale)
        self.min_depth, self.per_image, self.eps = float(min_depth), bool(per_image), float(eps)

    @classmethod
    def from_preset(cls, name: str, **overrides) -> SILogLoss:
        if name not in LOSS_PRESETS:
            raise ValueError(f"unknown loss preset {name!r}; available: {sorted(LOSS_PRESETS)}")
        return cls(**{**LOSS_PRESETS[name], **overrides})

    def forward(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        if pred.shape != gt.shape:
            raise ValueError(
                f"SILogLoss: prediction shape {tuple(pred.shape)} != ground truth shape {tuple(gt.shape)}"
            )
        with torch.autocast(device_type=pred.device.type, enabled=False):
            pred, gt = pred.float(), gt.float()
            valid = torch.isfinite(gt) & (gt > self.min_depth)
            safe_gt = torch.where(valid, gt, 1.0)
            d = torch.log(pred.clamp(min=self.eps)) - torch.log(safe_gt.clamp(min=self.eps))
            d = torch.where(valid, d, 0.0)
            dims = tuple(range(1, d.dim())) if self.per_image else tuple(range(d.dim()))
            n = valid.sum(dim=dims).float()
            s1, s2 = d.sum(dim=dims), (d * d).sum(dim=dims)
            has = n > 0
            n_safe = n.clamp(min=1.0)
            loss = s2 / n_safe - self.lambd * (s1 / n_safe) ** 2
            if self.sqrt:
                loss = torch.sqrt(loss.clamp(min=1e-12))
            loss = torch.where(has, loss, 0.0)
            # mean over the images with a valid pixel (one "image" = the whole batch when
            # pooled); a batch without any gives 0 with the graph kept (no host sync to test for it)
            return self.scale * loss.sum() / has.sum().clamp(min=1)
