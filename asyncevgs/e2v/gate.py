"""The noise gate: which of the two shipped networks reconstructs a stream.

We ship two FireNet weights (``weights/MODEL_CARD.md``): a *general* one trained on clean and
v2e-noisy scenes alike, and a *clean* one fine-tuned on noise-free scenes only, which is sharper on
clean streams and fails on noisy ones. The gate looks at the start of a stream and picks one.

Statistic (the *spread ratio*): two per-pixel high-pass filters over the same events, a slow one
(1 Hz, nearly an integrator) and a fast one (10 Hz). On a clean stream both track the scene's log
intensity and their per-frame spatial std differ by the scene's low frequencies only; noise events
are a random walk that the slow filter keeps and the fast one forgets, so the slow filter's spread
grows. The gate samples ``std(L_slow) / std(L_fast)`` every ``step_us`` from ``skip_us`` to
``span_us`` after the first event and takes the median. Below ``threshold``: clean network; at or
above, or when the stream is too short to say (fewer than ``min_samples`` samples): general network,
which is never far off. The ratio does not depend on the per-event step (both filters scale alike).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events

Choice = Literal["general", "clean"]


@dataclass(frozen=True)
class GateConfig:
    """Noise gate settings (times in microseconds of the event clock)."""

    slow_hz: float = 1.0  # cutoff of the filter that keeps noise
    fast_hz: float = 10.0  # cutoff of the filter that forgets it
    skip_us: int = 200_000  # stream start left out: both filters start flat and need to settle
    span_us: int = 1_000_000  # the gate looks at events up to this long after the first one
    step_us: int = 10_000  # sampling period of the ratio
    threshold: float = 2.0  # median spread ratio at or above this: noisy (set on training scenes, MODEL_CARD.md)
    min_samples: int = 10  # fewer samples than this (a short stream): undecided, general network


@dataclass(frozen=True)
class GateResult:
    """What the gate saw and chose."""

    spread_ratio: float | None  # median std ratio; None when the stream gave fewer than min_samples samples
    samples: int  # ratio samples taken
    choice: Choice  # network picked


def spread_ratio(chunks: Iterable[Events], width: int, height: int, cfg: GateConfig | None = None) -> tuple[float | None, int]:
    """Median spread ratio of the stream start and the number of samples; reads chunks (time-sorted
    event batches of any size) only until ``span_us`` after the first event. (None, n) when n <
    ``min_samples``."""
    cfg = cfg or GateConfig()
    if not (0 <= cfg.skip_us < cfg.span_us and cfg.step_us > 0 and cfg.threshold > 0):
        raise InputError(f"bad noise gate settings: {cfg}")
    slow = fast = None
    t_next = t_stop = 0
    ratios: list[float] = []

    def sample(t: int) -> None:
        s_fast = float(fast.log_estimate(t).std())
        s_slow = float(slow.log_estimate(t).std())
        # no spread in the fast filter (no events lately): nothing to compare, skip the sample
        if s_fast > 1e-9:
            ratios.append(s_slow / s_fast)

    for ev in chunks:
        if len(ev) == 0:
            continue
        if slow is None:
            t0 = int(ev.t[0])
            slow = HighPassFilter(width, height, cfg.slow_hz, 0.2, t0)
            fast = HighPassFilter(width, height, cfg.fast_hz, 0.2, t0)
            t_next, t_stop = t0 + cfg.skip_us, t0 + cfg.span_us
        start = 0
        # events with t <= a sample time count for that sample; it is taken once an event after it
        # is seen (the next chunk may hold more events at exactly that time)
        while t_next <= t_stop and start < len(ev):
            end = int(np.searchsorted(ev.t, t_next, side="right"))
            if end == len(ev):
                break
            part = ev[start:end]
            slow.update(part)
            fast.update(part)
            sample(t_next)
            start, t_next = end, t_next + cfg.step_us
        if t_next > t_stop:
            break
        slow.update(ev[start:])
        fast.update(ev[start:])
    if len(ratios) < cfg.min_samples:
        return None, len(ratios)
    return float(np.median(ratios)), len(ratios)


def choose(ratio: float | None, cfg: GateConfig | None = None) -> Choice:
    """Network for a spread ratio: ``clean`` below the threshold, else (or undecided) ``general``."""
    cfg = cfg or GateConfig()
    return "clean" if ratio is not None and ratio < cfg.threshold else "general"


def gate_stream(chunks: Iterable[Events], width: int, height: int, cfg: GateConfig | None = None) -> GateResult:
    """Spread ratio of the stream start and the network it picks."""
    r, n = spread_ratio(chunks, width, height, cfg)
    return GateResult(r, n, choose(r, cfg))


def gate_events(events: Events, width: int, height: int, cfg: GateConfig | None = None) -> GateResult:
    """:func:`gate_stream` of an in-memory stream."""
    return gate_stream([events], width, height, cfg)
