"""Tests of the per-pixel refinement (asyncevgs.synth.refine): subset rendering and bisection."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.errors import InputError
from asyncevgs.synth.refine import BoundStats, bisect_samples, render_pixels
from asyncevgs.synth.rig import intrinsics
from asyncevgs.synth.trajectory import look_at

W, H = 64, 40


@pytest.fixture(scope="module")
def shelf():
    from asyncevgs.synth.scenes import build_preset

    p = build_preset("shelf", 0)  # many primitives, thin edges: culling and edge supersampling both matter
    K = intrinsics(W, H, 70)
    poses = np.stack(
        [look_at(np.array(p.path_start) + np.array([0.04 * k, 0.01 * k, 0.0]), np.array(p.target)) for k in range(3)]
    )
    return p.renderer(64, 0), K, poses


@pytest.mark.parametrize("ss,adaptive", [(2, True), (3, True), (2, False)])
def test_render_pixels_is_bit_identical_to_the_full_frame(shelf, ss, adaptive):
    r, K, poses = shelf
    full = [r.render(K, T, W, H, ss=ss, adaptive=adaptive)[0].reshape(-1, 3) for T in poses]
    rng = np.random.default_rng(0)
    view = rng.integers(0, 3, 900)
    pix = rng.integers(0, W * H, 900)  # scattered, with repeats, unsorted
    want = np.stack([full[v][q] for v, q in zip(view, pix)])
    for threads in (1, 2):
        np.testing.assert_array_equal(
            render_pixels(r, K, poses, W, H, view, pix, ss=ss, adaptive=adaptive, threads=threads), want
        )
    # a pixel's value does not depend on which others are asked for
    np.testing.assert_array_equal(render_pixels(r, K, poses, W, H, view[:7], pix[:7], ss=ss, adaptive=adaptive), want[:7])


def test_render_pixels_bad_input(shelf):
    r, K, poses = shelf
    with pytest.raises(InputError):
        render_pixels(r, K, poses, W, H, np.array([0]), np.array([W * H]))
    with pytest.raises(InputError):
        render_pixels(r, K, poses, W, H, np.array([3]), np.array([0]))
    with pytest.raises(InputError):
        render_pixels(r, K, poses, W, H, np.array([0, 1]), np.array([0]))
    assert render_pixels(r, K, poses, W, H, np.zeros(0, int), np.zeros(0, int)).shape == (0, 3)


def _signal(pix: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-pixel intensity over time: smooth ramps of different speeds, and a jump at t = 555 for pixel 0."""
    L = -4.0 + 0.0006 * (pix + 1) * t + 0.3 * np.sin(t / 97.0 + pix)  # up to 0.036 / 10 us
    I = np.exp(L)
    return np.where((pix == 0) & (t >= 555), 0.9, np.where(pix == 0, 0.01, I))


def test_bisection_meets_the_bound_on_smooth_signals_and_counts_the_jump():
    eps, step = 1e-3, 0.1
    pix = np.arange(6)
    ta, tb = np.zeros(6, np.int64), np.full(6, 1000, np.int64)
    La, Lb = (np.log(_signal(pix, t) + eps) for t in (ta, tb))
    calls = []

    def sample(times, view, p):
        calls.append(len(times))
        return _signal(p, times[view]).astype(np.float32)

    sp, st, si, leaves, unresolved = bisect_samples(sample, pix, ta, tb, La, Lb, step, max_depth=8, eps=eps)
    assert unresolved == 1  # the jump of pixel 0 cannot be split below 1000 / 2^8 us
    assert len(leaves) == 6 + len(sp)  # every sample adds one sub-step
    assert (leaves > step).sum() == 1 and leaves.max() > 4.0
    assert np.all((st > 0) & (st < 1000))
    np.testing.assert_allclose(si, _signal(sp, st), rtol=1e-6)
    # the jump is localised: pixel 0's samples bracket t = 555 within 1000 / 2^8 us
    t0 = np.sort(st[sp == 0])
    assert t0[t0 < 555].max() > 555 - 4 and t0[t0 >= 555].min() < 555 + 4
    # per pixel, the samples plus the ends satisfy the bound between neighbours in time (smooth pixels)
    for q in range(1, 6):
        tq = np.concatenate([[0], np.sort(st[sp == q]), [1000]])
        d = np.abs(np.diff(np.log(_signal(np.full(len(tq), q), tq) + eps)))
        assert d.max() <= step
    assert len(calls) <= 8  # one call per level, all steps together


def test_bisection_depth_limit_and_min_step():
    eps = 1e-3
    pix = np.array([1, 2])
    ta, tb = np.array([0, 0]), np.array([1000, 3])
    La, Lb = (np.log(_signal(pix, t) + eps) for t in (ta, tb))
    sample = lambda times, view, p: _signal(p, times[view]).astype(np.float32)  # noqa: E731
    sp, st, si, leaves, unresolved = bisect_samples(sample, pix, ta, tb, La, Lb, 1e-4, max_depth=2, eps=eps)
    # pixel 1: 1 + 2 samples at depth 2; pixel 2 (3 us long): split at 1 us, then [0, 1] is below
    # min_dt_us and [1, 3] splits once more at 2 us
    assert np.sum(sp == 1) == 3 and np.sum(sp == 2) == 2
    assert unresolved == len(leaves) == 4 + 3


def test_bound_stats_summary():
    b = BoundStats(C=0.2, target=0.5)
    b.add(np.full(98, 0.05))
    b.add(np.array([0.15, 0.5]))
    s = b.summary(n_pixels=10)
    assert s["pixel_steps"] == 100 and s["frac_dlog_gt_C"] == 0.01 and s["frac_dlog_gt_target"] == 0.02
    assert s["max_dlog_over_C"] == pytest.approx(2.5) and s["p99_dlog_over_C"] == pytest.approx(0.76, abs=0.011)
