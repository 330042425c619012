"""The classical baseline: per-pixel high-pass filter of Scheerlinck, Barnes & Mahony (ACCV 2018).

Without frames the complementary filter reduces to a high-pass filter on integrated events: the log
intensity estimate L of each pixel obeys dL/dt = c * sum_i p_i delta(t - t_i) - alpha * L, so between
events it decays by exp(-alpha dt) and each event adds c * p. ``alpha`` (rad/s, ``2 pi f_cutoff``) trades
noise and ghosting (low alpha: drift, smear) against loss of static texture (high alpha). alpha = 0 is
direct integration ("raw integration" baseline). The estimate is relative log intensity (0 = gray);
``display`` turns it into display values ``exp(L / 2.2)`` (gamma 1/2.2 of the relative intensity).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from asyncevgs.e2v.balance import PolarityGains, gain_arrays, signed_weight
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events


@numba.njit(cache=True, nogil=True)
def _hpf_kernel(L, t_last, x, y, t, p, on, off, width, alpha, c):  # pragma: no cover - compiled
    """Apply events (x, y, t, p as stored) in order; L [P] float64 log estimate at t_last [P] (us), both
    updated in place. Each event adds ``c p``, or ``c on`` / ``-c off`` of its pixel where gains are given
    (``balance.signed_weight``). Pixel index, time and weight are computed here, not as arrays per filter."""
    for k in range(t.shape[0]):
        i = int(y[k]) * width + int(x[k])
        tk = float(t[k])
        if alpha > 0.0:
            L[i] *= math.exp(-alpha * (tk - t_last[i]) * 1e-6)
        L[i] += c * signed_weight(p[k], i, on, off)
        t_last[i] = tk


def hpf_reference(events: Events, width: int, height: int, alpha: float, c: float, t_out: int, t_init: int = 0) -> np.ndarray:
    """Pure-python reference of :class:`HighPassFilter` (for tests on tiny inputs): L at ``t_out``, [H, W]."""
    L = np.zeros(width * height)
    tl = np.full(width * height, float(t_init))
    for x, y, t, p in zip(events.x.tolist(), events.y.tolist(), events.t.tolist(), events.p.tolist()):
        i = y * width + x
        L[i] = L[i] * math.exp(-alpha * (t - tl[i]) * 1e-6) + c * p
        tl[i] = t
    L = L * np.exp(-alpha * (t_out - tl) * 1e-6)
    return L.reshape(height, width)


class HighPassFilter:
    """Streaming per-pixel high-pass filter over events (bounded memory: two [H, W] arrays).

    >>> f = HighPassFilter(320, 180, cutoff_hz=5.0, contrast=0.2)
    >>> f.update(events); img = f.display(t_us)   # [H, W] float32

    ``gains``: per-pixel polarity weights (``balance.py``): an event adds ``contrast * g`` instead of
    ``contrast * p``.
    """

    def __init__(
        self,
        width: int,
        height: int,
        cutoff_hz: float = 5.0,
        contrast: float = 0.2,
        t_init: int = 0,
        gains: PolarityGains | None = None,
    ):
        if cutoff_hz < 0 or not math.isfinite(cutoff_hz):
            raise InputError(f"hpf cutoff must be a finite number >= 0 Hz, got {cutoff_hz}")
        if not contrast > 0:
            raise InputError(f"hpf contrast must be > 0, got {contrast}")
        self.width, self.height = int(width), int(height)
        self.alpha = 2.0 * math.pi * float(cutoff_hz)  # rad/s
        self.contrast = float(contrast)
        self.L = np.zeros(self.width * self.height, np.float64)
        self.t_last = np.full(self.width * self.height, float(t_init), np.float64)
        self.gains = gains

    def update(self, events: Events) -> None:
        """Feed events (sorted, inside the sensor)."""
        if len(events) == 0:
            return
        if int(events.x.max()) >= self.width or int(events.y.max()) >= self.height:
            raise InputError(f"events fall outside the {self.width}x{self.height} sensor")
        on, off = gain_arrays(self.gains)
        _hpf_kernel(self.L, self.t_last, events.x, events.y, events.t, events.p, on, off, self.width, self.alpha, self.contrast)

    def log_estimate(self, t_us: int) -> np.ndarray:
        """Relative log intensity at ``t_us`` (after the last event fed), float32 [H, W]."""
        L = self.L
        if self.alpha > 0:
            L = L * np.exp(-self.alpha * np.maximum(t_us - self.t_last, 0.0) * 1e-6)
        return L.reshape(self.height, self.width).astype(np.float32)

    def display(self, t_us: int) -> np.ndarray:
        """Display-space estimate ``exp(L / 2.2)`` at ``t_us``, float32 [H, W] (positive, unnormalised)."""
        return np.exp(np.clip(self.log_estimate(t_us), -20, 20) / 2.2).astype(np.float32)
