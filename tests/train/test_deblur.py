"""The deblur MLP: input and head shapes, factor clamps, and sub-frame averaging on a 1-D toy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from asyncevgs.errors import ShapeError
from asyncevgs.losses.blur import average_renders, blur_loss
from asyncevgs.render import rasterization
from asyncevgs.train.config import DeblurConfig
from asyncevgs.train.deblur import DeblurMLP, sincos_encoding, sub_frame_gaussians


def test_shapes_and_clamps() -> None:
    torch.manual_seed(0)
    mlp = DeblurMLP(DeblurConfig())
    assert mlp.input_dim == 85 and sincos_encoding(torch.zeros(7, 3), 3).shape == (7, 18)
    assert [m.out_features for m in (mlp.head_p, mlp.head_s, mlp.head_r)] == [12, 15, 20]
    assert sum(isinstance(m, torch.nn.Linear) for m in mlp.trunk) == 3
    for p in mlp.parameters():  # large outputs must still be clamped
        p.data.mul_(50)
    N = 11
    means, ls, q = torch.randn(N, 3), torch.randn(N, 3), torch.randn(N, 4)
    dp, fs, fr = (t.detach() for t in mlp(means, torch.randn(3), ls, q))
    assert dp.shape == (N, 4, 3) and fs.shape == (N, 5, 3) and fr.shape == (N, 5, 4)
    hi = float(torch.tensor(1.1))  # 1.1 in float32
    assert float(fs.min()) >= 1.0 and float(fs.max()) <= hi and float(fr.min()) >= 1.0 and float(fr.max()) <= hi
    assert (fs == 1.0).any() and (fs == hi).any()  # both clamps are reached
    with pytest.raises(ShapeError):
        mlp(means, torch.randn(3), ls[:5], q)
    # inputs are detached: no gradient reaches the Gaussians through the MLP's input
    m = means.clone().requires_grad_()
    mlp(m, torch.randn(3), ls, q)[0].sum().backward()
    assert m.grad is None


def test_sub_frames_keep_the_last_mean() -> None:
    torch.manual_seed(0)
    mlp = DeblurMLP(DeblurConfig())
    means, ls, q = torch.randn(6, 3), torch.randn(6, 3), torch.randn(6, 4)
    subs = sub_frame_gaussians(mlp, means, ls, q, torch.zeros(3), torch.zeros(3), 2.0)
    assert len(subs) == 5 and torch.equal(subs[-1][0], means)
    assert all(not torch.equal(s[0], means) for s in subs[:-1])
    assert all(torch.all(s[1] >= torch.exp(ls) - 1e-6) for s in subs)


def _render(means: torch.Tensor, scales: torch.Tensor, quats: torch.Tensor, W: int = 40, H: int = 12) -> torch.Tensor:
    K = torch.tensor([[[20.0, 0, W / 2], [0, 20.0, H / 2], [0, 0, 1]]])
    col = torch.tensor([[1.0, 0.8, 0.3]]).expand(len(means), 3)
    img, _, _ = rasterization(means, quats, scales, torch.full((len(means),), 0.95), col, torch.eye(4)[None], K, W, H)
    return img


def test_five_renders_average_to_a_blurred_target_1d() -> None:
    """A Gaussian swept along x: the 5-sub-frame mean matches the blurred frame, and the MLP learns it."""
    q = torch.tensor([[1.0, 0, 0, 0]])
    s = torch.tensor([[0.05, 0.05, 0.05]])
    shifts = torch.linspace(-0.3, 0.3, 5)
    subs = [_render(torch.tensor([[float(dx), 0.0, 2.0]]), s, q) for dx in shifts]
    target = average_renders(subs)
    assert float(blur_loss(subs, target)) < 1e-6
    sharp = _render(torch.tensor([[0.0, 0.0, 2.0]]), s, q)
    assert float(blur_loss([sharp] * 5, target)) > 0.01  # one sharp render does not explain the blur

    torch.manual_seed(0)
    mlp = DeblurMLP(dataclasses.replace(DeblurConfig(), lambda_p=0.05))
    opt = torch.optim.Adam(mlp.parameters(), lr=3e-3)
    means = torch.tensor([[0.0, 0.0, 2.0]])

    def loss_now() -> torch.Tensor:
        g = sub_frame_gaussians(mlp, means, torch.log(s), q, torch.zeros(3), torch.zeros(3), 1.0)
        return blur_loss([_render(m, sc, qq) for m, sc, qq in g], target)

    first = float(loss_now().detach())
    for _ in range(150):
        opt.zero_grad()
        loss = loss_now()
        loss.backward()
        opt.step()
    last = float(loss_now().detach())
    assert last < 0.35 * first, (first, last)
    dx = sub_frame_gaussians(mlp, means, torch.log(s), q, torch.zeros(3), torch.zeros(3), 1.0)
    xs = np.sort([float(m[0, 0].detach()) for m, _, _ in dx])
    assert xs[-1] - xs[0] > 0.3  # the learned sub-frames spread along the sweep
