"""The E2VID event representation (voxel grid), event windows and the choice of frame times.

Voxel grid (Rebecq et al. 2019, ``events_to_voxel_grid``): B temporal bins; an event at time t in a
window whose first and last events are at t0 and tN lands at t' = (B-1)(t-t0)/(tN-t0) and is split
bilinearly between bins floor(t') and floor(t')+1 with its polarity (+1/-1) as weight. The grid is then
normalised to zero mean, unit std over its non-zero voxels only (zeros stay zero).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
import torch

from asyncevgs.e2v.balance import PolarityGains, gain_arrays, signed_weight
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events, rechunk_by_count, rechunk_by_time

DEFAULT_BINS = 5  # E2VID / FireNet checkpoints are trained with 5 bins
DEFAULT_EVENTS_PER_PIXEL = 0.35  # window size N = 0.35 * W * H events (paper / E2VID default)


def events_to_voxel(
    events: Events, num_bins: int, width: int, height: int, normalize: bool = True, gains: PolarityGains | None = None
) -> np.ndarray:
    """E2VID voxel grid of one window of events.

    events: sorted by t, coordinates inside the ``width`` x ``height`` sensor. ``gains``: per-pixel
    polarity weights (``balance.py``) in place of +-1.
    Returns float32 [num_bins, height, width]; all zeros for an empty window.
    """
    if num_bins < 1:
        raise InputError(f"num_bins must be >= 1, got {num_bins}")
    size = num_bins * height * width
    if len(events) == 0:
        return np.zeros((num_bins, height, width), np.float32)
    if int(events.x.max()) >= width or int(events.y.max()) >= height:
        raise InputError(
            f"events fall outside the {width}x{height} sensor (max x {int(events.x.max())}, max y {int(events.y.max())})"
        )
    on, off = gain_arrays(gains)
    left, right = np.zeros(size, np.float64), np.zeros(size, np.float64)
    _voxel_kernel(events.x, events.y, events.t, events.p, on, off, num_bins, width, height, left, right)
    grid = left + right  # the two bilinear halves summed apart, as E2VID's two index_add_ calls
    if not normalize:
        return grid.reshape(num_bins, height, width).astype(np.float32)
    out = np.empty(size, np.float32)
    _normalize_kernel(grid, out)
    return out.reshape(num_bins, height, width)


@numba.njit(cache=True, nogil=True)
def _voxel_kernel(x, y, t, p, on, off, num_bins, width, height, left, right):  # pragma: no cover - compiled
    """Each event's bilinear split between bins floor(t') and floor(t') + 1 (module docstring), added in
    stream order to ``left`` / ``right`` [num_bins H W] float64; weights +-1, or ``on`` / ``-off`` of the
    pixel where gains are given (``balance.signed_weight``; ``on`` None without)."""
    n = t.shape[0]
    t0 = float(t[0])
    span = float(t[n - 1]) - t0
    if span <= 0.0:  # E2VID divides by (tN - t0) and uses 1 when it is 0 (all events at one instant -> bin 0)
        span = 1.0
    hw = height * width
    for k in range(n):
        ts = (num_bins - 1) * (float(t[k]) - t0) / span
        ti = int(math.floor(ts))
        dt = ts - ti
        pix = int(y[k]) * width + int(x[k])
        w = signed_weight(p[k], pix, on, off)
        if ti < num_bins:
            left[ti * hw + pix] += w * (1.0 - dt)
        if ti + 1 < num_bins:
            right[(ti + 1) * hw + pix] += w * dt


@numba.njit(cache=True, nogil=True)
def _normalize_kernel(grid, out):  # pragma: no cover - compiled
    """:func:`normalize_voxel` of a flat float64 grid into float32 ``out``."""
    k = 0
    total = 0.0
    sq = 0.0
    for v in grid:
        if v != 0.0:
            k += 1
            total += v
            sq += v * v
    if k == 0:
        out[:] = 0.0
        return
    mean = total / k
    std = math.sqrt(max(sq / k - mean * mean, 0.0))
    if std <= 0.0:  # every non-zero voxel equal: centre them only
        std = 1.0
    for i in range(grid.shape[0]):
        out[i] = (grid[i] - mean) / std if grid[i] != 0.0 else 0.0


def normalize_voxel(grid: np.ndarray) -> np.ndarray:
    """Zero mean, unit std over the non-zero voxels only (E2VID); zeros stay zero. Any shape. The numpy
    reference of the compiled ``_normalize_kernel`` that :func:`events_to_voxel` runs."""
    nz = grid != 0
    k = int(nz.sum())
    if k == 0:
        return grid
    mean = grid.sum() / k
    var = (grid**2).sum() / k - mean**2
    std = float(np.sqrt(max(var, 0.0)))
    if std <= 0:  # every non-zero voxel equal: centre them only
        return np.where(nz, grid - mean, 0.0)
    return np.where(nz, (grid - mean) / std, 0.0)


def voxel_tensor(events: Events, num_bins: int, width: int, height: int) -> torch.Tensor:
    """Normalised voxel grid as a float32 tensor [1, num_bins, height, width] (a batch of one)."""
    return torch.from_numpy(events_to_voxel(events, num_bins, width, height))[None]


@dataclass
class WindowSpec:
    """How the stream is cut into consecutive windows: by event count or by duration."""

    mode: Literal["count", "duration"] = "count"  # count: N events per window; duration: fixed us
    events_per_window: int | None = None  # count mode; None -> 0.35 * W * H
    window_us: int | None = None  # duration mode: window length in microseconds

    def resolved_count(self, width: int, height: int) -> int:
        """Events per window in count mode."""
        if self.events_per_window is not None:
            if self.events_per_window <= 0:
                raise InputError(f"events_per_window must be positive, got {self.events_per_window}")
            return int(self.events_per_window)
        return max(1, int(round(DEFAULT_EVENTS_PER_PIXEL * width * height)))


def iter_windows(
    chunks: Iterator[Events], spec: WindowSpec, width: int, height: int, t_start: int | None = None
) -> Iterator[tuple[Events, int, int]]:
    """Cut an event stream (an iterator of sorted batches, any size) into consecutive windows.

    Yields (events, t0_us, t1_us) with the window covering [t0, t1); in count mode t1 is one past the
    window's last event and the next window starts there; in duration mode windows are aligned at
    ``t_start`` (default: the first event) and empty windows are yielded too. Memory: one window.
    """
    if spec.mode == "count":
        t0 = t_start
        for win in rechunk_by_count(chunks, spec.resolved_count(width, height)):
            t0 = int(win.t[0]) if t0 is None else t0
            t1 = int(win.t[-1]) + 1
            yield win, t0, t1
            t0 = t1
    elif spec.mode == "duration":
        if spec.window_us is None or spec.window_us <= 0:
            raise InputError(f"duration windows need a positive window_us, got {spec.window_us}")
        dt = int(spec.window_us)
        start = t_start
        for win in rechunk_by_time(chunks, dt, t_start):
            start = int(win.t[0]) if start is None else start  # the first window opens at the first event
            yield win, start, start + dt
            start += dt
    else:
        raise InputError(f"unknown window mode {spec.mode!r} (count | duration)")


def frame_schedule(n_windows: int, num_frames: int | None) -> np.ndarray:
    """Indices of the windows whose reconstructions are written, as evenly spread as possible.

    ``num_frames`` None -> every window. The last window is always included so that the written frames
    cover the stream; the recurrent model still sees every window (its state needs them).
    Returns int64 [min(num_frames, n_windows)], strictly increasing.
    """
    if n_windows <= 0:
        return np.zeros(0, np.int64)
    if num_frames is None or num_frames >= n_windows:
        return np.arange(n_windows, dtype=np.int64)
    if num_frames <= 0:
        raise InputError(f"num_frames must be positive, got {num_frames}")
    # frame k at the end of the k-th of num_frames equal parts: indices round((k+1) n / m) - 1
    idx = np.round((np.arange(1, num_frames + 1) * n_windows) / num_frames).astype(np.int64) - 1
    return np.unique(np.clip(idx, 0, n_windows - 1))


def count_for_num_frames(total_events: int, num_frames: int, width: int, height: int, min_windows_per_frame: int = 1) -> int:
    """Events per window so that about ``num_frames`` frames cover ``total_events`` with at least
    ``min_windows_per_frame`` windows each, capped at the 0.35 W H default (smaller windows are fine,
    larger ones smear). Used when the user asks for a frame count but not a window size."""
    default = max(1, int(round(DEFAULT_EVENTS_PER_PIXEL * width * height)))
    if num_frames <= 0 or total_events <= 0:
        return default
    per = total_events // (num_frames * max(1, min_windows_per_frame))
    return int(max(1, min(default, per)))
