"""Bilateral denoising and brightness balancing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from asyncevgs.e2v.preprocess import (
    PreprocessConfig,
    balance_affine,
    balance_histogram,
    bilateral_filter,
    bilateral_reference,
    frame_levels,
    preprocess_frames,
)
from asyncevgs.errors import InputError, ShapeError


def test_bilateral_matches_loop() -> None:
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (9, 11))
    got = bilateral_filter(torch.from_numpy(img), 2, 1.3, 0.2).numpy()
    np.testing.assert_allclose(got, bilateral_reference(img, 2, 1.3, 0.2), rtol=1e-10, atol=1e-12)


def test_bilateral_keeps_edges_removes_noise() -> None:
    rng = np.random.default_rng(1)
    clean = np.zeros((32, 32), np.float32)
    clean[:, 16:] = 0.8
    noisy = clean + rng.normal(0, 0.03, clean.shape).astype(np.float32)
    out = bilateral_filter(torch.from_numpy(noisy)).numpy()
    assert np.abs(out - clean).mean() < 0.5 * np.abs(noisy - clean).mean()
    # the step survives: contrast across the edge stays near 0.8
    assert out[:, 17:].mean() - out[:, :15].mean() > 0.75
    with pytest.raises(InputError):
        bilateral_filter(torch.zeros(4, 4), sigma_color=0)


def test_affine_balance_equalises_levels() -> None:
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 1, (24, 24)).astype(np.float32)
    frames = np.stack([np.clip(g * base + o, 0, 1) for g, o in [(0.5, 0.1), (0.8, 0.0), (0.6, 0.3), (0.7, 0.05), (0.4, 0.2)]])
    out = balance_affine(frames)
    lv = np.array([frame_levels(f) for f in out])
    assert np.ptp(lv[:, 0]) < 0.01 and np.ptp(lv[:, 1]) < 0.01
    assert np.ptp([frame_levels(f)[1] for f in frames]) > 0.2


def test_histogram_balance() -> None:
    rng = np.random.default_rng(3)
    frames = np.stack([rng.uniform(0, s, (16, 16)) for s in (0.3, 0.6, 0.9)]).astype(np.float32)
    out = balance_histogram(frames)
    means = out.mean(axis=(1, 2))
    assert np.ptp(means) < 0.05 < np.ptp(frames.mean(axis=(1, 2)))
    # rank order inside each frame is kept
    assert np.array_equal(np.argsort(out[0].ravel(), kind="stable"), np.argsort(frames[0].ravel(), kind="stable"))


def test_preprocess_frames_options() -> None:
    frames = np.random.default_rng(4).uniform(0, 1, (3, 12, 12)).astype(np.float32)
    for bal in ("affine", "histogram", "none"):
        out = preprocess_frames(frames, PreprocessConfig(balance=bal))
        assert out.shape == frames.shape and out.min() >= 0 and out.max() <= 1
    with pytest.raises(InputError):
        preprocess_frames(frames, PreprocessConfig(balance="bogus"))  # type: ignore[arg-type]
    with pytest.raises(ShapeError):
        preprocess_frames(frames[0])


def test_stretch_sequence_one_map_for_all_frames() -> None:
    from asyncevgs.e2v.preprocess import stretch_sequence

    rng = np.random.default_rng(5)
    frames = (0.4 + 0.2 * rng.uniform(0, 1, (3, 20, 20))).astype(np.float32)
    out = stretch_sequence(frames)
    assert out.min() == 0.0 and out.max() == 1.0
    # the same affine map everywhere: differences scale by one common gain
    g = (out[1, 3, 4] - out[2, 7, 9]) / (frames[1, 3, 4] - frames[2, 7, 9])
    inner = (out > 0) & (out < 1)
    np.testing.assert_allclose((out[inner] - out[inner].mean()), g * (frames[inner] - frames[inner].mean()), atol=1e-4)
    flat = np.full((2, 8, 8), 0.5, np.float32) + 1e-4 * rng.standard_normal((2, 8, 8)).astype(np.float32)
    assert np.ptp(stretch_sequence(flat)) < 0.02  # capped gain: noise is not blown up to full range
