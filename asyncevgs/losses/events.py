"""L_evs (event-count consistency) and the gray conversion of event views (SPEC "The losses").

    L_evs = E || log I(t_e) - log I(t_s) - c * sum E(t_s, t_e) ||^2

over pairs of event-view times, with I the gray render (0.2989 R + 0.5870 G + 0.1140 B; gray
renders pass through), log(I + 1e-6), c the contrast threshold (the scene's, 0.2 when unknown) and
sum E the signed per-pixel event count in [t_s, t_e). The mean runs over pairs and pixels.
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
) -> Tensor:
    """L_evs for a batch of event-view pairs; a scalar.

    render_start, render_end: [B, H, W, C] renders (C = 3 or 1, linear, >= 0) at t_s and t_e;
    event_counts: [B, H, W] signed event counts (ON - OFF) in [t_s, t_e); contrast: c, a float or a
    0-d tensor (to learn it); mask: optional [B, H, W] weights (e.g. 0 outside the sensor's valid area).
    The mean of the squared residual over pairs and (weighted) pixels.
    """
    s = check_shape("render_start", render_start, ("B", "H", "W", "C"))
    check_shape("render_end", render_end, (s["B"], s["H"], s["W"], s["C"]))
    check_shape("event_counts", event_counts, (s["B"], s["H"], s["W"]))
    if not isinstance(contrast, Tensor) and not contrast > 0:
        raise InputError(f"event_loss: contrast must be > 0, got {contrast!r}")
    # renders are unclamped (SH colours can undershoot): clamp at 0 so that the log is defined
    ls = torch.log(to_gray(render_start)[..., 0].clamp_min(0) + LOG_EPS)
    le = torch.log(to_gray(render_end)[..., 0].clamp_min(0) + LOG_EPS)
    r = le - ls - contrast * event_counts.to(ls.dtype)
    if mask is None:
        return (r * r).mean()
    check_shape("mask", mask, (s["B"], s["H"], s["W"]))
    m = mask.to(r.dtype)
    return (m * r * r).sum() / m.sum().clamp_min(1e-12)
