"""L_struct: the event structure loss, its structure extractor S and confidence map W (paper,
supplement "More details about the Event Structure Loss").

    L_struct = 1 - E_p[ W(p) * SSIM_cs(S(I_ren), S(I_evs))(p) ]

- S (local contrast normalisation): Y (BT.601 luma of RGB; gray input is Y) standardised by its
  local Gaussian mean and std, S = (Y - mu) / (sigma + c), then min-max normalised to [0, 1] per
  image. Invariant to brightness and contrast changes of Y where sigma >> c.
- W (from the event frame): Sobel magnitudes of the frame blurred at two scales,
  M = sqrt(gx^2 + gy^2 + 1e-12); robust normalisation N_R (clip at the 1st / 99th percentiles,
  min-max) -> M'_s, M'_l; persistence P = min(M'_l / (M'_s + eps), 1)^gamma; gate
  G = sigmoid(s (M'_l - tau)), s = 25, tau the 85th percentile of M'_l; W = N_R(M'_l P G); optional
  max-pool dilation (stride 1). W depends only on the event frame: it is a constant weight.
- SSIM_cs: the contrast-structure term of SSIM alone (luminance removed: E2V brightness is
  unreliable), 11x11 Gaussian window, valid windows only (zero padding would put a luminance step
  at the border); W is cropped to the pixels the windows are centred on.

The paper leaves the scales, c, gamma and the percentiles open; :class:`StructureConfig` holds our
choices, each documented.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from asyncevgs.errors import InputError, check_shape
from asyncevgs.losses.events import to_gray
from asyncevgs.losses.ssim import gaussian_blur_replicate, ssim_map


@dataclass(frozen=True)
class StructureConfig:
    """Parameters of S, W and the SSIM window (the paper's where it gives them)."""

    local_sigma: float = 2.0  # S: Gaussian sigma (px) of the local mean / std
    local_c: float = 0.01  # S: c, in luma units (an 8-bit step is 0.004)
    small_sigma: float = 1.0  # W: fine scale (px)
    large_sigma: float = 3.0  # W: coarse scale (px)
    gamma: float = 1.0  # W: persistence exponent
    gate_sharpness: float = 25.0  # W: s (paper: 25)
    gate_quantile: float = 0.85  # W: tau = this quantile of M'_l (paper: 85th percentile)
    robust_quantiles: tuple[float, float] = (0.01, 0.99)  # N_R: clip here, then min-max
    dilation: int = 0  # W: max-pool kernel (odd; 0 or 1: none)
    window_size: int = 11  # SSIM_cs window
    window_sigma: float = 1.5


def _minmax(x: Tensor) -> Tensor:
    """Per-image min-max to [0, 1] over the last three dims of x [B, C, H, W]."""
    lo = x.amin(dim=(1, 2, 3), keepdim=True)
    hi = x.amax(dim=(1, 2, 3), keepdim=True)
    return (x - lo) / (hi - lo).clamp_min(1e-12)


def robust_normalise(x: Tensor, quantiles: tuple[float, float] = (0.01, 0.99)) -> Tensor:
    """N_R: clip each image of x [B, C, H, W] to its (lo, hi) quantiles, then min-max to [0, 1]."""
    flat = x.flatten(1)
    q = torch.quantile(flat, torch.tensor(quantiles, dtype=x.dtype, device=x.device), dim=1)  # [2, B]
    lo, hi = q[0].view(-1, 1, 1, 1), q[1].view(-1, 1, 1, 1)
    return ((x.clamp(min=lo, max=hi) - lo) / (hi - lo).clamp_min(1e-12)).clamp(0, 1)


def structure(image: Tensor, cfg: StructureConfig = StructureConfig()) -> Tensor:
    """S: the structure map [B, H, W, 1] in [0, 1] of channels-last images [B, H, W, C] (C = 3 or 1)."""
    check_shape("image", image, ("B", "H", "W", "C"))
    y = to_gray(image).permute(0, 3, 1, 2)
    mu = gaussian_blur_replicate(y, cfg.local_sigma)
    var = (gaussian_blur_replicate(y * y, cfg.local_sigma) - mu * mu).clamp_min(0)
    # + (c / 100)^2 inside the root: sqrt's gradient at 0 is infinite, and flat regions have var = 0
    s = (y - mu) / ((var + (0.01 * cfg.local_c) ** 2).sqrt() + cfg.local_c)
    return _minmax(s).permute(0, 2, 3, 1)


def _sobel_magnitude(x: Tensor) -> Tensor:
    kx = torch.tensor([[-1.0, 0, 1], [-2, 0, 2], [-1, 0, 1]], dtype=x.dtype, device=x.device).view(1, 1, 3, 3)
    xp = F.pad(x, (1, 1, 1, 1), mode="replicate")
    gx = F.conv2d(xp, kx)
    gy = F.conv2d(xp, kx.transpose(2, 3))
    return torch.sqrt(gx * gx + gy * gy + 1e-12)


def confidence(event_frame: Tensor, cfg: StructureConfig = StructureConfig()) -> Tensor:
    """W: the confidence map [B, H, W, 1] in [0, 1] of gray event frames [B, H, W, 1] (or RGB)."""
    check_shape("event_frame", event_frame, ("B", "H", "W", "C"))
    if cfg.dilation not in (0, 1) and cfg.dilation % 2 == 0:
        raise InputError(f"confidence: dilation must be 0 or an odd kernel size, got {cfg.dilation}")
    with torch.no_grad():
        i = to_gray(event_frame).permute(0, 3, 1, 2)
        ms = robust_normalise(_sobel_magnitude(gaussian_blur_replicate(i, cfg.small_sigma)), cfg.robust_quantiles)
        ml = robust_normalise(_sobel_magnitude(gaussian_blur_replicate(i, cfg.large_sigma)), cfg.robust_quantiles)
        p = torch.clamp(ml / (ms + 1e-6), max=1.0) ** cfg.gamma
        tau = torch.quantile(ml.flatten(1), cfg.gate_quantile, dim=1).view(-1, 1, 1, 1)
        g = torch.sigmoid(cfg.gate_sharpness * (ml - tau))
        w = robust_normalise(ml * p * g, cfg.robust_quantiles)
        if cfg.dilation > 1:
            w = F.max_pool2d(w, cfg.dilation, stride=1, padding=cfg.dilation // 2)
    return w.permute(0, 2, 3, 1)


def structure_loss(
    render: Tensor,
    event_frame: Tensor,
    weight: Tensor | None = None,
    cfg: StructureConfig = StructureConfig(),
    event_structure: Tensor | None = None,
) -> Tensor:
    """L_struct of renders [B, H, W, C] (RGB or gray) against E2V frames [B, H, W, 1]; a scalar.

    weight: W [B, H, W, 1] (computed from the event frame when None; pass it to reuse a cached one);
    event_structure: S(event_frame) [B, H, W, 1], likewise (both depend on the event frame only).
    """
    s = check_shape("render", render, ("B", "H", "W", "C"))
    check_shape("event_frame", event_frame, (s["B"], s["H"], s["W"], "C"))
    w = confidence(event_frame, cfg) if weight is None else weight
    check_shape("weight", w, (s["B"], s["H"], s["W"], 1))
    se = structure(event_frame, cfg) if event_structure is None else event_structure
    check_shape("event_structure", se, (s["B"], s["H"], s["W"], 1))
    sr = structure(render, cfg).permute(0, 3, 1, 2)
    se = se.permute(0, 3, 1, 2).detach()
    cs = ssim_map(sr, se, cfg.window_size, cfg.window_sigma, padding="valid", cs_only=True)
    r = cfg.window_size // 2  # valid windows: W cropped to the pixels they are centred on
    return 1.0 - (w.permute(0, 3, 1, 2)[:, :, r : s["H"] - r, r : s["W"] - r] * cs).mean()
