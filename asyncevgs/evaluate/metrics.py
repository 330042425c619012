"""PSNR and SSIM of display images, as reconstruction papers report them.

Inputs are numpy arrays or torch tensors ``[H, W, C]`` (C = 3 usually) or ``[H, W]``, float in
[0, 1]; both are first clipped to [0, 1] (display values) and computed in float64.

SSIM is the standard one: 11 x 11 Gaussian window, sigma 1.5, K1 = 0.01, K2 = 0.03, population
statistics, mean over the valid region and then over channels. It equals
``skimage.metrics.structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
use_sample_covariance=False, data_range=1.0, channel_axis=-1)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.losses.ssim import ssim_map


def to_display(img: Any) -> np.ndarray:
    """Float image (numpy or torch) in [0, 1] -> float64 numpy array clipped to [0, 1], same shape.

    Integer images (e.g. uint8 0..255) raise ShapeError: convert them to [0, 1] floats first.
    Raises InputError when it holds NaN or inf (a diverged render must not score silently)."""
    if isinstance(img, torch.Tensor):
        if not img.is_floating_point():
            raise ShapeError(f"to_display: expected a float image in [0, 1], got dtype {img.dtype}")
        img = img.detach().to("cpu", torch.float64).numpy()
    a = np.asarray(img)
    if a.dtype.kind != "f":
        raise ShapeError(f"to_display: expected a float image in [0, 1], got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise InputError(f"to_display: image of shape {a.shape} holds non-finite values")
    return np.clip(a, 0.0, 1.0)


def _pair(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    p, g = to_display(pred), to_display(gt)
    if p.ndim not in (2, 3):
        raise ShapeError(f"pred: expected shape (H, W, C) or (H, W), got {p.shape}")
    if p.shape != g.shape:
        raise ShapeError(f"pred and gt must have the same shape, got {p.shape} and {g.shape}")
    if p.size == 0:
        raise ShapeError(f"pred: empty image of shape {p.shape}")
    return p, g


def psnr(pred: Any, gt: Any) -> float:
    """PSNR in dB of pred vs gt [H, W, C] / [H, W] with peak 1.0; ``inf`` for identical images."""
    p, g = _pair(pred, gt)
    mse = float(np.mean((p - g) ** 2))
    if mse == 0.0:
        return math.inf
    return 10.0 * math.log10(1.0 / mse)


def ssim(pred: Any, gt: Any) -> float:
    """Mean SSIM of pred vs gt [H, W, C] / [H, W] (H, W >= 11), skimage's Gaussian-window value."""
    p, g = _pair(pred, gt)
    if p.ndim == 2:
        p, g = p[..., None], g[..., None]
    if p.shape[0] < 11 or p.shape[1] < 11:
        raise ShapeError(f"ssim: images must be at least 11 x 11, got {p.shape[0]} x {p.shape[1]}")
    tp = torch.from_numpy(np.ascontiguousarray(p.transpose(2, 0, 1)))[None]
    tg = torch.from_numpy(np.ascontiguousarray(g.transpose(2, 0, 1)))[None]
    with torch.no_grad():
        m = ssim_map(tp, tg, window_size=11, sigma=1.5, data_range=1.0, padding="valid")
    # mean over the valid region per channel, then over channels (equal sizes: same as one mean)
    return float(m.mean(dim=(0, 2, 3)).mean())
