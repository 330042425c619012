"""Per-pixel polarity balance (asyncevgs/e2v/balance.py): gains, where they apply, and what they fix."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.e2v.balance import (
    BalanceConfig,
    PolarityGains,
    count_polarities,
    gain_arrays,
    polarity_gains,
    signed_weight,
    signed_weights,
)
from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.e2v.stream import as_chunks, scan
from asyncevgs.e2v.voxel import events_to_voxel
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events
from asyncevgs.synth.esim import EsimConfig, EventSimulator


def _events(x, y, t, p) -> Events:
    return Events(np.array(x), np.array(y), np.array(t), np.array(p))


def test_gains_balance_the_weighted_counts_and_keep_their_sum():
    n_on, n_off = np.array([300, 100, 0, 50]), np.array([100, 300, 0, 50])
    g = polarity_gains(n_on, n_off, BalanceConfig(prior_events=0.0, max_gain=10.0))
    np.testing.assert_allclose(g.on * n_on, g.off * n_off)  # balanced
    np.testing.assert_allclose(g.on * g.off, 1.0)
    np.testing.assert_allclose(g.on * n_on + g.off * n_off, 2 * np.sqrt(n_on * n_off))
    assert g.on[2] == g.off[2] == 1.0  # no events, no prior: weight 1
    assert g.on[3] == 1.0


def test_prior_shrinks_sparse_pixels_and_the_clip_bounds_gains():
    few = polarity_gains(np.array([3]), np.array([0]), BalanceConfig(prior_events=20.0))
    many = polarity_gains(np.array([300]), np.array([0]), BalanceConfig(prior_events=20.0, max_gain=100.0))
    assert 0.9 < few.on[0] < 1.0 and many.on[0] < 0.3
    clipped = polarity_gains(np.array([300]), np.array([0]), BalanceConfig(prior_events=20.0, max_gain=2.0))
    assert clipped.on[0] == pytest.approx(0.5) and clipped.off[0] == pytest.approx(2.0)


@pytest.mark.parametrize("cfg", [BalanceConfig(prior_events=-1.0), BalanceConfig(max_gain=0.5), BalanceConfig(max_gain=np.inf)])
def test_bad_options_are_clear_errors(cfg):
    with pytest.raises(InputError, match="balance"):
        polarity_gains(np.ones(3), np.ones(3), cfg)


def test_counts_per_pixel_and_in_the_stream_scan():
    ev = _events([0, 1, 1, 2, 2, 2], [0, 0, 1, 1, 1, 1], [1, 2, 3, 4, 5, 6], [1, -1, 1, 1, 1, -1])
    on, off = count_polarities(ev, 3, 2)
    assert on.tolist() == [1, 0, 0, 0, 1, 2] and off.tolist() == [0, 1, 0, 0, 0, 1]
    sc = scan(as_chunks(ev, 4)(), None, (3, 2))  # two batches: the counts add up
    assert sc.polarity_counts[0].tolist() == on.tolist() and sc.polarity_counts[1].tolist() == off.tolist()
    assert scan(as_chunks(ev)()).polarity_counts is None
    with pytest.raises(InputError, match="outside"):
        count_polarities(ev, 2, 2)


def test_voxel_and_filter_weigh_events_by_their_pixels_gains():
    ev = _events([0, 0, 1, 1], [0, 0, 0, 0], [0, 10, 20, 30], [1, -1, 1, -1])
    g = PolarityGains(np.array([0.5, 2.0]), np.array([3.0, 0.25]))
    idx = ev.y.astype(np.int64) * 2 + ev.x
    assert signed_weights(ev.p, idx, g).tolist() == [0.5, -3.0, 2.0, -0.25]
    assert signed_weights(ev.p, idx, None).tolist() == [1, -1, 1, -1]
    for gains in (g, None):  # the compiled per-event weight the kernels use equals its numpy reference
        on, off = gain_arrays(gains)
        one = [signed_weight(int(pk), int(i), on, off) for pk, i in zip(ev.p, idx)]
        assert one == signed_weights(ev.p, idx, gains).tolist()
    plain = events_to_voxel(ev, 2, 2, 1, normalize=False)
    ones = events_to_voxel(ev, 2, 2, 1, normalize=False, gains=PolarityGains(np.ones(2), np.ones(2)))
    np.testing.assert_array_equal(plain, ones)
    got = events_to_voxel(ev, 2, 2, 1, normalize=False, gains=g)
    np.testing.assert_allclose(got.sum(0)[0], [0.5 - 3.0, 2.0 - 0.25])
    f = HighPassFilter(2, 1, 0.0, 0.2, gains=g)  # cutoff 0: plain integration
    f.update(ev)
    np.testing.assert_allclose(f.log_estimate(30)[0], [0.2 * (0.5 - 3.0), 0.2 * (2.0 - 0.25)])


def test_balance_removes_the_drift_of_mismatched_thresholds():
    """Event pixels with mismatched ON / OFF thresholds (the simulator's sigma) watch a texture sway
    back and forth. Integrating their events as +-C drifts each pixel by a pattern fixed to the
    sensor; integrated with the balance's weights, the error of each pixel's log intensity against
    the truth, at times along the stream, falls several times (the true thresholds stay unknown to it)."""
    W, H, C = 24, 16, 0.2
    rng = np.random.default_rng(0)
    tex = rng.uniform(0.05, 1.0, 4 * W)
    xs = np.arange(W, dtype=np.float64)
    sim = EventSimulator(W, H, EsimConfig(C=C, sigma=0.05), seed=1)
    parts, log0, checks = [], None, {}
    for k in range(4001):  # 2 s at 0.5 ms: four sways of 6 px each way
        t_us = 500 * k
        shift = 6.0 * np.sin(2 * np.pi * 2.0 * t_us * 1e-6) + 20.0
        img = np.clip(np.interp(xs + shift + 0.37 * np.arange(H)[:, None], np.arange(4 * W), tex), 0, 1)
        ev = sim.step(img, t_us)
        parts.append(ev)
        log_i = np.log(img + sim.config.eps)
        log0 = log_i if log0 is None else log0
        if k % 250 == 125:  # between sways too, where the texture is displaced
            checks[t_us] = (len(parts), log_i - log0)
    events = Events.concatenate(parts)
    assert len(events) > 50 * W * H
    sc = scan(as_chunks(events, 10_000)(), None, (W, H))
    gains = polarity_gains(*sc.polarity_counts, BalanceConfig())
    errs = {}
    for name, g in (("raw", None), ("balanced", gains)):
        f, fed, e = HighPassFilter(W, H, 0.0, C, gains=g), 0, []
        for t, (n_parts, truth) in checks.items():
            f.update(Events.concatenate(parts[fed:n_parts]))
            fed = n_parts
            e.append(np.abs(f.log_estimate(t) - truth))
        errs[name] = float(np.median(e))
    assert errs["raw"] > 1.0  # a log unit of fixed-pattern drift without the balance
    assert errs["balanced"] < errs["raw"] / 4
    # the gains follow the sensor's hidden thresholds: g+ ~ sqrt(C+ / C-)
    assert np.corrcoef(gains.on, np.sqrt(sim.c_on / sim.c_off))[0, 1] > 0.9
