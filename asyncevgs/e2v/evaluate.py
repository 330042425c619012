"""Reconstructions at given times (for evaluation against GT frames) and their scores.

The GT of a simulated stream exists at chosen times t_k. Every method is run over the same stream and
asked for its image at exactly those times, through the loop ``e2v run`` uses (``stream.py``, the
schedule ``stream.time_steps``): the stream is cut at each t_k, and each interval is cut further into
equal-count windows of about ``events_per_window`` events (the recurrent network then sees windows
of the size it was trained on); the image after the last window before t_k is the output for t_k.
The high-pass filter is read out at t_k directly. :func:`reconstruct_as_run` is ``e2v run`` itself
(``run.stream_e2v``: the noise gate, the clean network's mirror ensemble and fusion) at those times.
Images are the reconstructors' values: unlike the written frames they are neither clipped nor
quantised (the scores fit each frame affinely to the GT).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from asyncevgs.e2v.balance import PolarityGains
from asyncevgs.e2v.gate import GateResult
from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.e2v.metrics import frame_scores
from asyncevgs.e2v.run import E2VRunConfig, stream_e2v
from asyncevgs.e2v.stream import (
    FilterReconstructor,
    NetworkReconstructor,
    Reconstructor,
    as_chunks,
    check_times,
    reconstruct_stream,
    scan,
    time_steps,
)
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events


def reconstruct_at(
    source: Events | Any, width: int, height: int, times: np.ndarray, recon: Reconstructor, events_per_window: int | None
) -> np.ndarray:
    """Images of ``recon`` at ``times`` [K] (us) over ``source`` (``Events`` or an open reader, see
    ``stream.as_chunks``): float32 [K, H, W]. ``events_per_window`` None: one window per interval."""
    times = check_times(times)
    chunks = as_chunks(source)
    sc = scan(chunks(), times)
    out = np.zeros((len(times), height, width), np.float32)
    for k, fr in enumerate(reconstruct_stream(time_steps(chunks(), times, sc.counts, events_per_window, sc.t_first), recon)):
        out[k] = fr.image
    return out


def reconstruct_learned(
    model: torch.nn.Module, events: Events, width: int, height: int, times: np.ndarray, events_per_window: int
) -> np.ndarray:
    """Network images at ``times`` [K] (us): float32 [K, H, W]. Events after times[-1] are unused;
    a time with no events since the last one repeats the previous image (mid-gray before any)."""
    if events_per_window <= 0:
        raise InputError(f"events_per_window must be positive, got {events_per_window}")
    recon = NetworkReconstructor(model, width, height, int(events.t[0]) if len(events) else 0)
    return reconstruct_at(events, width, height, times, recon, events_per_window)


def reconstruct_hpf(
    events: Events,
    width: int,
    height: int,
    times: np.ndarray,
    cutoff_hz: float,
    contrast: float,
    gains: PolarityGains | None = None,
) -> np.ndarray:
    """High-pass filter display images ``exp(L / 2.2)`` at ``times`` [K]: float32 [K, H, W]; ``gains``:
    per-pixel polarity weights (``balance.py``), None: +-1 (the classical filter)."""
    f = HighPassFilter(width, height, cutoff_hz, contrast, int(events.t[0]) if len(events) else 0, gains)
    return reconstruct_at(events, width, height, times, FilterReconstructor(f), None)


@dataclass
class AsRun:
    """What :func:`reconstruct_as_run` gives."""

    images: np.ndarray  # float32 [K, H, W] at the times
    unfused: np.ndarray | None  # float32 [K, H, W]: the clean network's images before fusion (None without fusion)
    network: str | None  # learned: the network used (general | clean)
    gate: GateResult | None  # the noise gate's verdict (None: not gated)
    meta: dict[str, Any]  # as frames.json (weights, ensemble, fusion, windows, ...)
    seconds: float  # wall time of the whole stage (gate, counting pass and reconstruction)
    windows: int  # windows fed


def reconstruct_as_run(
    source: Events | Any,
    width: int,
    height: int,
    times: np.ndarray,
    contrast: float | None = None,
    cfg: E2VRunConfig | None = None,
) -> AsRun:
    """``e2v run`` (``run.stream_e2v``, default: ``--method learned``) over ``source`` (``Events`` or an
    open reader) with its frames at ``times`` [K] (``cfg.times_us``; ``cfg.events_per_window`` default
    0.35 W H). ``contrast``: the scene's threshold (the fused filter's step; default 0.2)."""
    cfg = dataclasses.replace(cfg or E2VRunConfig(), times_us=tuple(check_times(times).tolist()))
    t = time.perf_counter()
    count = [0]

    def tick() -> None:
        count[0] += 1

    st = stream_e2v(as_chunks(source), width, height, cfg, contrast, on_window=tick)
    images = np.zeros((len(cfg.times_us), height, width), np.float32)
    unfused = None if st.meta["fusion"] is None else np.zeros_like(images)
    for k, fr in enumerate(st.frames):
        images[k] = fr.image
        if unfused is not None:
            unfused[k] = fr.unfused
    return AsRun(images, unfused, st.network, st.gate, st.meta, time.perf_counter() - t, count[0])


def score(out: np.ndarray, gt_linear: np.ndarray, skip: int = 0) -> dict[str, float]:
    """Mean SSIM / MSE (``metrics.frame_scores`` protocol) over frames ``skip:``; out, gt [K, H, W]."""
    s, m = frame_scores(torch.from_numpy(out[skip:].astype(np.float64)), torch.from_numpy(gt_linear[skip:].astype(np.float64)))
    return {"ssim": float(s.mean()), "mse": float(m.mean()), "frames": int(len(s))}
