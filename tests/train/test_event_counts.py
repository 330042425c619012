"""Event counts between event-view times: one streamed pass equals a brute-force count."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.errors import InputError
from asyncevgs.events.base import Events
from asyncevgs.events.writers import write_events
from asyncevgs.train.event_counts import EventCounts, build_event_counts, count_image


@pytest.mark.parametrize("suffix", [".h5", ".raw"])
def test_streamed_counts_equal_brute_force(tmp_path, suffix):
    rng = np.random.default_rng(0)
    W, H, n = 37, 23, 50_000
    t = np.sort(rng.integers(1_000, 2_001_000, n)).astype(np.int64)
    ev = Events(
        rng.integers(0, W, n).astype(np.uint16),
        rng.integers(0, H, n).astype(np.uint16),
        t,
        rng.choice(np.array([-1, 1], np.int8), n),
    )
    path = tmp_path / f"events{suffix}"
    write_events(path, ev, W, H)
    times = np.array([5_000, 300_000, 300_001, 1_200_000, 1_999_999])
    out = build_event_counts(path, times, W, H, tmp_path / "cache" / "counts.npy", chunk_events=7_000)
    ec = EventCounts(out, times)
    assert len(ec) == 4
    for k in range(4):
        sel = (t >= times[k]) & (t < times[k + 1])
        want = count_image(ev.x[sel], ev.y[sel], ev.p[sel], W, H)
        assert np.array_equal(ec.counts(k), want), k
    assert not list((tmp_path / "cache").glob(".*"))  # no temp file left


def test_bad_times_and_caches_are_refused(tmp_path):
    with pytest.raises(InputError, match="at least 2"):
        build_event_counts(tmp_path / "x.h5", [5], 4, 4, tmp_path / "c.npy")
    with pytest.raises(InputError, match="strictly increasing"):
        build_event_counts(tmp_path / "x.h5", [5, 5], 4, 4, tmp_path / "c.npy")
    np.save(tmp_path / "c.npy", np.zeros((3, 4, 4), np.int16))
    with pytest.raises(InputError, match="3 times were given"):
        EventCounts(tmp_path / "c.npy", [1, 2, 3])
