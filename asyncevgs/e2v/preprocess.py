"""The paper's preprocessing of reconstructed frames: bilateral denoising, then brightness balancing.

The paper names the two steps (supplement: "Bilateral Denoising" of every frame, then "brightness
balancing across the image sequence") without parameters; ours, exactly:

1. **Bilateral filter** per frame (Tomasi & Manduchi 1998), on values in [0, 1]:
   ``out(p) = sum_q w(p, q) I(q) / sum_q w(p, q)`` over the (2r+1)^2 window, with
   ``w = exp(-|p - q|^2 / (2 sigma_space^2)) * exp(-(I(p) - I(q))^2 / (2 sigma_color^2))``, border
   pixels replicated. Defaults r = 3, sigma_space = 1.5 px, sigma_color = 0.08.
2. **Brightness balancing** across the sequence (``affine``, default): each frame's robust black and
   white levels (its ``lo_pct`` = 2nd and ``hi_pct`` = 98th percentiles) are mapped affinely onto the
   sequence's median black and white levels, then clipped to [0, 1]. This removes E2VID's
   frame-to-frame gain/offset flicker while keeping each frame's structure. ``histogram`` instead
   matches every frame's histogram to the pooled histogram of all frames (also removes non-linear drift).
3. **Sequence stretch** (ours, on by default; not in the paper): one affine map for the whole sequence
   taking the 0.5th / 99.5th percentiles of all balanced frames to 0 / 1, gain capped at 10. The same
   map for every frame keeps the balancing; it only uses the 8-bit range (network outputs of sparse or
   static scenes sit in a narrow band around mid-gray).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from asyncevgs.errors import InputError, check_shape


@dataclass
class PreprocessConfig:
    """Parameters of the two preprocessing steps."""

    bilateral: bool = True  # step 1 on/off
    radius: int = 3  # bilateral window half-size, pixels
    sigma_space: float = 1.5  # spatial Gaussian std, pixels
    sigma_color: float = 0.08  # range Gaussian std, intensity units ([0, 1] frames)
    balance: Literal["affine", "histogram", "none"] = "affine"  # step 2 method
    lo_pct: float = 2.0  # affine balance: black-level percentile
    hi_pct: float = 98.0  # affine balance: white-level percentile
    stretch: bool = True  # step 3: one affine map of the sequence's 0.5/99.5 percentiles to 0/1
    stretch_max_gain: float = 10.0  # cap of the stretch gain (flat sequences are not blown up into noise)


def bilateral_filter(img: torch.Tensor, radius: int = 3, sigma_space: float = 1.5, sigma_color: float = 0.08) -> torch.Tensor:
    """Bilateral filter of gray images [..., H, W] (any float dtype) -> same shape; replicate borders.

    Memory is O(H W): the (2r+1)^2 neighbours are visited one shift at a time."""
    if radius < 0 or sigma_space <= 0 or sigma_color <= 0:
        raise InputError(f"bilateral: need radius >= 0 and positive sigmas, got r={radius}, {sigma_space}, {sigma_color}")
    if img.ndim < 2:
        raise InputError(f"bilateral: expected [..., H, W], got shape {tuple(img.shape)}")
    if radius == 0:
        return img.clone()
    shape = img.shape
    x = img.reshape(-1, 1, *shape[-2:])
    pad = F.pad(x, (radius, radius, radius, radius), mode="replicate")
    H, W = shape[-2:]
    num = torch.zeros_like(x)
    den = torch.zeros_like(x)
    inv_s = -0.5 / sigma_space**2
    inv_c = -0.5 / sigma_color**2
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            q = pad[..., radius + dy : radius + dy + H, radius + dx : radius + dx + W]
            w = torch.exp((dx * dx + dy * dy) * inv_s + (q - x) ** 2 * inv_c)
            num += w * q
            den += w
    return (num / den).reshape(shape)


def bilateral_reference(img: np.ndarray, radius: int, sigma_space: float, sigma_color: float) -> np.ndarray:
    """Direct per-pixel loop of the same filter, [H, W] float64 (tests only: slow)."""
    H, W = img.shape
    out = np.zeros_like(img, dtype=np.float64)
    for i in range(H):
        for j in range(W):
            num = den = 0.0
            for dy in range(-radius, radius + 1):
                for dx in range(-radius, radius + 1):
                    qi, qj = min(max(i + dy, 0), H - 1), min(max(j + dx, 0), W - 1)
                    w = np.exp(
                        -(dx * dx + dy * dy) / (2 * sigma_space**2) - (img[qi, qj] - img[i, j]) ** 2 / (2 * sigma_color**2)
                    )
                    num += w * img[qi, qj]
                    den += w
            out[i, j] = num / den
    return out


def frame_levels(frame: np.ndarray, lo_pct: float = 2.0, hi_pct: float = 98.0) -> tuple[float, float]:
    """Robust (black, white) levels of one frame: its lo/hi percentiles."""
    lo, hi = np.percentile(frame, [lo_pct, hi_pct])
    return float(lo), float(hi)


def balance_affine(frames: np.ndarray, lo_pct: float = 2.0, hi_pct: float = 98.0) -> np.ndarray:
    """Map each frame's (lo, hi) percentiles onto the sequence medians. frames [N, H, W] in [0, 1] -> same."""
    check_shape("frames", frames, ("N", "H", "W"))
    levels = np.array([frame_levels(f, lo_pct, hi_pct) for f in frames])
    if len(levels) == 0:
        return frames.copy()
    lo_t, hi_t = np.median(levels[:, 0]), np.median(levels[:, 1])
    out = np.empty_like(frames, dtype=np.float32)
    for k, f in enumerate(frames):
        lo, hi = levels[k]
        gain = (hi_t - lo_t) / (hi - lo) if hi - lo > 1e-6 else 1.0  # a flat frame is only shifted
        out[k] = np.clip((f - lo) * gain + lo_t, 0.0, 1.0)
    return out


def balance_histogram(frames: np.ndarray) -> np.ndarray:
    """Match every frame's histogram to the pooled histogram of all frames. [N, H, W] in [0, 1] -> same."""
    check_shape("frames", frames, ("N", "H", "W"))
    if len(frames) == 0:
        return frames.copy()
    # pooled quantile function on a fixed grid (memory O(grid), not O(N H W) sorted copies)
    q = np.linspace(0, 100, 1025)
    pooled = np.median(np.stack([np.percentile(f, q) for f in frames]), axis=0)
    out = np.empty_like(frames, dtype=np.float32)
    for k, f in enumerate(frames):
        ranks = np.argsort(np.argsort(f.ravel(), kind="stable"), kind="stable") / max(f.size - 1, 1) * 100
        out[k] = np.interp(ranks, q, pooled).reshape(f.shape)
    return np.clip(out, 0.0, 1.0)


def stretch_sequence(frames: np.ndarray, lo_pct: float = 0.5, hi_pct: float = 99.5, max_gain: float = 10.0) -> np.ndarray:
    """One affine map for all frames [N, H, W]: the pooled lo/hi percentiles go to 0/1 (gain <= max_gain,
    centred on the pooled median when capped), then clip."""
    check_shape("frames", frames, ("N", "H", "W"))
    if frames.size == 0:
        return frames.copy()
    sample = frames.ravel()[:: max(1, frames.size // 2_000_000)]  # bounded work on long sequences
    lo, hi, med = np.percentile(sample, [lo_pct, hi_pct, 50.0])
    gain = min(1.0 / max(hi - lo, 1e-9), max_gain)
    if gain < max_gain:
        return np.clip((frames - lo) * gain, 0.0, 1.0).astype(np.float32)
    return np.clip((frames - med) * gain + 0.5, 0.0, 1.0).astype(np.float32)


def preprocess_frames(frames: np.ndarray, cfg: PreprocessConfig | None = None) -> np.ndarray:
    """The paper's preprocessing: bilateral per frame, then balancing. frames float [N, H, W] in [0, 1]."""
    cfg = cfg or PreprocessConfig()
    check_shape("frames", frames, ("N", "H", "W"))
    out = np.asarray(frames, dtype=np.float32)
    if cfg.bilateral:
        out = (
            np.stack(
                [
                    bilateral_filter(
                        torch.from_numpy(np.ascontiguousarray(f)), cfg.radius, cfg.sigma_space, cfg.sigma_color
                    ).numpy()
                    for f in out
                ]
            )
            if len(out)
            else out
        )
    if cfg.balance == "affine":
        out = balance_affine(out, cfg.lo_pct, cfg.hi_pct)
    elif cfg.balance == "histogram":
        out = balance_histogram(out)
    elif cfg.balance == "none":
        out = np.clip(out, 0.0, 1.0)
    else:
        raise InputError(f"unknown brightness balance {cfg.balance!r} (affine | histogram | none)")
    return stretch_sequence(out, max_gain=cfg.stretch_max_gain) if cfg.stretch else out
