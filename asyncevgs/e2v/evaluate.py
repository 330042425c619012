"""Reconstructions at given times (for evaluation against GT frames) and their scores.

The GT of a simulated stream exists at chosen times t_k. Every method is run over the same stream and
asked for its image at exactly those times: the stream is cut at each t_k, and each interval is cut
further into equal-count windows of about ``events_per_window`` events (the recurrent network then
sees windows of the size it was trained on); the image after the last window before t_k is the
output for t_k. The high-pass filter is read out at t_k directly.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.e2v.inputs import model_input_for
from asyncevgs.e2v.metrics import frame_scores
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events


def _check_times(times: np.ndarray) -> np.ndarray:
    times = np.asarray(times, dtype=np.int64)
    if times.ndim != 1 or len(times) == 0 or np.any(np.diff(times) <= 0):
        raise InputError("times must be a non-empty strictly increasing 1-D array of microseconds")
    return times


@torch.no_grad()
def reconstruct_learned(
    model: torch.nn.Module, events: Events, width: int, height: int, times: np.ndarray, events_per_window: int
) -> np.ndarray:
    """Network images at ``times`` [K] (us): float32 [K, H, W]. Events after times[-1] are unused;
    a time with no events since the last one repeats the previous image."""
    times = _check_times(times)
    if events_per_window <= 0:
        raise InputError(f"events_per_window must be positive, got {events_per_window}")
    model.eval()
    mk = model_input_for(model, width, height, int(events.t[0]) if len(events) else 0)
    out = np.zeros((len(times), height, width), np.float32)
    state = None
    img = np.full((height, width), 0.5, np.float32)
    cuts = np.searchsorted(events.t, times, side="right")  # events with t <= t_k belong to frame k
    start = 0
    for k, end in enumerate(cuts):
        n = int(end) - start
        if n > 0:
            m = max(1, math.ceil(n / events_per_window))
            edges = np.linspace(start, end, m + 1).round().astype(np.int64)
            for a, b in zip(edges[:-1], edges[1:]):
                if b > a:
                    t_end = int(times[k]) if b == end else int(events.t[int(b) - 1])
                    pred, state = model(mk(events[int(a) : int(b)], t_end), state)
                    img = pred[0, 0].numpy()
        out[k] = img
        start = int(end)
    return out


def reconstruct_hpf(events: Events, width: int, height: int, times: np.ndarray, cutoff_hz: float, contrast: float) -> np.ndarray:
    """High-pass filter display images ``exp(L / 2.2)`` at ``times`` [K]: float32 [K, H, W]."""
    times = _check_times(times)
    f = HighPassFilter(width, height, cutoff_hz, contrast, t_init=int(events.t[0]) if len(events) else 0)
    out = np.zeros((len(times), height, width), np.float32)
    cuts = np.searchsorted(events.t, times, side="right")
    start = 0
    for k, end in enumerate(cuts):
        f.update(events[start : int(end)])
        out[k] = f.display(int(times[k]))
        start = int(end)
    return out


def score(out: np.ndarray, gt_linear: np.ndarray, skip: int = 0) -> dict[str, float]:
    """Mean SSIM / MSE (``metrics.frame_scores`` protocol) over frames ``skip:``; out, gt [K, H, W]."""
    s, m = frame_scores(torch.from_numpy(out[skip:].astype(np.float64)), torch.from_numpy(gt_linear[skip:].astype(np.float64)))
    return {"ssim": float(s.mean()), "mse": float(m.mean()), "frames": int(len(s))}
