"""Signed per-pixel event counts between consecutive event-view times (L_evs's sum E(t_s, t_e)).

The raw stream is read once, in time order and in chunks (bounded memory: one chunk of events),
and the counts of every window ``[times[k], times[k+1])`` are accumulated into an int16 array
[P, H, W] on disk (``numpy.lib.format`` memmap), so training reads a pair's counts without decoding
the stream again and without holding them all in memory. Counts are ON minus OFF events
(CONVENTIONS: p = +1 ON) and saturate at the int16 range (a pixel would need 32,767 events).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from asyncevgs.errors import InputError

_I16 = np.iinfo(np.int16)


def count_image(x: np.ndarray, y: np.ndarray, p: np.ndarray, width: int, height: int) -> np.ndarray:
    """ON minus OFF counts [H, W] (int64) of events x, y, p [N] (pure numpy reference)."""
    out = np.bincount(y.astype(np.int64) * width + x.astype(np.int64), weights=p.astype(np.float64), minlength=width * height)
    return np.rint(out).astype(np.int64).reshape(height, width)


def build_event_counts(
    event_path: str | Path, times_us: Sequence[int], width: int, height: int, out: str | Path, chunk_events: int = 2_000_000
) -> Path:
    """Write the counts of every window between consecutive ``times_us`` (strictly increasing,
    event clock) to ``out`` (.npy, int16 [P, H, W], P = len(times) - 1), atomically; returns ``out``.
    The sensor size (width, height) is the caller's (events.size.resolve_sensor_size)."""
    from asyncevgs.events.open import open_events

    t = np.asarray(times_us, np.int64)
    if t.ndim != 1 or len(t) < 2:
        raise InputError(f"event counts need at least 2 event-view times, got {t.size}")
    if np.any(np.diff(t) <= 0):
        raise InputError("event-view times must be strictly increasing")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    P, HW = len(t) - 1, width * height
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".npy", dir=out.parent)
    os.close(fd)
    try:
        arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.int16, shape=(P, height, width))
        acc = arr.reshape(P, HW)
        with open_events(event_path, width, height) as reader:
            for ev in reader.chunks(n=chunk_events, t0=int(t[0]), t1=int(t[-1])):
                if len(ev) == 0:
                    continue
                # events are in time order: each window is one contiguous run of the chunk, added one
                # window at a time (memory: one H x W image, however many windows a sparse chunk spans)
                et, lin, pol = ev.t, ev.y.astype(np.int64) * width + ev.x.astype(np.int64), ev.p.astype(np.float64)
                if np.any(np.diff(et) < 0):  # a file not quite in time order: sort the chunk
                    o = np.argsort(et, kind="stable")
                    et, lin, pol = et[o], lin[o], pol[o]
                bounds = np.searchsorted(et, t, side="left")
                for k in np.flatnonzero(np.diff(bounds) > 0):
                    a, b = bounds[k], bounds[k + 1]
                    add = np.rint(np.bincount(lin[a:b], weights=pol[a:b], minlength=HW)).astype(np.int64)
                    acc[k] = np.clip(acc[k].astype(np.int64) + add, _I16.min, _I16.max)
        arr.flush()
        del arr, acc
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


class EventCounts:
    """Read side of :func:`build_event_counts`: ``counts(k)`` is the window [times[k], times[k+1])."""

    def __init__(self, path: str | Path, times_us: Sequence[int]):
        self.path = Path(path)
        self.times = np.asarray(times_us, np.int64)
        try:
            self._arr = np.load(self.path, mmap_mode="r")
        except (OSError, ValueError) as e:
            raise InputError(f"unreadable event-count cache ({e})", self.path) from None
        if self._arr.ndim != 3 or self._arr.shape[0] != len(self.times) - 1:
            raise InputError(f"event-count cache holds {self._arr.shape} but {len(self.times)} times were given", self.path)

    def __len__(self) -> int:
        return self._arr.shape[0]

    def counts(self, k: int) -> np.ndarray:
        """Signed counts [H, W] (int16) of window k."""
        if not 0 <= k < len(self):
            raise IndexError(f"event-count window {k} out of range 0..{len(self) - 1}")
        return np.asarray(self._arr[k])
