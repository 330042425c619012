"""Differentiable training losses (pure torch functions on ``[B, C, H, W]`` tensors).

:func:`ssim_map` / :func:`ssim` are the Gaussian-window SSIM of Wang et al. 2004 with population
statistics; ``padding="same"`` is the zero-padded variant 3DGS / gsplat train with, ``"valid"``
the evaluation one (:mod:`asyncevgs.evaluate.metrics` uses it in float64).

One pure function per loss (SPEC "The losses"): L_blur (:mod:`.blur`), L_evs (:mod:`.events`),
L_struct with its extractor S and confidence W (:mod:`.structure`), L_reg-r and L_reg-e
(:mod:`.regularizers`); :func:`weighted_total` sums them with the paper's weights (:mod:`.weights`).
Channels-last ``[B, H, W, C]`` like the renders, except the SSIM functions.
"""

from asyncevgs.losses.blur import blur_loss, photometric_loss
from asyncevgs.losses.events import event_loss, to_gray
from asyncevgs.losses.regularizers import reg_event_loss, reg_rgb_loss
from asyncevgs.losses.ssim import gaussian_window, ssim, ssim_map
from asyncevgs.losses.structure import (
    StructureConfig,
    confidence,
    structure,
    structure_loss,
)
from asyncevgs.losses.weights import PAPER_WEIGHTS, weighted_total

__all__ = [
    "PAPER_WEIGHTS",
    "StructureConfig",
    "blur_loss",
    "confidence",
    "event_loss",
    "gaussian_window",
    "photometric_loss",
    "reg_event_loss",
    "reg_rgb_loss",
    "ssim",
    "ssim_map",
    "structure",
    "structure_loss",
    "to_gray",
    "weighted_total",
]
