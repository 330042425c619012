"""Image-quality measures for E2V outputs, as E2V papers compute them.

The ground truth is linear intensity; it is taken to display space with gamma 1/2.2, then each output
frame gets its best affine brightness map (least squares, ``a * out + b``) to the GT before SSIM / MSE,
because events carry no absolute brightness.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from asyncevgs.errors import check_shape

GAMMA = 2.2


def to_display(linear: torch.Tensor) -> torch.Tensor:
    """Linear intensity in [0, 1] -> display values ``I ** (1 / 2.2)``."""
    return linear.clamp(0, 1) ** (1.0 / GAMMA)


def affine_fit(out: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Per-image least-squares ``a * out + b`` closest to ``gt``; out, gt [..., H, W] -> same shape.

    Differentiable (used in the training loss). A constant output maps to the GT's mean."""
    o = out.flatten(-2)
    g = gt.flatten(-2)
    om, gm = o.mean(-1, keepdim=True), g.mean(-1, keepdim=True)
    oc = o - om
    var = (oc * oc).mean(-1, keepdim=True)
    a = (oc * (g - gm)).mean(-1, keepdim=True) / (var + 1e-12)
    return (a * oc + gm).reshape(out.shape)


def _gauss_window(size: int, sigma: float, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def ssim_map(x: torch.Tensor, y: torch.Tensor, data_range: float = 1.0, size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """SSIM map with a Gaussian window (Wang 2004; skimage ``gaussian_weights=True`` constants, sample
    covariance), valid region only. x, y [B, 1, H, W] -> [B, 1, H - size + 1, W - size + 1]."""
    check_shape("x", x, ("B", 1, "H", "W"))
    check_shape("y", y, ("B", 1, "H", "W"))
    g = _gauss_window(size, sigma, x.dtype, x.device)
    wx, wy = g.view(1, 1, 1, size), g.view(1, 1, size, 1)

    def blur(t: torch.Tensor) -> torch.Tensor:
        return F.conv2d(F.conv2d(t, wx), wy)

    n = size * size
    cov_norm = n / (n - 1)  # skimage's sample-covariance correction
    mx, my = blur(x), blur(y)
    vx = cov_norm * (blur(x * x) - mx * mx)
    vy = cov_norm * (blur(y * y) - my * my)
    vxy = cov_norm * (blur(x * y) - mx * my)
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    return ((2 * mx * my + c1) * (2 * vxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))


def ssim(x: torch.Tensor, y: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Mean SSIM per image, [B]. Inputs [B, 1, H, W] (at least 11 x 11)."""
    return ssim_map(x, y, data_range).mean(dim=(1, 2, 3))


def frame_scores(out: torch.Tensor, gt_linear: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(SSIM [N], MSE [N]) of outputs [N, H, W] (any brightness scale) against linear GT [N, H, W].

    The GT goes to display space, each output is affinely fitted to it, then clipped to [0, 1]."""
    check_shape("out", out, ("N", "H", "W"))
    check_shape("gt_linear", gt_linear, ("N", "H", "W"))
    gt = to_display(gt_linear.double())
    fit = affine_fit(out.double(), gt).clamp(0, 1)
    return ssim(fit[:, None], gt[:, None]), ((fit - gt) ** 2).mean(dim=(1, 2))
