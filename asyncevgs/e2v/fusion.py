"""Filter fusion: a share of a slow high-pass filter image blended into the clean network's frames.

On clean streams the network and the high-pass filter (``hpf.py``) err in different places: the
network smooths textures it never saw in training (gravel, facades), the filter keeps every edge but
ghosts and drifts. Their blend beats both. Per frame the filter image is first mapped onto the
network's brightness (least-squares affine fit to the network frame, no GT involved), then::

    w = weight * max(r, 0) ** 2          r: correlation of the two frames
    out = (1 - w) * net + w * (a * filt + b)

``r ** 2`` is the share of the network frame's variance the filter frame explains: where the filter
has gone astray (too few events, ghosts of a long-gone view) it agrees less and is given less say.
Settings (weight 0.3 at 0.5 Hz) and how they were chosen are in the model card ("Round 7"). The blend
is only used with the clean network: on noisy streams the filter is far worse than the network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from asyncevgs.e2v.metrics import affine_fit
from asyncevgs.errors import InputError, ShapeError, check_shape


@dataclass
class FusionConfig:
    """Filter fusion of the clean network (``weight`` 0 turns it off)."""

    weight: float = 0.3  # largest share of the filter image in the output (at correlation 1), in [0, 1]
    cutoff_hz: float = 0.5  # high-pass filter cutoff of the blended image
    contrast: float | None = None  # filter per-event log step; None: the scene's threshold, else 0.2

    def check(self) -> None:
        if not 0.0 <= self.weight <= 1.0:  # NaN fails the comparison too
            raise InputError(f"fusion weight must be in [0, 1], got {self.weight}")
        if self.cutoff_hz < 0 or not math.isfinite(self.cutoff_hz):
            raise InputError(f"fusion cutoff must be a finite number >= 0 Hz, got {self.cutoff_hz}")
        if self.contrast is not None and not self.contrast > 0:
            raise InputError(f"fusion contrast must be > 0, got {self.contrast}")


def correlation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pearson correlation of each frame pair; a, b [..., H, W] -> float64 [...] (0 where one is constant)."""
    check_shape("a", a, ("...", "H", "W"))
    if a.shape != b.shape:
        raise ShapeError(f"correlation needs two arrays of one shape, got {a.shape} and {b.shape}")
    x, y = (v.reshape(*v.shape[:-2], -1).astype(np.float64) for v in (a, b))
    x = x - x.mean(-1, keepdims=True)
    y = y - y.mean(-1, keepdims=True)
    den = np.sqrt((x * x).sum(-1) * (y * y).sum(-1))
    return np.where(den > 0, (x * y).sum(-1) / np.maximum(den, 1e-300), 0.0)


def fusion_weights(net: np.ndarray, filt: np.ndarray, weight: float) -> np.ndarray:
    """Per-frame share of the filter, ``weight * max(r, 0) ** 2``; [..., H, W] -> float64 [...]."""
    if not 0.0 <= weight <= 1.0:
        raise InputError(f"fusion weight must be in [0, 1], got {weight}")
    return weight * np.clip(correlation(net, filt), 0.0, None) ** 2


def fuse(net: np.ndarray, filt: np.ndarray, weight: float) -> np.ndarray:
    """Blend of network frames and filter frames (any brightness scale), [..., H, W] -> float32 [..., H, W]
    in the network's brightness: ``(1 - w) * net + w * fit``, ``fit`` the filter frame's least-squares
    affine map onto the network frame (``metrics.affine_fit``, the evaluation's fit), ``w`` from
    :func:`fusion_weights`."""
    w = fusion_weights(net, filt, weight)[..., None, None]
    net64 = torch.from_numpy(np.asarray(net, np.float64))
    fit = affine_fit(torch.from_numpy(np.asarray(filt, np.float64)), net64).numpy()
    return ((1.0 - w) * net64.numpy() + w * fit).astype(np.float32)
