"""Voxel grid, windows and frame schedule."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.e2v.voxel import (
    WindowSpec,
    count_for_num_frames,
    events_to_voxel,
    frame_schedule,
    iter_windows,
    normalize_voxel,
)
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events


def _random_events(rng: np.random.Generator, n: int, w: int, h: int, t_max: int = 100_000) -> Events:
    t = np.sort(rng.integers(0, t_max, n))
    return Events(rng.integers(0, w, n), rng.integers(0, h, n), t, rng.choice([-1, 1], n))


def _voxel_loop(ev: Events, B: int, w: int, h: int) -> np.ndarray:
    """Literal transcription of E2VID's events_to_voxel_grid (before normalisation)."""
    g = np.zeros((B, h, w))
    t0, t1 = float(ev.t[0]), float(ev.t[-1])
    dt = t1 - t0 if t1 > t0 else 1.0
    for x, y, t, p in zip(ev.x, ev.y, ev.t, ev.p):
        ts = (B - 1) * (t - t0) / dt
        ti = int(np.floor(ts))
        d = ts - ti
        if ti < B:
            g[ti, y, x] += p * (1 - d)
        if ti + 1 < B:
            g[ti + 1, y, x] += p * d
    return g


@pytest.mark.parametrize("B", [1, 3, 5])
def test_voxel_matches_loop(B: int) -> None:
    rng = np.random.default_rng(B)
    ev = _random_events(rng, 300, 9, 7)
    got = events_to_voxel(ev, B, 9, 7, normalize=False)
    np.testing.assert_allclose(got, _voxel_loop(ev, B, 9, 7), atol=1e-5)
    # polarity mass is conserved: each event's weights sum to its polarity
    assert abs(got.sum() - ev.p.sum()) < 1e-3


def test_voxel_kernel_matches_the_loop_normalised_and_with_gains() -> None:
    """The compiled grid and normalisation against the literal loop and ``normalize_voxel`` (numpy)."""
    from asyncevgs.e2v.balance import PolarityGains

    rng = np.random.default_rng(7)
    ev = _random_events(rng, 2000, 12, 10)
    ref = normalize_voxel(_voxel_loop(ev, 5, 12, 10))
    np.testing.assert_allclose(events_to_voxel(ev, 5, 12, 10), ref, atol=1e-5)
    on, off = rng.uniform(0.5, 1.5, 120), rng.uniform(0.5, 1.5, 120)
    weighted = Events(ev.x, ev.y, ev.t, ev.p)
    got = events_to_voxel(weighted, 5, 12, 10, normalize=False, gains=PolarityGains(on, off))
    g = np.zeros((5, 10, 12))  # the loop with +on / -off per pixel
    t0, t1 = float(ev.t[0]), float(ev.t[-1])
    for x, y, t, p in zip(ev.x, ev.y, ev.t, ev.p):
        ts = 4 * (t - t0) / (t1 - t0)
        ti, w = int(np.floor(ts)), (on if p > 0 else -off)[y * 12 + x]
        if ti < 5:
            g[ti, y, x] += w * (1 - (ts - ti))
        if ti + 1 < 5:
            g[ti + 1, y, x] += w * (ts - ti)
    np.testing.assert_allclose(got, g, atol=1e-5)


def test_voxel_normalisation_over_nonzero_only() -> None:
    rng = np.random.default_rng(0)
    ev = _random_events(rng, 200, 16, 16)
    raw = events_to_voxel(ev, 5, 16, 16, normalize=False)
    g = events_to_voxel(ev, 5, 16, 16)
    nz = raw != 0
    assert np.array_equal(g != 0, nz)
    assert abs(g[nz].mean()) < 1e-5
    assert abs(g[nz].std() - 1) < 1e-4


def test_voxel_empty_and_bounds() -> None:
    assert not events_to_voxel(Events.empty(), 5, 4, 3).any()
    assert events_to_voxel(Events.empty(), 5, 4, 3).shape == (5, 3, 4)
    with pytest.raises(InputError):
        events_to_voxel(Events([4], [0], [0], [1]), 5, 4, 3)
    assert not normalize_voxel(np.zeros((2, 2))).any()


def test_count_windows_partition_the_stream() -> None:
    rng = np.random.default_rng(1)
    ev = _random_events(rng, 1000, 10, 10)
    chunks = [ev[i : i + 77] for i in range(0, 1000, 77)]
    wins = list(iter_windows(iter(chunks), WindowSpec("count", events_per_window=150), 10, 10))
    assert [len(w) for w, _, _ in wins] == [150] * 6 + [100]
    assert np.array_equal(Events.concatenate([w for w, _, _ in wins]).t, ev.t)
    for (w, t0, t1), (_, n0, _) in zip(wins, wins[1:]):
        assert t1 == n0  # consecutive, no gaps
        assert t0 <= w.t[0] and w.t[-1] < t1


def test_windows_inside_one_chunk_are_views_of_it() -> None:
    """The cutters slice a chunk for its windows instead of copying its rest for each (quadratic in the
    chunk: 2.4 s over the large E2V bench scene); windows across chunks are joined copies."""
    rng = np.random.default_rng(2)
    ev = _random_events(rng, 1000, 10, 10)
    chunks = [Events(*(f[part].copy() for f in (ev.x, ev.y, ev.t, ev.p))) for part in (slice(0, 600), slice(600, None))]
    for spec in (WindowSpec("count", events_per_window=150), WindowSpec("duration", window_us=15_000)):
        wins = [w for w, _, _ in iter_windows(iter(chunks), spec, 10, 10)]
        assert np.array_equal(Events.concatenate(wins).t, ev.t)
        first = [w for w in wins if len(w) and w.t[-1] < chunks[0].t[-1]]
        assert len(first) >= 3 and all(np.shares_memory(w.t, chunks[0].t) for w in first)


def test_duration_windows() -> None:
    ev = Events([0, 1, 2, 3], [0, 0, 0, 0], [10, 15, 45, 46], [1, 1, -1, 1])
    wins = list(iter_windows(iter([ev]), WindowSpec("duration", window_us=10), 4, 1))
    assert [(t0, t1, len(w)) for w, t0, t1 in wins] == [(10, 20, 2), (20, 30, 0), (30, 40, 0), (40, 50, 2)]
    with pytest.raises(InputError):
        list(iter_windows(iter([ev]), WindowSpec("duration"), 4, 1))


def test_frame_schedule() -> None:
    s = frame_schedule(100, 10)
    assert len(s) == 10 and s[-1] == 99 and np.all(np.diff(s) > 0)
    gaps = np.diff(np.concatenate([[-1], s]))
    assert gaps.max() - gaps.min() <= 1  # evenly spread
    assert np.array_equal(frame_schedule(5, None), np.arange(5))
    assert np.array_equal(frame_schedule(5, 50), np.arange(5))
    with pytest.raises(InputError):
        frame_schedule(5, 0)


def test_count_for_num_frames() -> None:
    # small stream: windows shrink so that 30 frames exist
    assert count_for_num_frames(90_000, 30, 1280, 720) == 3000
    # large stream: capped at the 0.35 W H default
    assert count_for_num_frames(10**9, 30, 100, 100) == 3500
