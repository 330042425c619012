"""PSNR / SSIM on display images agree with scikit-image to float64 precision."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.evaluate.metrics import psnr, ssim, to_display


def _smooth(rng: np.random.Generator, h: int, w: int, c: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    chans = [0.5 + 0.4 * np.sin(2 * np.pi * (rng.uniform(0.5, 3) * xx + rng.uniform(0.5, 3) * yy) + rng.uniform(0, 6))
             for _ in range(c)]  # fmt: skip
    return np.stack(chans, -1)


def _pairs():
    rng = np.random.default_rng(7)
    a = rng.random((40, 33, 3))
    yield "random", a, np.clip(a + 0.1 * rng.standard_normal(a.shape), 0, 1)
    s = _smooth(rng, 48, 64, 3)
    yield "smooth", s, np.clip(s + 0.03 * rng.standard_normal(s.shape), 0, 1)
    yield "smooth_vs_other", s, _smooth(rng, 48, 64, 3)
    g = _smooth(rng, 20, 17, 1)[..., 0]
    yield "gray", g, np.clip(g**1.3 + 0.02, 0, 1)


@pytest.mark.parametrize("name,a,b", list(_pairs()), ids=lambda v: v if isinstance(v, str) else "")
def test_ssim_matches_skimage(name: str, a: np.ndarray, b: np.ndarray) -> None:
    ref = structural_similarity(a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0,
                                channel_axis=-1 if a.ndim == 3 else None)  # fmt: skip
    assert abs(ssim(a, b) - ref) < 1e-5
    assert ssim(a, b) == pytest.approx(ref, abs=1e-12)  # same filter and crop: equal to rounding


@pytest.mark.parametrize("name,a,b", list(_pairs()), ids=lambda v: v if isinstance(v, str) else "")
def test_psnr_matches_skimage(name: str, a: np.ndarray, b: np.ndarray) -> None:
    assert psnr(a, b) == pytest.approx(peak_signal_noise_ratio(a, b, data_range=1.0), abs=1e-9)


def test_torch_inputs_and_dtypes() -> None:
    name, a, b = next(_pairs())
    ta = torch.from_numpy(a).float().requires_grad_(True)
    tb = torch.from_numpy(b).float()
    assert ssim(ta, tb) == pytest.approx(ssim(a.astype(np.float32), b.astype(np.float32)), abs=1e-12)
    assert psnr(ta, tb) == pytest.approx(psnr(a.astype(np.float32), b.astype(np.float32)), abs=1e-9)
    assert ssim(a, a) == pytest.approx(1.0, abs=1e-12)
    assert psnr(a, a) == math.inf


def test_values_are_clipped_first() -> None:
    rng = np.random.default_rng(1)
    a = rng.random((16, 16, 3))
    over = a.copy()
    over[0, 0] = 1.7
    over[3, 4] = -0.5
    clipped = np.clip(over, 0, 1)
    assert psnr(over, a) == psnr(clipped, a)
    assert ssim(over, a) == ssim(clipped, a)
    d = to_display(torch.tensor(over, dtype=torch.float32))
    assert d.dtype == np.float64 and d.min() >= 0 and d.max() <= 1
    np.testing.assert_allclose(d, np.clip(over.astype(np.float32), 0, 1))


def test_errors() -> None:
    a = np.zeros((16, 16, 3))
    with pytest.raises(ShapeError, match="same shape"):
        psnr(a, a[:, :15])
    with pytest.raises(ShapeError, match="11 x 11"):
        ssim(a[:10], a[:10])
    with pytest.raises(ShapeError):
        psnr(a[None], a[None])
    with pytest.raises(ShapeError, match="float"):
        psnr((a * 255).astype(np.uint8), (a * 255).astype(np.uint8))
    bad = a.copy()
    bad[2, 2, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        ssim(bad, a)
