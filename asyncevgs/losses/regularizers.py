"""The consistency regularisers of Stage 2 (paper Sec. "Consistency regularization").

- L_reg-r (RGB views): (1/N) sum_i ||g(I_i) - g(I)||^2 + ||g(I) - I'||^2, with I the render at the
  view's own pose, I_i its N sub-frame renders, I' the captured blurred frame and g a Gaussian
  blur (sigma ``blur_sigma`` px): the sharp render stays close to its sub-frames and, blurred, to
  the input.
- L_reg-e (event views): ||I(P) - G_ref(P)||^2, the render against the frozen Stage 1 model's
  render of the same view (colour distillation); the reference carries no gradient. Optionally
  both are Gaussian-blurred first (``blur_sigma`` > 0; not the paper's): the term then holds the
  colours and leaves the fine structure to the other terms.
Means over pixels and channels (and views), like the other losses.
"""

from __future__ import annotations

from torch import Tensor

from asyncevgs.errors import check_shape
from asyncevgs.losses.ssim import gaussian_blur_replicate

REG_BLUR_SIGMA = 2.0  # g's sigma in pixels (the paper leaves it open)


def gaussian_blur(image: Tensor, sigma: float = REG_BLUR_SIGMA) -> Tensor:
    """g: Gaussian blur of channels-last images [B, H, W, C] (replicate padding), same shape."""
    check_shape("image", image, ("B", "H", "W", "C"))
    return gaussian_blur_replicate(image.permute(0, 3, 1, 2), sigma).permute(0, 2, 3, 1)


def reg_rgb_loss(render: Tensor, sub_renders: Tensor, blurred: Tensor, blur_sigma: float = REG_BLUR_SIGMA) -> Tensor:
    """L_reg-r; a scalar. render: [B, H, W, C] at the view's own pose; sub_renders: [N, B, H, W, C];
    blurred: the captured frame [B, H, W, C]."""
    s = check_shape("render", render, ("B", "H", "W", "C"))
    n = check_shape("sub_renders", sub_renders, ("N", s["B"], s["H"], s["W"], s["C"]))["N"]
    check_shape("blurred", blurred, (s["B"], s["H"], s["W"], s["C"]))
    g_render = gaussian_blur(render, blur_sigma)
    g_subs = gaussian_blur(sub_renders.reshape(n * s["B"], s["H"], s["W"], s["C"]), blur_sigma)
    g_subs = g_subs.reshape(n, s["B"], s["H"], s["W"], s["C"])
    to_subs = ((g_subs - g_render[None]) ** 2).mean()
    return to_subs + ((g_render - blurred) ** 2).mean()


def reg_event_loss(render: Tensor, reference: Tensor, blur_sigma: float = 0.0) -> Tensor:
    """L_reg-e; a scalar. render, reference: [B, H, W, C] (the reference is G_ref's render, detached);
    ``blur_sigma`` > 0: both blurred by g of that sigma (pixels) first."""
    s = check_shape("render", render, ("B", "H", "W", "C"))
    check_shape("reference", reference, (s["B"], s["H"], s["W"], s["C"]))
    ref = reference.detach()
    if blur_sigma > 0:
        render, ref = gaussian_blur(render, blur_sigma), gaussian_blur(ref, blur_sigma)
    return ((render - ref) ** 2).mean()
