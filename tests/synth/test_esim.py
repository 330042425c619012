"""Tests of the ESIM-style event camera model (asyncevgs.synth.esim)."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.synth.esim import EsimConfig, EventSimulator, esim_reference, simulate_events


def _random_frames(rng: np.random.Generator, n: int, h: int, w: int) -> np.ndarray:
    base = rng.uniform(0.05, 1.0, (h, w))
    walk = np.cumsum(rng.normal(0, 0.08, (n, h, w)), axis=0)
    return np.clip(base * np.exp(walk), 0.0, 1.0).astype(np.float32)


def test_first_step_initialises_only():
    sim = EventSimulator(8, 6, EsimConfig.clean(), seed=0)
    ev = sim.step(np.full((6, 8), 0.5, np.float32), 0)
    assert len(ev) == 0


def test_linear_log_ramp_gives_evenly_spaced_events():
    # log intensity rises by exactly 1.0 over 1000 us in one sample step: C = 0.2 -> events at 200..1000 us.
    cfg = EsimConfig.clean(C=0.2).with_(eps=1e-9)
    sim = EventSimulator(1, 1, cfg, seed=0)
    i0 = 0.1
    sim.step(np.array([[i0]], np.float32), 0)
    ev = sim.step(np.array([[i0 * np.e]], np.float64), 1000)
    assert list(ev.p) == [1] * 5 or list(ev.p) == [1] * 4  # 5th crossing sits at the float edge
    np.testing.assert_allclose(ev.t[:4], [200, 400, 600, 800], atol=1)
    # Falling back down gives OFF events at mirrored times.
    ev2 = sim.step(np.array([[i0]], np.float64), 2000)
    assert set(ev2.p.tolist()) == {-1}


def test_signed_count_times_c_tracks_log_change_clean():
    rng = np.random.default_rng(1)
    frames = _random_frames(rng, 40, 12, 16)
    t = np.arange(40) * 250
    cfg = EsimConfig.clean(C=0.15)
    sim = EventSimulator(16, 12, cfg, seed=3)
    ev = simulate_events(frames, t, cfg, seed=3)
    assert len(ev) > 100
    cnt = sim.signed_count_image(ev)
    dlog = np.log(frames[-1].astype(np.float64) + cfg.eps) - np.log(frames[0].astype(np.float64) + cfg.eps)
    err = np.abs(dlog - cfg.C * cnt)
    # Reference ends within one threshold of the signal on every pixel (strictly below C+ or above -C-).
    assert err.max() < cfg.C + 1e-9
    # and a systematic error (e.g. wrong sign, missed events) would break this on average
    assert np.corrcoef(dlog.ravel(), cnt.ravel())[0, 1] > 0.95


def test_kernel_matches_pure_python_reference():
    rng = np.random.default_rng(2)
    h, w = 5, 7
    cfg = EsimConfig(C=0.2, sigma=0.05)
    f0 = rng.uniform(0.05, 1, (h, w))
    f1 = np.clip(f0 * np.exp(rng.normal(0, 0.6, (h, w))), 0, 1)
    sim = EventSimulator(w, h, cfg, seed=5)
    ref0 = None
    sim.step(f0, 100)
    ref0 = sim._ref.copy()
    ev = sim.step(f1, 1100)
    L0 = np.log(f0.ravel() + cfg.eps)
    L1 = np.log(f1.ravel() + cfg.eps)
    ref_py = ref0.copy()
    want = esim_reference(L0, L1, ref_py, sim.c_on, sim.c_off, 100.0, 1100.0)
    assert len(want) == len(ev) > 0
    want.sort(key=lambda e: (e[1], e[0]))
    got_pix = ev.y.astype(int) * w + ev.x.astype(int)
    np.testing.assert_allclose(ev.t, np.rint([e[1] for e in want]), atol=1)
    # same multiset of (pixel, polarity)
    assert sorted(zip(got_pix.tolist(), ev.p.tolist())) == sorted((e[0], e[2]) for e in want)
    np.testing.assert_allclose(sim._ref, ref_py, atol=1e-12)


def test_events_sorted_in_window_and_typed():
    rng = np.random.default_rng(3)
    frames = _random_frames(rng, 10, 20, 30)
    sim = EventSimulator(30, 20, EsimConfig.realistic(), seed=0)
    prev = None
    for k, f in enumerate(frames):
        ev = sim.step(f, 1000 + 333 * k)
        assert ev.x.dtype == np.uint16 and ev.y.dtype == np.uint16 and ev.t.dtype == np.int64 and ev.p.dtype == np.int8
        if prev is not None and len(ev):
            assert np.all(np.diff(ev.t) >= 0)
            assert ev.t.min() >= prev and ev.t.max() <= 1000 + 333 * k
            assert int(ev.x.max()) < 30 and int(ev.y.max()) < 20
            assert set(np.unique(ev.p).tolist()) <= {-1, 1}
        prev = 1000 + 333 * k


def test_same_seed_same_events_different_seed_differs():
    rng = np.random.default_rng(4)
    frames = _random_frames(rng, 12, 10, 10)
    t = np.arange(12) * 1000
    a = simulate_events(frames, t, EsimConfig.realistic(), seed=7)
    b = simulate_events(frames, t, EsimConfig.realistic(), seed=7)
    c = simulate_events(frames, t, EsimConfig.realistic(), seed=8)
    for f in ("x", "y", "t", "p"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert len(a) != len(c) or not np.array_equal(a.t, c.t)


def test_refractory_period_respected():
    rng = np.random.default_rng(5)
    frames = _random_frames(rng, 30, 6, 6) ** 3  # strong changes -> bursts
    cfg = EsimConfig.clean().with_(refractory_us=300)
    ev = simulate_events(frames, np.arange(30) * 500, cfg, seed=0)
    ev_free = simulate_events(frames, np.arange(30) * 500, EsimConfig.clean(), seed=0)
    assert 0 < len(ev) < len(ev_free)
    pix = ev.y.astype(int) * 6 + ev.x.astype(int)
    for q in np.unique(pix):
        tq = ev.t[pix == q]
        assert np.all(np.diff(tq) >= 300 - 1)  # rounding to integer us


def test_leak_gives_on_events_at_rate_on_static_scene():
    cfg = EsimConfig.clean().with_(leak_rate_hz=2.0, random_initial_reference=True)
    sim = EventSimulator(20, 20, cfg, seed=0)
    img = np.full((20, 20), 0.4, np.float32)
    parts = [sim.step(img, k * 100_000) for k in range(51)]  # 5 s
    ev = parts[-1].concatenate(parts)
    assert set(np.unique(ev.p).tolist()) == {1}
    rate = len(ev) / 400 / 5.0
    assert 1.6 < rate < 2.4


def test_shot_noise_rate_on_static_scene():
    cfg = EsimConfig.clean().with_(shot_noise_rate_hz=5.0)
    sim = EventSimulator(40, 40, cfg, seed=1)
    img = np.full((40, 40), 0.5, np.float32)
    parts = [sim.step(img, k * 50_000) for k in range(41)]  # 2 s
    ev = parts[-1].concatenate(parts)
    rate = len(ev) / 1600 / 2.0
    assert 4.0 < rate < 6.0  # mean 5 Hz at I = 0.5, Poisson spread on 16000 events is ~1 %
    frac_on = float((ev.p > 0).mean())
    assert 0.45 < frac_on < 0.55


def test_lowpass_delays_response_to_a_step():
    img0 = np.full((4, 4), 0.1, np.float32)
    img1 = np.full((4, 4), 0.8, np.float32)
    t = [0, 1000] + [1000 + 1000 * k for k in range(1, 200)]
    frames = np.stack([img0] + [img1] * (len(t) - 1))
    fast = simulate_events(frames, np.array(t), EsimConfig.clean(), seed=0)
    slow = simulate_events(frames, np.array(t), EsimConfig.clean().with_(cutoff_hz=30.0), seed=0)
    assert len(fast) > 0 and abs(len(slow) - len(fast)) <= 16  # same total change, once settled
    assert np.median(slow.t) > np.median(fast.t) + 2000  # tau = 1 / (2 pi 30 Hz * ~0.8) ~ 6 ms


def test_buffer_growth_path_gives_same_events():
    rng = np.random.default_rng(6)
    frames = _random_frames(rng, 3, 8, 8) ** 4
    a = simulate_events(frames, np.arange(3) * 1000, EsimConfig.clean(C=0.05), seed=0)
    sim = EventSimulator(8, 8, EsimConfig.clean(C=0.05), seed=0)
    sim._cap = 1
    sim._buf_idx, sim._buf_t, sim._buf_p = np.empty(1, np.int64), np.empty(1), np.empty(1, np.int8)
    b = sim.step(frames[0], 0).concatenate([sim.step(frames[k], k * 1000) for k in range(1, 3)])
    assert len(a) > 8 and np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x) and np.array_equal(a.p, b.p)


def test_bad_inputs_raise_our_errors():
    sim = EventSimulator(4, 3, EsimConfig(), seed=0)
    with pytest.raises(ShapeError):
        sim.step(np.zeros((4, 3)), 0)
    sim.step(np.zeros((3, 4)), 10)
    with pytest.raises(InputError):
        sim.step(np.zeros((3, 4)), 5)
    with pytest.raises(InputError):
        sim.step(np.full((3, 4), np.nan), 20)
    with pytest.raises(InputError):
        EsimConfig(C=0.0)
    with pytest.raises(InputError):
        EventSimulator(0, 3, EsimConfig(), seed=0)


def test_bulk_helper_equals_streaming_and_max_log_change():
    rng = np.random.default_rng(9)
    frames = _random_frames(rng, 6, 5, 9)
    t = np.arange(6) * 700 + 3
    bulk = simulate_events(frames, t, EsimConfig.realistic(), seed=2)
    sim = EventSimulator(9, 5, EsimConfig.realistic(), seed=2)
    assert sim.max_log_change(frames[0]) == 0.0  # nothing seen yet
    parts = []
    for k in range(6):
        if k:
            want = np.abs(np.log(frames[k].astype(np.float64) + 1e-3) - np.log(frames[k - 1].astype(np.float64) + 1e-3)).max()
            assert abs(sim.max_log_change(frames[k]) - want) < 1e-9
        parts.append(sim.step(frames[k], int(t[k])))
    stream = parts[0].concatenate(parts)
    assert np.array_equal(bulk.t, stream.t) and np.array_equal(bulk.x, stream.x) and np.array_equal(bulk.p, stream.p)


def _noise_free_realistic() -> EsimConfig:
    # every deterministic non-ideality (thresholds, refractory, leak, low-pass, random initial reference);
    # shot noise is drawn per call over the whole interval, so it cannot match step by step
    return EsimConfig.realistic(C=0.1).with_(shot_noise_rate_hz=0.0, leak_rate_hz=20.0)


def _same(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("x", "y", "t", "p"))


def test_subset_stepping_of_all_pixels_equals_full_frames():
    rng = np.random.default_rng(11)
    h, w = 9, 13
    frames = _random_frames(rng, 7, h, w)
    t = [0, 300, 650, 1000, 1400, 1900, 2000]
    cfg = _noise_free_realistic()
    full = EventSimulator(w, h, cfg, seed=1)
    ev_full = [full.step(frames[k], t[k]) for k in range(7)]
    sub = EventSimulator(w, h, cfg, seed=1)
    ev_sub = [sub.step(frames[0], 0)]
    P = h * w
    for k0, k1 in ((1, 3), (4, 6)):  # every pixel sampled at the two full-frame times in between, any order
        pix = np.concatenate([np.arange(P)[::-1], np.arange(P)])
        ts = np.repeat([t[k0 + 1], t[k0]], P)
        ii = np.concatenate([frames[k0 + 1].ravel()[::-1], frames[k0].ravel()])
        ev_sub.append(sub.step_with_samples(frames[k1], t[k1], pix, ts, ii))
    a, b = ev_full[0].concatenate(ev_full), ev_sub[0].concatenate(ev_sub)
    assert len(a) > 50 and _same(a, b)
    for name in ("_ref", "_lp", "_last_t", "_last_raw"):
        np.testing.assert_array_equal(getattr(full, name), getattr(sub, name))


def test_subset_stepping_follows_each_pixels_own_samples():
    # pixels in S get an extra sample at t1, the others do not: each group behaves as if the whole frame did
    rng = np.random.default_rng(12)
    h, w = 12, 16
    frames = _random_frames(rng, 3, h, w) ** 2
    t = [100, 700, 1500]
    cfg = _noise_free_realistic()
    with_mid = EventSimulator(w, h, cfg, seed=4)
    parts_mid = [with_mid.step(frames[k], t[k]) for k in range(3)]
    without = EventSimulator(w, h, cfg, seed=4)
    parts_wo = [without.step(frames[0], t[0]), without.step(frames[2], t[2])]
    S = rng.permutation(h * w)[: h * w // 3]
    sim = EventSimulator(w, h, cfg, seed=4)
    sim.step(frames[0], t[0])
    ev = sim.step_with_samples(frames[2], t[2], S, np.full(len(S), t[1]), frames[1].ravel()[S])
    assert np.all(np.diff(ev.t) >= 0)  # one interval, still in time order
    pix = ev.y.astype(int) * w + ev.x.astype(int)
    inS = np.isin(pix, S)
    for ref_parts, mask in ((parts_mid, inS), (parts_wo, ~inS)):
        r = ref_parts[0].concatenate(ref_parts)
        rp = r.y.astype(int) * w + r.x.astype(int)
        keep = np.isin(rp, S) == (mask is inS)
        assert keep.sum() > 20
        assert (
            np.array_equal(r.t[keep], ev.t[mask])
            and np.array_equal(rp[keep], pix[mask])
            and np.array_equal(r.p[keep], ev.p[mask])
        )
    np.testing.assert_array_equal(sim._ref[S], with_mid._ref[S])
    rest = np.setdiff1d(np.arange(h * w), S)
    np.testing.assert_array_equal(sim._ref[rest], without._ref[rest])


def test_subset_stepping_rejects_bad_samples():
    sim = EventSimulator(4, 3, EsimConfig(), seed=0)
    img = np.full((3, 4), 0.5)
    with pytest.raises(InputError):  # the first call has no interval
        sim.step_with_samples(img, 0, np.array([0]), np.array([5]), np.array([0.5]))
    sim.step(img, 0)
    for pix, ts in (([12], [5]), ([-1], [5]), ([0], [0]), ([0], [10]), ([1, 1], [5, 5])):
        with pytest.raises(InputError):
            sim.step_with_samples(img, 10, np.array(pix), np.array(ts), np.full(len(pix), 0.5))
    with pytest.raises(InputError):
        sim.step_with_samples(img, 10, np.array([0]), np.array([5.5]), np.array([0.5]))  # times are integer us
    ev = sim.step_with_samples(img * 2, 10, np.array([1, 1]), np.array([7, 3]), np.array([0.9, 0.1]))
    assert len(ev) > 0 and set(ev.x.tolist()) <= {0, 1, 2, 3}
