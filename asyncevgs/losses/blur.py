"""L_blur and the 3DGS photometric loss: (1 - a) L1 + a (1 - SSIM) (a = 0.2, valid-window SSIM).

``photometric_loss`` is what vanilla 3DGS minimises on a single render; ``blur_loss`` averages the
N sub-frame renders into the blurred frame first (Deblurring-3DGS, the paper's L_blur).
"""

from __future__ import annotations

import torch
from torch import Tensor

from asyncevgs.errors import ShapeError, check_shape
from asyncevgs.losses.ssim import ssim


def photometric_loss(render: Tensor, target: Tensor, ssim_lambda: float = 0.2) -> Tensor:
    """(1 - a) |render - target|_1 + a (1 - SSIM(render, target)).

    render, target: [B, H, W, C] channels-last in [0, 1]. Returns a scalar."""
    s = check_shape("render", render, ("B", "H", "W", "C"))
    check_shape("target", target, (s["B"], s["H"], s["W"], s["C"]))
    l1 = (render - target).abs().mean()
    if ssim_lambda == 0:
        return l1
    d_ssim = 1.0 - ssim(render.permute(0, 3, 1, 2), target.permute(0, 3, 1, 2), padding="valid")
    return (1.0 - ssim_lambda) * l1 + ssim_lambda * d_ssim


def average_renders(sub_renders: Tensor | list[Tensor]) -> Tensor:
    """The blurred frame: plain mean of N sub-frame renders [N, B, H, W, C] (or a list of [B,H,W,C])."""
    x = torch.stack(list(sub_renders)) if isinstance(sub_renders, (list, tuple)) else sub_renders
    if x.dim() != 5 or x.shape[0] < 1:
        raise ShapeError(f"sub_renders: expected [N, B, H, W, C] with N >= 1, got {tuple(x.shape)}")
    return x.mean(dim=0)


def blur_loss(sub_renders: Tensor | list[Tensor], blurred: Tensor, ssim_lambda: float = 0.2) -> Tensor:
    """L_blur: the photometric loss between the mean of the sub-frame renders and the captured frame.

    sub_renders: [N, B, H, W, C] or N tensors [B, H, W, C]; blurred: [B, H, W, C]. Returns a scalar."""
    return photometric_loss(average_renders(sub_renders), blurred, ssim_lambda)
