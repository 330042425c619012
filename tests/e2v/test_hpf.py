"""High-pass filter baseline against its pure-python reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from asyncevgs.e2v.hpf import HighPassFilter, hpf_reference
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events


def _events(seed: int, n: int = 400) -> Events:
    rng = np.random.default_rng(seed)
    return Events(rng.integers(0, 6, n), rng.integers(0, 5, n), np.sort(rng.integers(0, 500_000, n)), rng.choice([-1, 1], n))


@pytest.mark.parametrize("cutoff", [0.0, 0.7, 5.0])
def test_matches_reference_in_pieces(cutoff: float) -> None:
    ev = _events(int(cutoff * 10))
    f = HighPassFilter(6, 5, cutoff, 0.17)
    for i in range(0, len(ev), 33):  # streaming in pieces gives the same state
        f.update(ev[i : i + 33])
    ref = hpf_reference(ev, 6, 5, 2 * math.pi * cutoff, 0.17, 600_000)
    np.testing.assert_allclose(f.log_estimate(600_000), ref, rtol=1e-5, atol=1e-6)


def test_zero_cutoff_is_integration() -> None:
    ev = _events(3)
    f = HighPassFilter(6, 5, 0.0, 0.2)
    f.update(ev)
    counts = np.zeros((5, 6))
    np.add.at(counts, (ev.y, ev.x), ev.p)
    np.testing.assert_allclose(f.log_estimate(10**7), 0.2 * counts, atol=1e-6)


def test_decay_to_zero_and_display() -> None:
    f = HighPassFilter(2, 1, 10.0, 0.2)
    f.update(Events([0], [0], [0], [1]))
    assert f.log_estimate(0)[0, 0] == pytest.approx(0.2, rel=1e-6)
    assert abs(f.log_estimate(2_000_000)[0, 0]) < 1e-6  # 2 s at 63 rad/s
    assert f.display(0)[0, 0] == pytest.approx(math.exp(0.2 / 2.2), rel=1e-5)
    with pytest.raises(InputError):
        HighPassFilter(2, 1, -1.0)
    with pytest.raises(InputError):
        f.update(Events([2], [0], [1], [1]))
