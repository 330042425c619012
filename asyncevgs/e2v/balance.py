"""Per-pixel polarity balance: undo the fixed-pattern mismatch of each pixel's ON and OFF thresholds.

A real event pixel fires ON events at its own threshold ``C+(p)`` and OFF events at ``C-(p)``; they
differ from pixel to pixel (bias mismatch; the simulator's ``sigma``, 0.05 log units on a 0.2
threshold in the realistic preset, draws them independently). A reconstruction that counts every
event as the same step ``+-c`` then drifts at each pixel by ``c (N+ - N-)`` where the true log
intensity went up and down by the same amount, and the drift is a pattern fixed to the sensor, not to
the scene. Under a moving camera it shows as blotches that stay put in every frame: SIFT finds
keypoints on them, and they match across frames with zero motion. On the simulator's desk and street
presets (realistic noise) not one blurred RGB frame matched such an E2V frame, and the event-frame
map was off by 25-29 % of the trajectory.

Model: over a long stream each pixel's log intensity ends near where it started compared with how much
it moved (a camera sweeping a scene), so ``N+ C+ ~= N- C-``. The gains
``g+ = sqrt((N- + k) / (N+ + k))`` and ``g- = 1 / g+`` (``k``: ``prior_events``, a pseudo-count that
keeps pixels with few events near 1; both clipped to ``[1 / max_gain, max_gain]``) weigh each ON
event by ``g+`` and each OFF event by ``g-``: the weighted counts of a pixel balance, and their sum
(``2 sqrt(N+ N-)`` up to the prior) stays what it was, so the network's input keeps its scale.
Counted in the pass over the stream that the stage makes anyway (``stream.scan``).

When it breaks: a pixel whose brightness changes for good (a light switched on, a short recording that
pans from a dark region to a bright one) has a real surplus of one polarity, which the gains then
spread over its events as a slow drift back (at most that pixel's net change, spread over the stream).
The prior damps it where few events fired. An ideal sensor (the simulator's clean preset) has no
mismatch to undo, and its pixels' real net changes are then all the imbalance there is: on a clean
0.3 s test scene the balance cost the clean network 0.009 SSIM. So ``auto`` (the default) balances
where the noise gate (``gate.py``) finds a noisy stream, the same test that picks the general network;
``e2v run --balance on | off`` decides instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numba
import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.events.base import Events


@dataclass
class BalanceConfig:
    """Options of the polarity balance (``e2v run``; see the module docstring)."""

    # weigh each pixel's ON and OFF events so that their counts over the stream balance; auto: where the
    # noise gate finds a noisy stream (the one that picks the general network), on / off: always / never
    mode: Literal["auto", "on", "off"] = "auto"
    prior_events: float = 20.0  # pseudo-count added to both polarities' counts (pixels with few events keep gains near 1)
    max_gain: float = 2.0  # gains clipped to [1 / max_gain, max_gain]

    def check(self) -> None:
        if self.mode not in ("auto", "on", "off"):
            raise InputError(f"balance: mode must be auto, on or off, got {self.mode!r}")
        if not (self.prior_events >= 0 and np.isfinite(self.prior_events)):
            raise InputError(f"balance: prior_events must be a finite number >= 0, got {self.prior_events}")
        if not (self.max_gain >= 1 and np.isfinite(self.max_gain)):
            raise InputError(f"balance: max_gain must be a finite number >= 1, got {self.max_gain}")


class PolarityGains(NamedTuple):
    """Per-pixel event weights, flat ``y * width + x``: ON events count ``on[p]``, OFF events ``-off[p]``."""

    on: np.ndarray  # float64 [H * W]
    off: np.ndarray  # float64 [H * W]


def count_polarities(events: Events, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """ON and OFF event counts per pixel of one batch: two int64 [H * W] (flat ``y * width + x``)."""
    n = int(width) * int(height)
    if len(events) == 0:
        return np.zeros(n, np.int64), np.zeros(n, np.int64)
    idx = events.y.astype(np.int64) * int(width) + events.x.astype(np.int64)
    if int(idx.max()) >= n or int(events.x.max()) >= width:
        raise InputError(f"events fall outside the {width}x{height} sensor")
    on = events.p > 0
    return np.bincount(idx[on], minlength=n), np.bincount(idx[~on], minlength=n)


def polarity_gains(n_on: np.ndarray, n_off: np.ndarray, cfg: BalanceConfig | None = None) -> PolarityGains:
    """Gains from per-pixel ON / OFF counts [P]: ``g+ = sqrt((N- + k) / (N+ + k))``, ``g- = 1 / g+``,
    clipped to ``[1 / max_gain, max_gain]``; a pixel without events (and ``k = 0``) gets 1."""
    cfg = cfg or BalanceConfig()
    cfg.check()
    a = np.asarray(n_on, np.float64) + cfg.prior_events
    b = np.asarray(n_off, np.float64) + cfg.prior_events
    if a.shape != b.shape or a.ndim != 1:
        raise InputError(f"polarity counts must be two equal 1-D arrays, got {a.shape} and {b.shape}")
    ratio = np.where((a > 0) & (b > 0), b / np.where(a > 0, a, 1.0), 1.0)
    g = np.clip(np.sqrt(ratio), 1.0 / cfg.max_gain, cfg.max_gain)
    return PolarityGains(g, 1.0 / g)


def signed_weights(p: np.ndarray, idx: np.ndarray, gains: PolarityGains | None) -> np.ndarray:
    """Each event's signed step as float64 [N] from its polarity ``p`` [N] and flat pixel index ``idx``
    [N] (``y * width + x``, which the caller has already): ``p`` itself without gains, else ``+g+`` /
    ``-g-`` of its pixel. The numpy reference of :func:`signed_weight`, which the compiled kernels (voxel
    grid, high-pass filter) use; tests compare the two."""
    if gains is None:
        return p.astype(np.float64)
    return np.where(p > 0, gains.on[idx], -gains.off[idx])


@numba.njit(inline="always", cache=True)
def signed_weight(p, pix, on, off):  # pragma: no cover - compiled
    """:func:`signed_weights` of one event, for compiled kernels: polarity ``p`` at flat pixel ``pix``;
    ``on`` / ``off`` the gains' arrays, or None for ``p`` itself (numba compiles the cases apart)."""
    if on is None:
        return float(p)
    return on[pix] if p > 0 else -off[pix]


def gain_arrays(gains: PolarityGains | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The ``on`` / ``off`` arguments of :func:`signed_weight` (None, None without gains)."""
    return (None, None) if gains is None else (gains.on, gains.off)


def summary(gains: PolarityGains | None, cfg: BalanceConfig) -> dict | None:
    """frames.json's record of the balance: the options and the ON gains' 5 / 50 / 95th percentiles."""
    if gains is None:
        return None
    p5, p50, p95 = (round(float(v), 4) for v in np.percentile(gains.on, [5, 50, 95]))
    return {"prior_events": cfg.prior_events, "max_gain": cfg.max_gain, "gain_on_p5_p50_p95": [p5, p50, p95]}
