"""The one streamed reconstruction loop (``stream.py``): the evaluation's images at given times are
the run's, whether the stream comes from memory or a file, in one batch or many."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from asyncevgs.cli import main
from asyncevgs.e2v.balance import BalanceConfig, count_polarities, polarity_gains
from asyncevgs.e2v.balance import summary as balance_summary
from asyncevgs.e2v.evaluate import reconstruct_as_run, reconstruct_at, reconstruct_hpf, reconstruct_learned
from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.e2v.inputs import model_input_for
from asyncevgs.e2v.models import FireNet, FireNetConfig
from asyncevgs.e2v.run import E2VRunConfig, run_e2v
from asyncevgs.e2v.stream import FilterReconstructor, as_chunks, scan, time_plan
from asyncevgs.e2v.training.data import SequenceConfig, make_sequence
from asyncevgs.errors import InputError
from asyncevgs.events import write_events
from asyncevgs.events.base import Events

W, H = 40, 30


@pytest.fixture(scope="module")
def seq() -> tuple[Events, np.ndarray]:
    """A clean generator stream and output times: its window ends plus a time before the first event,
    one just after another (an empty interval) and one after the last event."""
    q = make_sequence(3, SequenceConfig(width=W, height=H, num_windows=8, noise="clean"), "heldout")
    ev = q.events
    extra = [int(ev.t[0]) - 5, int(q.t_end_us[2]) + 1, int(ev.t[-1]) + 100]
    return ev, np.unique(np.concatenate([q.t_end_us, extra]))


def _reference_learned(model: torch.nn.Module, events: Events, times: np.ndarray, per: int) -> np.ndarray:
    """The evaluation's loop as it was before the streamed path (in memory, cut by index)."""
    model = model.to(memory_format=torch.channels_last)  # as the reconstructor runs it (equal to ~1e-7 otherwise)
    mk = model_input_for(model, W, H, int(events.t[0]))
    out = np.zeros((len(times), H, W), np.float32)
    state, img, start = None, np.full((H, W), 0.5, np.float32), 0
    for k, end in enumerate(np.searchsorted(events.t, times, side="right")):
        n = int(end) - start
        if n > 0:
            edges = np.linspace(start, end, max(1, math.ceil(n / per)) + 1).round().astype(np.int64)
            for a, b in zip(edges[:-1], edges[1:]):
                if b > a:
                    with torch.no_grad():
                        x = mk(events[int(a) : int(b)], int(times[k]) if b == end else int(events.t[int(b) - 1]))
                        pred, state = model(x.contiguous(memory_format=torch.channels_last), state)
                    img = pred[0, 0].numpy()
        out[k] = img
        start = int(end)
    return out


def _net() -> FireNet:
    torch.manual_seed(0)
    return FireNet(FireNetConfig(final_activation="sigmoid")).eval()


def test_learned_and_hpf_at_times_equal_the_reference_in_any_batching(seq: tuple[Events, np.ndarray]) -> None:
    ev, times = seq
    net = _net()
    ref = _reference_learned(net, ev, times, 137)
    assert np.array_equal(reconstruct_learned(net, ev, W, H, times, 137), ref)
    assert np.array_equal(reconstruct_learned(_net(), Events.concatenate([ev]), W, H, times, 137), ref)
    f, start, hpf = HighPassFilter(W, H, 1.0, 0.2, int(ev.t[0])), 0, []
    for t, end in zip(times, np.searchsorted(ev.t, times, side="right")):  # the filter's reference: whole intervals
        f.update(ev[start : int(end)])
        hpf.append(f.display(int(t)))
        start = int(end)
    out = reconstruct_hpf(ev, W, H, times, 1.0, 0.2)
    assert np.array_equal(out, np.stack(hpf))
    for n in (1, 7, 500):  # batches of n events (a reader's chunks) give the same images
        chunked = _Source(ev, n)
        assert np.array_equal(
            reconstruct_at(chunked, W, H, times, FilterReconstructor(HighPassFilter(W, H, 1.0, 0.2, int(ev.t[0]))), None), out
        )
    assert np.array_equal(out[0], np.ones((H, W), np.float32))  # no event before the first time: flat


class _Source:
    """An event reader's interface (``chunks()``) over memory, in batches of ``n``."""

    def __init__(self, ev: Events, n: int):
        self.chunks = as_chunks(ev, n)


def test_time_plan_cuts_each_interval_into_near_equal_windows() -> None:
    counts = np.array([0, 10, 10, 1010, 1011])
    plan = time_plan(counts, 300)
    assert [len(w) for w in plan] == [0, 1, 0, 4, 1]
    assert plan[3][0][0] == 10 and plan[3][-1][1] == 1010 and all(b - a == 250 for a, b in plan[3])
    assert time_plan(counts, None)[3] == [(10, 1010)]
    sc = scan(as_chunks(Events(np.zeros(5), np.zeros(5), np.arange(5) * 10, np.ones(5)), 2)(), np.array([0, 15, 100]))
    assert (sc.num_events, sc.t_first, sc.t_last, sc.counts.tolist()) == (5, 0, 40, [1, 2, 5])
    with pytest.raises(InputError):
        time_plan(counts, 0)


def _as_written(img: np.ndarray) -> np.ndarray:
    """What ``run_e2v`` without preprocessing writes for an image of the streamed loop."""
    q = np.round(np.clip(img, 0.0, 1.0) * 65535).astype(np.uint16).astype(np.float32) / 65535.0
    return np.round(np.clip(q, 0, 1) * 255).astype(np.uint8)


@pytest.mark.parametrize("method, balance", [("learned", "auto"), ("hpf", "off"), ("hpf", "on")])
def test_run_at_times_writes_the_evaluations_images(
    seq: tuple[Events, np.ndarray], tmp_path: Path, method: str, balance: str
) -> None:
    """``e2v run --times-us`` on an event file = ``evaluate`` on the same events in memory: the clean
    network as run (mirror ensemble, fusion) and the filter (with and without the polarity balance,
    whose gains come from the whole stream's counts), frame for frame."""
    ev, times = seq
    path = tmp_path / "events.h5"
    write_events(path, ev, W, H)
    cfg = E2VRunConfig(
        method=method, network="clean", times_us=tuple(times.tolist()), preprocess=False, progress=False, threads=1,
        balance=BalanceConfig(mode=balance),
    )  # fmt: skip
    s = run_e2v(path, tmp_path / "out", cfg)
    meta = json.loads((tmp_path / "out" / "frames.json").read_text())
    fr = meta["frames"]
    assert s["num_frames"] == len(fr) == len(times) and meta["windows"]["at_times"]
    assert [f["t_us"] for f in fr] == times.tolist() and all(f["t1_us"] == f["t_us"] + 1 for f in fr)
    assert sum(f["num_events"] for f in fr) == int(np.searchsorted(ev.t, times[-1], "right"))
    if method == "learned":
        assert s["network"] == "clean" and meta["ensemble"] == "flips" and meta["fusion"] is not None
        ref = reconstruct_as_run(ev, W, H, times, None, cfg).images
    else:
        gains = polarity_gains(*count_polarities(ev, W, H)) if balance == "on" else None
        assert meta["balance"] == (None if gains is None else balance_summary(gains, cfg.balance))
        ref = 0.5 * reconstruct_hpf(ev, W, H, times, cfg.hpf_cutoff_hz, 0.2, gains)
    written = np.stack([np.array(Image.open(tmp_path / "out" / f["file"])) for f in fr])
    assert np.array_equal(written, _as_written(ref))


def test_as_run_is_the_same_from_memory_and_from_batches(seq: tuple[Events, np.ndarray]) -> None:
    ev, times = seq
    cfg = E2VRunConfig(network="clean", events_per_window=150)
    a = reconstruct_as_run(ev, W, H, times, 0.25, cfg)
    b = reconstruct_as_run(_Source(ev, 7), W, H, times, 0.25, cfg)
    assert np.array_equal(a.images, b.images) and np.array_equal(a.unfused, b.unfused)
    assert a.network == "clean" and a.meta["fusion"]["contrast"] == 0.25 and a.windows == b.windows > len(times) // 2
    assert not np.array_equal(a.images, a.unfused)
    auto = reconstruct_as_run(ev, W, H, times)  # a short stream: the gate cannot tell, general network
    assert auto.network == "general" and auto.gate is not None and auto.gate.spread_ratio is None and auto.unfused is None


def test_run_times_errors(seq: tuple[Events, np.ndarray], tmp_path: Path) -> None:
    ev, times = seq
    path = tmp_path / "events.h5"
    write_events(path, ev, W, H)
    out = str(tmp_path / "o")
    assert main(["e2v", "run", str(path), "--out", out, "--method", "hpf", "--times-us", "3", "2"]) == 1
    assert main(["e2v", "run", str(path), "--out", out, "--method", "hpf", "--times-us", "3", "--num-frames", "2"]) == 1
    t = [str(int(x)) for x in times[1:4]]
    assert main(["e2v", "run", str(path), "--out", out, "--method", "hpf", "--times-us", *t]) == 0
    assert [f["t_us"] for f in json.loads((tmp_path / "o" / "frames.json").read_text())["frames"]] == [int(x) for x in t]
