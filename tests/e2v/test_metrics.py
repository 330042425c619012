"""Evaluation metrics: SSIM against skimage, affine brightness fit."""

from __future__ import annotations

import numpy as np
import torch
from skimage.metrics import structural_similarity

from asyncevgs.e2v.metrics import affine_fit, frame_scores, ssim, to_display


def test_ssim_matches_skimage() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (40, 52))
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)
    want = structural_similarity(a, b, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=True)
    got = ssim(torch.from_numpy(a)[None, None], torch.from_numpy(b)[None, None]).item()
    assert abs(got - want) < 1e-6


def test_affine_fit_recovers_scale_and_offset() -> None:
    rng = np.random.default_rng(1)
    gt = torch.from_numpy(rng.uniform(0, 1, (3, 16, 16)))
    out = 3.0 * gt - 0.7
    np.testing.assert_allclose(affine_fit(out, gt).numpy(), gt.numpy(), atol=1e-10)
    flat = affine_fit(torch.zeros(1, 4, 4, dtype=torch.float64), gt[:1, :4, :4])
    assert torch.allclose(flat, gt[:1, :4, :4].mean().expand(1, 4, 4))


def test_frame_scores_perfect_linear_reconstruction() -> None:
    rng = np.random.default_rng(2)
    lin = torch.from_numpy(rng.uniform(0.05, 1, (2, 24, 24)).astype(np.float32))
    s, m = frame_scores(2 * to_display(lin) + 1, lin)
    assert torch.all(s > 0.999) and torch.all(m < 1e-10)
    s2, _ = frame_scores(torch.from_numpy(rng.uniform(0, 1, (2, 24, 24))), lin)
    assert torch.all(s2 < 0.3)
