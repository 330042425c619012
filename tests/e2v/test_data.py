"""Simulated training sequences."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.e2v.training.data import HELDOUT_IMAGES, TRAIN_IMAGES, SequenceConfig, make_dataset, make_sequence
from asyncevgs.errors import InputError


def test_splits_disjoint() -> None:
    assert not set(TRAIN_IMAGES) & set(HELDOUT_IMAGES)


def test_sequence_shapes_determinism_and_event_consistency() -> None:
    cfg = SequenceConfig(width=32, height=24, num_windows=6, noise="clean", procedural_fraction=0.0, events_per_pixel=(0.4, 0.4))
    a = make_sequence(3, cfg)
    b = make_sequence(3, cfg)
    assert a.voxels.shape == (6, 5, 24, 32) and a.gt.shape == (6, 24, 32)
    assert np.array_equal(a.voxels, b.voxels) and np.array_equal(a.gt, b.gt) and np.array_equal(a.events.t, b.events.t)
    assert np.all(np.diff(a.t_end_us) > 0) and a.gt.min() >= 0 and a.gt.max() <= 1
    assert not np.array_equal(make_sequence(4, cfg).gt, a.gt)
    # clean sensor: signed event count x C tracks the log-intensity change between window ends
    ev = a.events
    sel = (ev.t > a.t_end_us[0]) & (ev.t <= a.t_end_us[-1])
    count = np.zeros((24, 32))
    np.add.at(count, (ev.y[sel], ev.x[sel]), ev.p[sel])
    dlog = np.log(a.gt[-1] + 1e-3) - np.log(a.gt[0] + 1e-3)
    moving = np.abs(dlog) > 3 * a.threshold
    assert moving.sum() > 20
    corr = np.corrcoef(count[moving] * a.threshold, dlog[moving])[0, 1]
    assert corr > 0.8


def test_dataset_noise_presets() -> None:
    cfg = SequenceConfig(width=16, height=16, num_windows=3, noise="realistic")
    vox, gt = make_dataset(range(2), cfg, "heldout", progress=False)
    assert vox.shape == (2, 3, 5, 16, 16) and gt.shape == (2, 3, 16, 16)
    assert make_sequence(0, cfg, "heldout").noise == "realistic"


def test_preroll_takes_windows_at_the_end_and_feeds_the_filters() -> None:
    base = SequenceConfig(width=24, height=24, num_windows=4, noise="clean", hpf_inputs=(1.0,), events_per_pixel=(0.3, 0.3))
    pre = make_sequence(5, SequenceConfig(**{**base.__dict__, "preroll_fraction": 1.0}))
    plain = make_sequence(5, base)
    # without pre-roll nothing changes (the extra draw happens only when used)
    same = make_sequence(5, SequenceConfig(**{**base.__dict__, "preroll_fraction": 0.0}))
    assert np.array_equal(plain.voxels, same.voxels) and np.array_equal(plain.gt, same.gt)
    n_win = 4 * int(round(0.3 * 24 * 24))
    assert len(pre.events) > n_win and pre.t_end_us[0] > plain.t_end_us[-1]  # windows come late in the sweep
    # the hpf input channel of the first window holds the whole history, not just its window
    from asyncevgs.e2v.inputs import ModelInput

    mk = ModelInput(5, (1.0,), 24, 24, t_init=0)
    first_win = pre.events[len(pre.events) - n_win : len(pre.events) - n_win + n_win // 4]
    assert not np.allclose(mk.array(first_win, int(pre.t_end_us[0]))[5], pre.voxels[0, 5])


def test_preroll_at_a_random_start() -> None:
    base = SequenceConfig(
        width=24, height=24, num_windows=3, noise="clean", hpf_inputs=(1.0,), events_per_pixel=(0.2, 0.2), preroll_fraction=1.0
    )
    ends = [make_sequence(s, base) for s in range(4)]
    rand = [make_sequence(s, SequenceConfig(**{**base.__dict__, "preroll_start": "random"})) for s in range(4)]
    for e, r in zip(ends, rand):
        assert r.t_end_us[-1] <= e.t_end_us[-1] and len(r.events) <= len(e.events)  # windows lie inside the same sweep
    assert any(r.t_end_us[0] < e.t_end_us[0] for e, r in zip(ends, rand))  # not all at the end
    with pytest.raises(InputError, match="preroll_start"):
        make_sequence(0, SequenceConfig(**{**base.__dict__, "preroll_start": "middle"}))  # type: ignore[arg-type]


def test_dataset_same_for_any_worker_count() -> None:
    cfg = SequenceConfig(width=16, height=16, num_windows=3, hpf_inputs=(1.0,), preroll_fraction=0.5, preroll_start="random")
    v1, g1 = make_dataset(range(5), cfg, progress=False, workers=1)
    v2, g2 = make_dataset(range(5), cfg, progress=False, workers=2)
    assert np.array_equal(v1, v2) and np.array_equal(g1, g2)


def test_hand_shake_raises_the_event_rate() -> None:
    base = SequenceConfig(
        width=32, height=32, num_windows=4, noise="clean", events_per_pixel=(5.0, 5.0)
    )  # asks for more events than exist
    plain = make_sequence(3, base)
    again = make_sequence(3, SequenceConfig(**{**base.__dict__, "shake_px": (0.0, 0.0)}))
    assert np.array_equal(plain.voxels, again.voxels)  # no shake: the data stay as they were
    shaken = make_sequence(3, SequenceConfig(**{**base.__dict__, "shake_px": (8.0, 12.0)}))

    def rate(q) -> float:  # events per second up to the last window (the simulation stops once it has enough)
        return len(q.events) / q.t_end_us[-1]

    assert rate(shaken) > 2 * rate(plain)
