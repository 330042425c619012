"""The one streamed reconstruction loop of the E2V stage: event batches in, images at chosen times out.

``run.run_e2v`` (frames on disk) and ``evaluate`` (scores against GT frames) both go through
:func:`reconstruct_stream`: a *schedule* cuts the stream into the windows a reconstructor is fed and
says after which of them an image is read out; a *reconstructor* (a network, optionally with a
filter image fused in, or the high-pass filter) turns windows into images. Memory: one window of
events (and one batch of the source).

Two schedules:

- :func:`window_steps`: ``run``'s consecutive count or duration windows (``voxel.iter_windows``); an
  image after each window that ``voxel.frame_schedule`` picked, at the window's end.
- :func:`time_steps`: images at given times ``t_k`` (the GT frames of a simulated stream). The stream
  is cut at each ``t_k`` (events with ``t <= t_k`` count for output ``k``) and each interval further into
  equal-count windows of about ``events_per_window`` events, so that the recurrent network sees
  windows of the size it was trained on; the last window of an interval ends at ``t_k``. An interval
  without events feeds nothing and repeats the image (the filter decays to ``t_k``). It needs the
  interval counts of a first pass (:func:`scan`).

Either schedule can be thinned by :func:`sparse_steps`: only the last ``fine_windows`` windows before
each image reach the network as they are (and the clean network's mirror ensemble runs on those only);
the windows farther from any image are merged (several to one network input) or reach the network's
input filters only. The recurrent state then sees a few windows of the trained size before each image,
while the input filters (``inputs.py``) still integrate every event.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple, Protocol

import numpy as np
import torch

from asyncevgs.e2v.balance import PolarityGains, count_polarities
from asyncevgs.e2v.ensemble import FlipEnsemble
from asyncevgs.e2v.fusion import fuse
from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.e2v.inputs import model_input_for
from asyncevgs.e2v.schedule import FarMode
from asyncevgs.e2v.voxel import WindowSpec, iter_windows
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events

Chunks = Callable[[], Iterable[Events]]  # a re-readable stream: each call iterates it from the start


def as_chunks(source: Events | Any, n: int | None = None) -> Chunks:
    """A re-readable stream of an in-memory ``Events`` (in batches of ``n`` events, default one batch)
    or of an open event reader (its ``chunks()``)."""
    if isinstance(source, Events):
        if n is None:
            return lambda: iter([source])
        if n <= 0:
            raise InputError(f"batch size must be positive, got {n}")
        return lambda: (source[i : i + n] for i in range(0, len(source), n))
    return source.chunks


class Scan(NamedTuple):
    """What one pass over a stream found."""

    num_events: int
    t_first: int | None  # None: no events
    t_last: int | None
    counts: np.ndarray | None  # int64 [K]: events with t <= times[k] (when times were given)
    polarity_counts: tuple[np.ndarray, np.ndarray] | None = None  # (ON, OFF) int64 [H * W] per pixel (when a size was given)


def check_times(times: Any) -> np.ndarray:
    """Output times as int64 [K] (us), strictly increasing, or an InputError."""
    times = np.asarray(times, dtype=np.int64)
    if times.ndim != 1 or len(times) == 0 or np.any(np.diff(times) <= 0):
        raise InputError("times must be a non-empty strictly increasing 1-D array of microseconds")
    return times


def scan(chunks: Iterable[Events], times: np.ndarray | None = None, size: tuple[int, int] | None = None) -> Scan:
    """Event count, first and last time, (with ``times`` [K]) the number of events at or before each
    time and (with ``size`` = (W, H)) each pixel's ON and OFF counts (``balance.py``), by one streamed pass."""
    n, t_first, t_last = 0, None, None
    counts = None if times is None else np.zeros(len(times), np.int64)
    pol = None if size is None else (np.zeros(size[0] * size[1], np.int64), np.zeros(size[0] * size[1], np.int64))
    for ev in chunks:
        if len(ev) == 0:
            continue
        if t_first is None:
            t_first = int(ev.t[0])
        t_last = int(ev.t[-1])
        n += len(ev)
        if counts is not None:
            counts += np.searchsorted(ev.t, times, side="right")
        if pol is not None:
            a, b = count_polarities(ev, size[0], size[1])
            pol[0][:] += a
            pol[1][:] += b
    return Scan(n, t_first, t_last, counts, pol)


@dataclass(frozen=True)
class Output:
    """An image the schedule asks for: at ``t_us``, covering events in ``[t0_us, t1_us)``."""

    t_us: int  # the time the image shows (event clock)
    t0_us: int
    t1_us: int
    num_events: int  # events in [t0_us, t1_us)


StepKind = Literal["fine", "coarse", "filters"]


class Step(NamedTuple):
    """One step of a schedule: feed a window (or nothing), then read an image out (or not)."""

    events: Events | None  # the window fed to the reconstructor; None: nothing fed
    t_in: int  # time the window's input is read at (the end of its voxel grid's input filters)
    out: Output | None  # image read out after this step; None: none
    # how a network takes it (sparse_steps): fine: the whole model (a mirror ensemble: all copies);
    # coarse: a mirror ensemble's unflipped copy only (merged windows, or windows before the
    # ensemble's); filters: only the network's input filters see the events
    kind: StepKind = "fine"
    windows: int = 1  # windows of the schedule this step holds (coarse: merged ones)


def window_steps(
    chunks: Iterable[Events], spec: WindowSpec, width: int, height: int, keep: set[int] | None, t_start: int | None = None
) -> Iterator[Step]:
    """``run``'s schedule: every window of ``voxel.iter_windows``, its input read at the window's end
    ``t1``; an image at ``t1`` after the windows whose index is in ``keep`` (None: every window)."""
    for k, (win, t0, t1) in enumerate(iter_windows(iter(chunks), spec, width, height, t_start=t_start)):
        yield Step(win, t1, Output(t1, t0, t1, len(win)) if keep is None or k in keep else None)


def time_plan(counts: np.ndarray, events_per_window: int | None) -> list[list[tuple[int, int]]]:
    """Per output time, the windows of :func:`time_steps` as (first, end) event indices of the stream.
    counts: int64 [K], events at or before each time (non-decreasing); ``events_per_window`` None:
    one window per interval."""
    if events_per_window is not None and events_per_window <= 0:
        raise InputError(f"events_per_window must be positive, got {events_per_window}")
    plan, start = [], 0
    for end in np.asarray(counts, np.int64).tolist():
        n = end - start
        wins: list[tuple[int, int]] = []
        if n > 0:
            m = 1 if events_per_window is None else max(1, math.ceil(n / events_per_window))
            edges = np.linspace(start, end, m + 1).round().astype(np.int64).tolist()
            wins = [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]
        plan.append(wins)
        start = end
    return plan


def _take(chunks: Iterable[Events]) -> Callable[[int], Events]:
    """``take(n)``: the next ``n`` events of the stream (fewer at its end)."""
    it = iter(chunks)
    buf: list[Events] = []
    have = 0

    def take(n: int) -> Events:
        nonlocal buf, have
        while have < n:
            ev = next(it, None)
            if ev is None:
                break
            if len(ev):
                buf.append(ev)
                have += len(ev)
        cat = Events.joined(buf)
        out, rest = cat[:n], cat[n:]
        buf, have = ([rest] if len(rest) else []), len(rest)
        return out

    return take


def time_steps(chunks: Iterable[Events], times: np.ndarray, counts: np.ndarray, events_per_window: int | None, t_first: int | None) -> Iterator[Step]:  # fmt: skip
    """Images at ``times`` [K] (us): the schedule of the module docstring. ``counts`` [K] from
    :func:`scan` of the same stream; ``t_first`` its first event (the first interval's start).
    Events after ``times[-1]`` are not read."""
    times = check_times(times)
    take = _take(chunks)
    start = 0
    for k, wins in enumerate(time_plan(counts, events_per_window)):
        t_k = int(times[k])
        t0 = (min(t_first, t_k) if t_first is not None else t_k) if k == 0 else int(times[k - 1]) + 1
        end = int(counts[k])
        out = Output(t_k, t0, t_k + 1, end - start)
        if not wins:
            yield Step(None, t_k, out)
        for a, b in wins:
            win = take(b - a)
            yield Step(win, t_k if b == end else int(win.t[-1]), out if b == end else None)
        start = end


def sparse_steps(steps: Iterable[Step], fine_windows: int | None, far: FarMode = "filters", merge_factor: int = 4,
                 ensemble_windows: int | None = None) -> Iterator[Step]:  # fmt: skip
    """A schedule thinned for speed: the last ``fine_windows`` windows before each image keep the
    trained size; of these the last ``ensemble_windows`` (None: all) are "fine" steps, the others
    "coarse" ones (a mirror ensemble's unflipped copy only). Farther windows become "coarse" steps of
    up to ``merge_factor`` merged windows (``far="merge"``) or "filters" steps (``far="filters"``);
    so do windows after the last image ("filters"). None: ``steps`` unchanged. Memory:
    ``fine_windows + merge_factor`` windows of lookahead."""
    if fine_windows is None:
        yield from steps
        return
    if fine_windows < 1 or merge_factor < 1 or (ensemble_windows is not None and ensemble_windows < 0):
        raise InputError(
            f"fine_windows and merge_factor must be >= 1 and ensemble_windows >= 0, got {fine_windows}, {merge_factor}, {ensemble_windows}"
        )
    if far not in ("merge", "filters"):
        raise InputError(f"unknown far-window mode {far!r} (merge | filters)")
    group = merge_factor if far == "merge" else 1
    n_ens = fine_windows if ensemble_windows is None else min(ensemble_windows, fine_windows)
    pending: deque[Step] = deque()  # windows without an image after them, not yet passed on

    def far_steps(n: int) -> Iterator[Step]:  # the n oldest pending windows, all far from an image
        while n > 0:
            part = [pending.popleft() for _ in range(min(group, n))]
            n -= len(part)
            if far == "filters":
                yield part[0]._replace(kind="filters")
            else:
                ev = Events.joined([p.events for p in part])
                yield Step(ev, part[-1].t_in, None, "coarse", len(part))

    for st in steps:
        if st.out is None:
            if st.events is not None:
                pending.append(st)
            if len(pending) >= fine_windows + group:  # the oldest group has fine_windows windows after it
                yield from far_steps(group)
            continue
        own = st.events is not None  # the image's own window counts among the last ones
        yield from far_steps(max(0, len(pending) - (fine_windows - own)))
        while pending:  # the last windows before the image: the ensemble on the last n_ens of them
            yield pending.popleft()._replace(kind="fine" if len(pending) < n_ens - own else "coarse")
        yield st._replace(kind="fine" if n_ens > 0 or not own else "coarse")
    while pending:  # after the last image: nothing reads them
        yield pending.popleft()._replace(kind="filters")


class Reconstructor(Protocol):
    """Turns windows into images: ``feed`` each window in stream order, ``read`` an image at a time."""

    def feed(self, events: Events, t_in: int, kind: StepKind = "fine") -> None: ...

    def read(self, t_us: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(image float32 [H, W], the network's own image before fusion or None)."""
        ...


class NetworkReconstructor:
    """A recurrent network (``(x, state) -> (pred [1, 1, H, W], state)``: FireNet, E2VID, FlipEnsemble)
    fed the input of each window (``inputs.model_input_for``), optionally with a filter image fused
    into what it reads out (``fusion.fuse``; the filter sees every window). Before the first window it
    reads mid-gray (0.5). Images are the network's values, not clipped. Steps of kind "coarse" run a
    mirror ensemble's unflipped copy only (``FlipEnsemble.plain``); "filters" steps feed the events to
    the input filters and the fused filter only. ``gains``: per-pixel polarity weights of the network's
    input (``balance.py``; the fused filter carries its own). ``bf16``: the network runs under bf16
    autocast (CPUs with native bf16: 1.4-1.6x at 320x180; its images come back as float32)."""

    def __init__(self, model: torch.nn.Module, width: int, height: int, t_init: int = 0,
                 fusion: HighPassFilter | None = None, fusion_weight: float = 0.0,
                 gains: PolarityGains | None = None, bf16: bool = False):  # fmt: skip
        # channels-last weights (converted in place: the caller's model too), inputs and states:
        # ~1.2x faster on CPU (oneDNN), images equal to ~1e-7
        self.model = model.eval().to(memory_format=torch.channels_last)
        self.mk = model_input_for(model, width, height, t_init, gains)
        self.state: Any = None
        self.pred: torch.Tensor | None = None
        self.blank = np.full((height, width), 0.5, np.float32)
        self.fusion, self.fusion_weight = fusion, float(fusion_weight)
        self.bf16 = bool(bf16)

    def feed(self, events: Events, t_in: int, kind: StepKind = "fine") -> None:
        if kind == "filters":
            self.mk.advance(events)
        else:
            run = self.model.plain if kind == "coarse" and isinstance(self.model, FlipEnsemble) else self.model
            x = self.mk(events, t_in).contiguous(memory_format=torch.channels_last)
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
                self.pred, self.state = run(x, self.state)
            if self.pred.dtype != torch.float32:
                self.pred = self.pred.float()
        if self.fusion is not None:
            self.fusion.update(events)  # every window, read out or not: the filter's state must follow the stream

    def read(self, t_us: int) -> tuple[np.ndarray, np.ndarray | None]:
        net = self.blank if self.pred is None else self.pred[0, 0].numpy()
        if self.fusion is None:
            return net, None
        return fuse(net, self.fusion.display(t_us), self.fusion_weight), net


class FilterReconstructor:
    """The high-pass filter's display image ``exp(L / 2.2)`` (``hpf.HighPassFilter.display``)."""

    def __init__(self, filt: HighPassFilter):
        self.filt = filt

    def feed(self, events: Events, t_in: int, kind: StepKind = "fine") -> None:
        self.filt.update(events)

    def read(self, t_us: int) -> tuple[np.ndarray, np.ndarray | None]:
        return self.filt.display(t_us), None


class Frame(NamedTuple):
    """An image of :func:`reconstruct_stream`."""

    image: np.ndarray  # float32 [H, W], the reconstructor's values (not clipped)
    unfused: np.ndarray | None  # float32 [H, W]: the network's image before fusion (None without fusion)
    out: Output
    window: int  # index of the schedule's last window fed before it (-1: none yet)


def reconstruct_stream(
    steps: Iterable[Step], recon: Reconstructor, on_window: Callable[[], None] | None = None
) -> Iterator[Frame]:
    """Run ``recon`` over a schedule's steps; yield the images it asks for. ``on_window`` is called
    once per window of the schedule fed (progress; a merged step counts its windows)."""
    k = -1
    for st in steps:
        if st.events is not None:
            recon.feed(st.events, st.t_in, st.kind)
            k += st.windows
            if on_window is not None:
                for _ in range(st.windows):
                    on_window()
        if st.out is not None:
            img, net = recon.read(st.out.t_us)
            yield Frame(img, net, st.out, k)
