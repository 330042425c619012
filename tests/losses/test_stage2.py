"""Stage 2's losses on toy inputs (issue 21's checks)."""

from __future__ import annotations

import pytest
import torch

from asyncevgs.errors import InputError
from asyncevgs.losses.events import event_loss, to_gray
from asyncevgs.losses.regularizers import reg_event_loss, reg_rgb_loss
from asyncevgs.losses.ssim import ssim_map
from asyncevgs.losses.structure import (
    StructureConfig,
    confidence,
    structure,
    structure_loss,
)
from asyncevgs.losses.weights import PAPER_WEIGHTS, weighted_total


def _scene(h: int = 48, w: int = 64, seed: int = 0) -> torch.Tensor:
    """A gray image [1, H, W, 1] with a few large blocks (stable edges) on a smooth ramp."""
    g = torch.Generator().manual_seed(seed)
    y = torch.linspace(0.2, 0.6, w).repeat(h, 1)
    for _ in range(4):
        r, c = torch.randint(0, h - 16, (1,), generator=g).item(), torch.randint(0, w - 16, (1,), generator=g).item()
        y[r : r + 14, c : c + 14] += 0.3
    return y.clamp(0, 1)[None, :, :, None]


def test_structure_is_invariant_to_brightness_and_contrast():
    y = _scene()
    s0 = structure(y, StructureConfig(local_c=1e-4))
    s1 = structure(0.5 * y + 0.3, StructureConfig(local_c=1e-4))
    assert s0.shape == y.shape and 0 <= s0.min() and s0.max() <= 1
    assert (s0 - s1).abs().max() < 0.02
    rgb = y.repeat(1, 1, 1, 3)  # an RGB image whose luma is y
    assert (structure(rgb) - structure(y)).abs().max() < 1e-3  # BT.601 weights sum to 0.9999


def test_confidence_is_high_on_stable_edges_and_low_on_fine_noise():
    h, w = 64, 96
    img = torch.full((1, h, w, 1), 0.4)
    img[:, :, w // 2 :, :] = 0.8  # one strong vertical edge at the middle
    g = torch.Generator().manual_seed(1)
    img[:, :, : w // 4, :] += 0.15 * torch.rand(1, h, w // 4, 1, generator=g)  # pixel noise on the left
    W = confidence(img)[0, :, :, 0]
    edge = W[8:-8, w // 2 - 2 : w // 2 + 2].mean()
    noise = W[8:-8, 4 : w // 4 - 4].mean()
    flat = W[8:-8, w // 2 + 8 : -8].mean()
    assert edge > 0.5 and noise < 0.1 * edge and flat < 0.05
    assert not confidence(img.requires_grad_()).requires_grad  # a constant weight


def test_ssim_cs_ignores_luminance_offsets():
    x = _scene().permute(0, 3, 1, 2)
    cs = ssim_map(x, x + 0.2, cs_only=True)
    full = ssim_map(x, x + 0.2)
    assert (cs - 1).abs().max() < 1e-3 and (full - 1).abs().max() > 0.05  # float32 moments: 2e-4


def test_structure_loss_prefers_the_right_structure():
    ev = _scene(seed=2)
    same = structure_loss(0.7 * ev.repeat(1, 1, 1, 3) + 0.1, ev)  # other brightness and contrast, same structure
    other = structure_loss(_scene(seed=5).repeat(1, 1, 1, 3), ev)
    assert same < other
    assert 0 <= same <= 1


def test_event_loss_is_zero_for_consistent_renders_and_its_gradient_points_the_right_way():
    torch.manual_seed(0)
    start = to_gray(0.2 + 0.6 * torch.rand(2, 8, 10, 3, dtype=torch.float64))  # gray renders [B, H, W, 1]
    counts = torch.randint(-3, 4, (2, 8, 10)).double()
    c = 0.2
    # an end render whose gray log-intensity moved by exactly c * counts
    g_end = to_gray(start)[..., 0] * torch.exp(c * counts) + 1e-6 * (torch.exp(c * counts) - 1)
    end = g_end[..., None]
    assert event_loss(start, end, counts, c) < 1e-10
    # too bright where events said darker: descent must darken it
    end2 = end.clone().requires_grad_()
    loss = event_loss(start, end2 * 1.2, counts, c)
    loss.backward()
    assert loss > 0 and (end2.grad > 0).all()  # d loss / d end > 0: a gradient step lowers end
    with pytest.raises(InputError, match="contrast"):
        event_loss(start, end, counts, 0.0)
    learn = torch.tensor(0.15, requires_grad=True)  # the threshold can be learnt
    event_loss(start, end, counts, learn).backward()
    assert learn.grad is not None and learn.grad < 0  # c too small: raising it lowers the loss


def test_event_loss_with_gamma_compares_the_linearised_renders_with_the_events():
    # events fire on linear light; the renders are display-encoded (display = linear ** (1 / 2.2))
    torch.manual_seed(1)
    lin_s = 0.05 + 0.5 * torch.rand(2, 8, 10, 1, dtype=torch.float64)
    counts = torch.randint(-3, 4, (2, 8, 10)).double()
    c, g = 0.2, 2.2
    lin_e = lin_s * torch.exp(c * counts)[..., None]
    disp_s, disp_e = lin_s ** (1 / g), lin_e ** (1 / g)
    assert event_loss(disp_s, disp_e, counts, c, gamma=g, eps=1e-12) < 1e-12
    # the paper's formula on display-space renders sees a log change 1 / gamma of the events' and is far off
    assert event_loss(disp_s, disp_e, counts, c, eps=1e-12) > 0.1 * (c * counts).pow(2).mean()
    # colour renders: each channel is linearised before the gray conversion, gray(x ** g), not gray(x) ** g
    tint = torch.tensor([1.0, 0.6, 0.3], dtype=torch.float64)
    rgb_s, rgb_e = disp_s * tint, (disp_s * tint).flip(-1)
    want = torch.log(to_gray(rgb_e**g)[..., 0] + 1e-6) - torch.log(to_gray(rgb_s**g)[..., 0] + 1e-6) - c * counts
    assert torch.allclose(event_loss(rgb_s, rgb_e, counts, c, gamma=g), want.pow(2).mean())
    wrong = torch.log(to_gray(rgb_e)[..., 0] ** g + 1e-6) - torch.log(to_gray(rgb_s)[..., 0] ** g + 1e-6) - c * counts
    assert not torch.allclose(event_loss(rgb_s, rgb_e, counts, c, gamma=g), wrong.pow(2).mean())
    # gamma < 1: a black pixel keeps a finite gradient
    x = torch.zeros(1, 2, 2, 1, dtype=torch.float64, requires_grad=True)
    event_loss(x, x + 0.5, torch.zeros(1, 2, 2, dtype=torch.float64), c, gamma=0.5).backward()
    assert torch.isfinite(x.grad).all()
    for bad in ({"gamma": 0.0}, {"eps": -1.0}):
        with pytest.raises(InputError, match="gamma and eps"):
            event_loss(disp_s, disp_e, counts, c, **bad)


def test_reg_e_is_zero_when_the_model_equals_g_ref_and_reg_r_when_consistent():
    r = torch.rand(1, 12, 16, 3, requires_grad=True)
    assert reg_event_loss(r, r.detach().clone()) == 0
    loss = reg_event_loss(r, torch.zeros_like(r))
    loss.backward()
    assert loss > 0 and r.grad.abs().sum() > 0
    img = torch.rand(1, 12, 16, 3)
    from asyncevgs.losses.regularizers import gaussian_blur

    assert reg_rgb_loss(img, img[None].repeat(5, 1, 1, 1, 1), gaussian_blur(img)) < 1e-12
    assert reg_rgb_loss(img, img[None].repeat(5, 1, 1, 1, 1) + 0.1, gaussian_blur(img)) > 0.005


def test_blurred_reg_e_holds_the_colours_and_lets_fine_detail_go():
    ref = torch.full((1, 24, 32, 3), 0.5)
    checker = 0.2 * ((torch.arange(24)[:, None] + torch.arange(32)[None]) % 2).float()[None, :, :, None] - 0.1
    detail = ref + checker  # the same mean colour, with pixel-scale structure G_ref lacks
    tinted = ref + torch.tensor([0.1, 0.0, -0.1])  # the same (no) structure, another colour
    plain = [reg_event_loss(x, ref) for x in (detail, tinted)]
    blurred = [reg_event_loss(x, ref, blur_sigma=2.0) for x in (detail, tinted)]
    assert plain[0] >= plain[1] * 0.9  # the paper's term punishes the detail about as much as the tint
    assert blurred[0] < 0.01 * blurred[1]  # blurred: the detail is nearly free, the tint is not
    assert blurred[1] > 0.9 * plain[1]
    r = detail.clone().requires_grad_(True)
    loss = reg_event_loss(r, r.detach().clone(), blur_sigma=2.0)
    loss.backward()
    assert loss == 0 and r.grad.abs().max() == 0


def test_a_zero_weight_removes_that_terms_gradient_exactly():
    x = torch.rand(1, 16, 16, 3, requires_grad=True)
    ev = torch.rand(1, 16, 16, 1)
    terms = {
        "struct": lambda: structure_loss(x, ev),
        "reg_e": lambda: reg_event_loss(x, torch.full_like(x, 0.5)),
    }
    total, values = weighted_total(terms, {**PAPER_WEIGHTS, "struct": 0.0})
    assert set(values) == {"reg_e"}
    (g_one,) = torch.autograd.grad(total, x)
    (g_ref,) = torch.autograd.grad(PAPER_WEIGHTS["reg_e"] * reg_event_loss(x, torch.full_like(x, 0.5)), x)
    assert torch.equal(g_one, g_ref)
    with pytest.raises(InputError, match="no weight"):
        weighted_total({"nope": lambda: x.sum()}, PAPER_WEIGHTS)
    with pytest.raises(InputError, match="every loss weight is 0"):
        weighted_total(terms, {"struct": 0.0, "reg_e": 0.0})
