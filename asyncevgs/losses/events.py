"""L_evs (event-count consistency) and the gray conversion of event views (SPEC "The losses").

    L_evs = E || log I(t_e) - log I(t_s) - c * sum E(t_s, t_e) ||^2

over pairs of event-view times, with I the gray render (0.2989 R + 0.5870 G + 0.1140 B; gray
renders pass through), log(I + 1e-6), c the contrast threshold (the scene's, 0.2 when unknown) and
sum E the signed per-pixel event count in [t_s, t_e). The mean runs over pairs and pixels.

An event pixel responds to the log of *linear* intensity, while the renders are fit to the RGB
camera's display-encoded frames (a phone's sRGB-like curve, display ~ linear ** (1 / 2.2)). With
``gamma`` the renders are linearised first, I = gray(render ** gamma): the log change then has the
events' scale. ``gamma = 1`` is the paper's formula (log of the render as it is), which asks a
display-space render for a log change ``gamma`` times too large.
"""

from __future__ import annotations

import torch
from torch import Tensor

from asyncevgs.errors import InputError, ShapeError, check_shape

GRAY_WEIGHTS = (0.2989, 0.5870, 0.1140)  # ITU-R BT.601 luma, as LSENeRF and the paper
LOG_EPS = 1e-6
DEFAULT_CONTRAST = 0.2  # LSENeRF's, used where the scene's threshold is unknown


def to_gray(render: Tensor) -> Tensor:
    """Gray [..., H, W, 1] of a channels-last render [..., H, W, C] with C = 3 (BT.601 weights) or 1."""
    if render.ndim < 3 or render.shape[-1] not in (1, 3):
        raise ShapeError(f"to_gray: expected [..., H, W, 3] or [..., H, W, 1], got {list(render.shape)}")
    if render.shape[-1] == 1:
        return render
    w = torch.tensor(GRAY_WEIGHTS, dtype=render.dtype, device=render.device)
    return (render * w).sum(-1, keepdim=True)


def event_loss(
    render_start: Tensor,
    render_end: Tensor,
    event_counts: Tensor,
    contrast: float | Tensor = DEFAULT_CONTRAST,
    mask: Tensor | None = None,
    gamma: float = 1.0,
    eps: float = LOG_EPS,
) -> Tensor:
    """L_evs for a batch of event-view pairs; a scalar.

    render_start, render_end: [B, H, W, C] renders (C = 3 or 1; linear, or display-encoded with ``gamma``) at t_s and t_e;
    event_counts: [B, H, W] signed event counts (ON - OFF) in [t_s, t_e); contrast: c, a float or a
    0-d tensor (to learn it); mask: optional [B, H, W] weights (e.g. 0 outside the sensor's valid area);
    gamma: the renders' response exponent (each channel is raised to it before the gray conversion; 1: as
    they are); eps: the offset of the log. The mean of the squared residual over pairs and (weighted) pixels.
    """
    s = check_shape("render_start", render_start, ("B", "H", "W", "C"))
    check_shape("render_end", render_end, (s["B"], s["H"], s["W"], s["C"]))
    check_shape("event_counts", event_counts, (s["B"], s["H"], s["W"]))
    if not isinstance(contrast, Tensor) and not contrast > 0:
        raise InputError(f"event_loss: contrast must be > 0, got {contrast!r}")
    if not gamma > 0 or not eps > 0:
        raise InputError(f"event_loss: gamma and eps must be > 0, got {gamma!r} and {eps!r}")

    def log_linear(render: Tensor) -> Tensor:
        # renders are unclamped (SH colours can undershoot): clamp at 0 so that the power and the log are defined
        x = render.clamp_min(0)
        if gamma != 1.0:  # a positive floor: x ** gamma has an infinite slope at 0 for gamma < 1
            x = x.clamp_min(1e-12) ** gamma
        return torch.log(to_gray(x)[..., 0] + eps)

    ls, le = log_linear(render_start), log_linear(render_end)
    r = le - ls - contrast * event_counts.to(ls.dtype)
    if mask is None:
        return (r * r).mean()
    check_shape("mask", mask, (s["B"], s["H"], s["W"]))
    m = mask.to(r.dtype)
    return (m * r * r).sum() / m.sum().clamp_min(1e-12)
