"""The noise gate: spread ratio on clean and noisy synthetic streams, chunking, short streams, run_e2v."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from asyncevgs.e2v.balance import BalanceConfig
from asyncevgs.e2v.checkpoint import SHIPPED_CLEAN_WEIGHTS
from asyncevgs.e2v.gate import GateConfig, choose, gate_events, gate_stream, spread_ratio
from asyncevgs.e2v.run import E2VRunConfig, run_e2v
from asyncevgs.errors import InputError
from asyncevgs.events import write_events
from asyncevgs.events.base import Events

W, H = 24, 16
AMP = 0.3


def grating_events(duration_s: float = 1.2, noise_hz: float = 0.0, seed: int = 0) -> Events:
    """A drifting sine grating (log amplitude AMP, 6 px period, 100 px/s, top quarter of the image; the rest flat) seen by an ideal event
    camera with threshold 0.2 (1 ms steps), plus ``noise_hz`` random-polarity events per pixel."""
    rng = np.random.default_rng(seed)
    ts = np.arange(0, int(duration_s * 1e6), 1000)
    yy, xx = np.mgrid[0:H, 0:W]
    phase = 0.7 * yy
    level = np.floor(AMP * np.sin(2 * np.pi * (xx[None] - 1e-4 * ts[:, None, None]) / 6.0 + phase[None]) / 0.2)
    steps = np.diff(level, axis=0).astype(np.int64)  # [T-1, H, W] threshold crossings per step
    steps[:, H // 4 :] = 0  # the grating fills the top quarter; the rest of the scene is flat
    k, y, x = np.nonzero(steps)
    n = np.abs(steps[k, y, x])
    t = np.repeat(ts[1:][k], n)
    ev = [np.repeat(x, n), np.repeat(y, n), t, np.repeat(np.sign(steps[k, y, x]), n)]
    if noise_hz > 0:
        m = rng.poisson(noise_hz * duration_s * W * H)
        ev = [
            np.concatenate([a, b])
            for a, b in zip(
                ev, (rng.integers(0, W, m), rng.integers(0, H, m), rng.integers(0, ts[-1], m), rng.choice([-1, 1], m))
            )
        ]
    order = np.argsort(ev[2], kind="stable")
    return Events(*(a[order] for a in ev))


def test_spread_ratio_separates_clean_from_noisy() -> None:
    clean = gate_events(grating_events(), W, H)
    noisy = gate_events(grating_events(noise_hz=50.0), W, H)
    assert clean.spread_ratio is not None and noisy.spread_ratio is not None
    assert noisy.spread_ratio > 1.5 * clean.spread_ratio
    assert (clean.choice, noisy.choice) == ("clean", "general")
    assert clean.samples == 81  # every 10 ms from 0.2 s to 1.0 s


def test_spread_ratio_does_not_depend_on_chunking() -> None:
    ev = grating_events(noise_hz=2.0, seed=1)
    whole = spread_ratio([ev], W, H)
    cuts = np.sort(np.random.default_rng(0).integers(0, len(ev), 40))
    parts = [ev[int(a) : int(b)] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(ev)])]
    assert spread_ratio(iter(parts), W, H) == whole


def test_gate_reads_only_the_stream_start() -> None:
    ev = grating_events(duration_s=1.2)
    first = ev[: int(np.searchsorted(ev.t, 1_050_000, side="right"))]  # an event past the last sample time (1 s)
    read = []

    def chunks():
        for a in range(0, len(ev), 500):
            read.append(a)
            yield ev[a : a + 500]

    assert spread_ratio(chunks(), W, H) == spread_ratio([first], W, H)
    assert max(read) < len(first) + 500  # stopped right after the first second


def test_short_stream_is_undecided_and_goes_to_the_general_network() -> None:
    g = gate_events(grating_events(duration_s=0.25), W, H)
    assert g.spread_ratio is None and g.samples < GateConfig().min_samples and g.choice == "general"
    assert gate_stream([], W, H).choice == "general"
    assert choose(1.0) == "clean" and choose(3.0) == "general" and choose(None) == "general"
    with pytest.raises(InputError):
        spread_ratio([grating_events()], W, H, GateConfig(skip_us=2_000_000))


@pytest.mark.skipif(not SHIPPED_CLEAN_WEIGHTS.is_file(), reason="clean network not shipped")
def test_run_e2v_records_the_gate(tmp_path: Path) -> None:
    path = tmp_path / "events.h5"
    write_events(path, grating_events(), W, H)
    s = run_e2v(path, tmp_path / "auto", E2VRunConfig(num_frames=4, progress=False, threads=1))
    meta = json.loads((tmp_path / "auto" / "frames.json").read_text())
    assert s["network"] == "clean" == meta["noise_gate"]["choice"] and meta["weights"] == SHIPPED_CLEAN_WEIGHTS.name
    assert meta["ensemble"] == "flips" and meta["balance"] is None  # a clean stream: no polarity balance
    noisy = tmp_path / "noisy.h5"
    write_events(noisy, grating_events(noise_hz=50.0), W, H)
    s = run_e2v(noisy, tmp_path / "n", E2VRunConfig(num_frames=4, progress=False, threads=1))
    assert s["network"] == "general" and s["balance"] is not None
    forced = run_e2v(path, tmp_path / "forced", E2VRunConfig(network="general", num_frames=4, progress=False, threads=1))
    meta = json.loads((tmp_path / "forced" / "frames.json").read_text())
    assert (
        forced["network"] == "general"
        and meta["noise_gate"]["choice"] == "clean"  # asked for the balance only: off on a clean stream
        and meta["balance"] is None
        and meta["weights"] == "firenet_asyncevgs.pt"
        and meta["ensemble"] is None
    )
    cfg = E2VRunConfig(network="general", num_frames=4, progress=False, threads=1, balance=BalanceConfig(mode="on"))
    run_e2v(path, tmp_path / "on", cfg)
    meta = json.loads((tmp_path / "on" / "frames.json").read_text())
    assert meta["noise_gate"] is None and meta["balance"]["prior_events"] == 20.0  # not gated at all
    assert run_e2v(path, tmp_path / "h", E2VRunConfig(method="hpf", num_frames=4, progress=False))["network"] is None
