"""Differentiable training losses (pure torch functions on ``[B, C, H, W]`` tensors).

:func:`ssim_map` / :func:`ssim` are the Gaussian-window SSIM of Wang et al. 2004 with population
statistics; ``padding="same"`` is the zero-padded variant 3DGS / gsplat train with, ``"valid"``
the evaluation one (:mod:`asyncevgs.evaluate.metrics` uses it in float64).
"""

from asyncevgs.losses.ssim import gaussian_window, ssim, ssim_map

__all__ = ["gaussian_window", "ssim", "ssim_map"]
