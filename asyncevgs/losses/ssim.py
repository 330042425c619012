"""Differentiable SSIM (Wang et al. 2004) with a separable Gaussian window.

Constants K1 = 0.01, K2 = 0.03; population (biased) local statistics, i.e. skimage's
``use_sample_covariance=False``. ``padding="valid"`` keeps only windows that lie inside the image
(skimage's cropped mean); ``padding="same"`` zero-pads by ``window_size // 2`` exactly like
``F.conv2d(..., padding=window_size // 2)``, the variant 3DGS and gsplat's trainer use as a loss.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from asyncevgs.errors import InputError, ShapeError, check_shape

K1 = 0.01
K2 = 0.03


def gaussian_window(
    size: int = 11, sigma: float = 1.5, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
) -> Tensor:
    """1D Gaussian window [size], centred on ``(size - 1) / 2`` and normalised to sum to 1."""
    if not isinstance(size, int) or size < 1 or size % 2 == 0:
        raise InputError(f"gaussian_window: size must be a positive odd int, got {size!r}")
    if not sigma > 0:
        raise InputError(f"gaussian_window: sigma must be > 0, got {sigma!r}")
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2
    g = torch.exp(-(x * x) / (2.0 * sigma * sigma))
    return g / g.sum()


def _blur(t: Tensor, g: Tensor, pad: int) -> Tensor:
    """Separable depthwise Gaussian blur of t [B, C, H, W] with the 1D window g [k]."""
    c = t.shape[1]
    k = g.numel()
    wx = g.view(1, 1, 1, k).expand(c, 1, 1, k)
    wy = g.view(1, 1, k, 1).expand(c, 1, k, 1)
    t = F.conv2d(t, wx, padding=(0, pad), groups=c)
    return F.conv2d(t, wy, padding=(pad, 0), groups=c)


def gaussian_blur_replicate(x: Tensor, sigma: float) -> Tensor:
    """Gaussian blur of x [B, C, H, W] (window 2 ceil(3 sigma) + 1, replicate padding), same shape."""
    r = max(1, math.ceil(3.0 * sigma))
    g = gaussian_window(2 * r + 1, sigma, dtype=x.dtype, device=x.device)
    return _blur(F.pad(x, (r, r, r, r), mode="replicate"), g, 0)


def ssim_map(
    x: Tensor,
    y: Tensor,
    window_size: int = 11,
    sigma: float = 1.5,
    data_range: float = 1.0,
    padding: str = "valid",
    cs_only: bool = False,
) -> Tensor:
    """Per-pixel SSIM of x, y [B, C, H, W] -> [B, C, H', W'] (differentiable in both inputs).

    ``padding="valid"``: H' = H - window_size + 1 (needs H, W >= window_size); ``"same"``: H' = H,
    zero padding. With ``cs_only=True`` returns the contrast-structure term
    ``(2 sigma_xy + C2) / (sigma_x^2 + sigma_y^2 + C2)`` alone, C2 = (K2 * data_range)^2.
    Channels are filtered independently (depthwise conv); the window is built in x's dtype.
    """
    dims = check_shape("x", x, ("B", "C", "H", "W"))
    check_shape("y", y, (dims["B"], dims["C"], dims["H"], dims["W"]))
    if not (x.is_floating_point() and y.is_floating_point()):
        raise ShapeError(f"ssim_map: x and y must be floating point, got {x.dtype} and {y.dtype}")
    if x.dtype != y.dtype:
        raise ShapeError(f"ssim_map: x and y must share a dtype, got {x.dtype} and {y.dtype}")
    if padding not in ("valid", "same"):
        raise InputError(f"ssim_map: padding must be 'valid' or 'same', got {padding!r}")
    if not data_range > 0:
        raise InputError(f"ssim_map: data_range must be > 0, got {data_range!r}")
    g = gaussian_window(window_size, sigma, dtype=x.dtype, device=x.device)
    if padding == "valid":
        if dims["H"] < window_size or dims["W"] < window_size:
            raise ShapeError(f"ssim_map: valid SSIM needs H, W >= window_size = {window_size}, got {dims['H']} x {dims['W']}")
        pad = 0
    else:
        pad = window_size // 2

    # the five local means in one depthwise conv (2.3x faster than five on 2 cores)
    mx, my, ex2, ey2, exy = _blur(torch.cat([x, y, x * x, y * y, x * y], dim=1), g, pad).chunk(5, dim=1)
    mx2, my2, mxy = mx * mx, my * my, mx * my
    vx, vy, vxy = ex2 - mx2, ey2 - my2, exy - mxy
    c1 = (K1 * data_range) ** 2
    c2 = (K2 * data_range) ** 2
    cs = (2.0 * vxy + c2) / (vx + vy + c2)
    if cs_only:
        return cs
    return (2.0 * mxy + c1) / (mx2 + my2 + c1) * cs


def ssim(x: Tensor, y: Tensor, **kw) -> Tensor:
    """Mean of :func:`ssim_map` over every batch item, channel and pixel: a scalar tensor."""
    return ssim_map(x, y, **kw).mean()
