"""Differentiable SSIM: window, identities, gradients, padding modes and skimage agreement."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from skimage.metrics import structural_similarity

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.losses import gaussian_window, ssim, ssim_map


def _pair(seed: int = 0, shape=(2, 3, 24, 20), dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(shape, generator=g, dtype=dtype)
    y = (x + 0.2 * torch.randn(shape, generator=g, dtype=dtype)).clamp(0, 1)
    return x, y


def test_gaussian_window() -> None:
    g = gaussian_window(11, 1.5, dtype=torch.float64)
    assert g.shape == (11,)
    torch.testing.assert_close(g.sum(), torch.tensor(1.0, dtype=torch.float64))
    torch.testing.assert_close(g, g.flip(0))
    assert int(g.argmax()) == 5
    with pytest.raises(InputError):
        gaussian_window(10)
    with pytest.raises(InputError):
        gaussian_window(11, 0.0)


@pytest.mark.parametrize("padding", ["valid", "same"])
def test_identical_images_give_one(padding: str) -> None:
    x, _ = _pair()
    m = ssim_map(x, x.clone(), padding=padding)
    torch.testing.assert_close(m, torch.ones_like(m))
    torch.testing.assert_close(ssim_map(x, x, padding=padding, cs_only=True), torch.ones_like(m))
    assert float(ssim(x, x, padding=padding)) == pytest.approx(1.0, abs=1e-12)


def test_output_shapes() -> None:
    x, y = _pair()
    assert ssim_map(x, y).shape == (2, 3, 14, 10)
    assert ssim_map(x, y, padding="same").shape == x.shape
    assert ssim_map(x, y, window_size=7, sigma=1.0).shape == (2, 3, 18, 14)
    assert ssim(x, y).shape == ()


def test_gradients_flow() -> None:
    x, y = _pair(dtype=torch.float32)
    x.requires_grad_(True)
    y.requires_grad_(True)
    for padding in ("valid", "same"):
        x.grad = y.grad = None
        (1 - ssim(x, y, padding=padding)).backward()
        assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
        assert y.grad is not None and torch.isfinite(y.grad).all() and y.grad.abs().sum() > 0


def test_gradcheck_small() -> None:
    x, y = _pair(shape=(1, 2, 13, 12))
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a: ssim_map(a, y, padding="same", cs_only=True).sum(), (x,))
    assert torch.autograd.gradcheck(lambda a: ssim(a, y), (x,))


def test_valid_matches_skimage() -> None:
    x, y = _pair(seed=3)
    ours = ssim_map(x, y).mean(dim=(2, 3))  # [B, C]
    for b in range(x.shape[0]):
        ref = structural_similarity(
            x[b].permute(1, 2, 0).numpy(), y[b].permute(1, 2, 0).numpy(), gaussian_weights=True, sigma=1.5,
            use_sample_covariance=False, data_range=1.0, channel_axis=-1)  # fmt: skip
        assert float(ours[b].mean()) == pytest.approx(ref, abs=1e-10)


def test_same_matches_dense_zero_padded_conv() -> None:
    """'same' equals the 3DGS formulation: a dense 2D Gaussian window, F.conv2d(padding=size // 2)."""
    x, y = _pair(seed=5)
    g = gaussian_window(11, 1.5, dtype=x.dtype)
    w = (g[:, None] * g[None, :]).expand(3, 1, 11, 11)

    def blur(t):
        return F.conv2d(t, w, padding=5, groups=3)

    mx, my = blur(x), blur(y)
    vx, vy, vxy = blur(x * x) - mx**2, blur(y * y) - my**2, blur(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    ref = ((2 * mx * my + c1) * (2 * vxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    torch.testing.assert_close(ssim_map(x, y, padding="same"), ref)
    torch.testing.assert_close(ssim_map(x, y, padding="same", cs_only=True), (2 * vxy + c2) / (vx + vy + c2))


def test_data_range_scales_constants() -> None:
    x, y = _pair()
    torch.testing.assert_close(ssim_map(255 * x, 255 * y, data_range=255.0), ssim_map(x, y))


def test_errors() -> None:
    x, y = _pair()
    with pytest.raises(ShapeError, match="y"):
        ssim_map(x, y[:, :2])
    with pytest.raises(ShapeError, match="x"):
        ssim_map(x[0], y[0])
    with pytest.raises(ShapeError, match="window_size"):
        ssim_map(x[..., :10, :], y[..., :10, :])
    with pytest.raises(ShapeError, match="dtype"):
        ssim_map(x, y.float())
    with pytest.raises(InputError, match="padding"):
        ssim_map(x, y, padding="reflect")
    with pytest.raises(InputError, match="data_range"):
        ssim_map(x, y, data_range=0.0)
    ssim_map(x[..., :10, :], y[..., :10, :], padding="same")  # 'same' has no minimum size
