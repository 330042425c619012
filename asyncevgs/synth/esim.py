"""ESIM / v2e-style event camera model: linear intensity samples in, sorted events out.

Per pixel the model keeps the (optionally low-pass filtered) log intensity ``L = log(I + eps)`` of the
last sample and a reference level ``ref`` (the log level at the pixel's last event). Between two samples
``L`` is taken as linear in time; every time ``L - ref`` reaches the pixel's ON threshold ``C+`` (or
``-C-``) an event fires at the linearly interpolated crossing time and ``ref`` moves by one threshold.
So the signed event count times C reproduces the log-intensity change up to less than one threshold
(exactly, in the clean preset, between the times of two samples).

Non-idealities (all off in :meth:`EsimConfig.clean`):

- per-pixel thresholds ``C+``, ``C-`` ~ N(C, sigma), clipped at ``min_threshold`` (fixed for the sensor);
- refractory period: a crossing within ``refractory_us`` of the pixel's last emitted event is dropped,
  but the reference still moves (as in ESIM), so the pixel does not fire a burst afterwards;
- photoreceptor low-pass: first-order IIR on ``L`` whose cutoff scales with intensity
  (``cutoff_hz * (I + 0.1) / 1.1``: dark pixels are slower, as in v2e);
- leak: the reference drifts down by ``leak_rate_hz * C+`` per second, so a static pixel fires ON events
  at about ``leak_rate_hz`` (exact crossing times: the drift is linear, so it only changes the slope);
- shot noise: Poisson events of random polarity at ``shot_noise_rate_hz`` per pixel (mean over
  intensity; rate ``(1 - 0.75 I) / 0.625`` times that, more in the dark, as in v2e); each resets the
  pixel's reference to its current level (its partial progress towards the next event is lost).

The kernel is numba-compiled and serial (the CPU machines have 2 shared cores); it is a small share of
the cost next to rendering the sub-frames. Sampling is the caller's job: keep the log change between
samples below a fraction of C (:meth:`EventSimulator.max_log_change` measures it) so that linear
interpolation of crossing times is honest. :meth:`EventSimulator.step_with_samples` takes extra samples
of single pixels inside a step (asyncevgs.synth.refine bisects only the pixels that change too much).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numba
import numpy as np

from asyncevgs.errors import InputError, check_shape
from asyncevgs.events.base import Events

__all__ = ["EsimConfig", "EventSimulator", "simulate_events", "esim_reference"]


@dataclass(frozen=True)
class EsimConfig:
    """Event-camera model parameters. Log units are natural log of linear intensity in [0, 1]."""

    C: float = 0.2  # mean contrast threshold (log units), ON and OFF
    sigma: float = 0.03  # per-pixel std of the thresholds (fixed pattern), log units
    min_threshold: float = 0.01  # thresholds are clipped below at this (log units)
    refractory_us: int = 0  # dead time after an emitted event, microseconds (0 = none)
    eps: float = 1e-3  # offset of the log: L = log(I + eps), keeps black pixels finite
    shot_noise_rate_hz: float = 0.0  # spurious events per pixel per second (both polarities together)
    leak_rate_hz: float = 0.0  # ON events per pixel per second from reference leakage
    cutoff_hz: float = 0.0  # photoreceptor low-pass 3 dB cutoff at full intensity, Hz (0 = off)
    random_initial_reference: bool = False  # start each pixel's reference at a random level below L (desynchronises leak)

    def __post_init__(self) -> None:
        if not self.C > 0 or not self.min_threshold > 0:
            raise InputError(f"EsimConfig: C ({self.C}) and min_threshold ({self.min_threshold}) must be > 0")
        for name in ("sigma", "refractory_us", "shot_noise_rate_hz", "leak_rate_hz", "cutoff_hz"):
            if getattr(self, name) < 0:
                raise InputError(f"EsimConfig: {name} must be >= 0, got {getattr(self, name)}")
        if not self.eps > 0:
            raise InputError(f"EsimConfig: eps must be > 0, got {self.eps}")

    @staticmethod
    def clean(C: float = 0.2) -> EsimConfig:
        """Ideal sensor: one threshold ``C`` for every pixel, no refractory period, no noise."""
        return EsimConfig(C=C, sigma=0.0, refractory_us=0)

    @staticmethod
    def realistic(C: float = 0.2) -> EsimConfig:
        """A real sensor in indoor light: sigma 0.05, 100 us refractory, shot noise 5 Hz, leak 0.1 Hz and a
        200 Hz photoreceptor cutoff (v2e's "noisy" 30 Hz models dim light and lags a fast sweep by ~10 ms;
        see :meth:`v2e_noisy`)."""
        return EsimConfig(
            C=C,
            sigma=0.05,
            refractory_us=100,
            shot_noise_rate_hz=5.0,
            leak_rate_hz=0.1,
            cutoff_hz=200.0,
            random_initial_reference=True,
        )

    @staticmethod
    def v2e_noisy(C: float = 0.2) -> EsimConfig:
        """v2e's "noisy" preset as SPEC lists it: sigma 0.05, 30 Hz cutoff, leak 0.1 Hz, shot 5 Hz."""
        return EsimConfig.realistic(C).with_(cutoff_hz=30.0)

    def with_(self, **kw: object) -> EsimConfig:
        """A copy with some fields changed."""
        return replace(self, **kw)  # type: ignore[arg-type]


@numba.njit(cache=True, nogil=True)
def _esim_kernel(
    lp: np.ndarray,  # [P] float64 (filtered) log level at t0
    L1: np.ndarray,  # [P] float64 unfiltered log level of the sample at t1
    a1: np.ndarray,  # [P] float64 low-pass step weight of the sample at t1 (see _lowpass_alpha; unused if cutoff off)
    start: np.ndarray,  # [P + 1] int64: pixel i's extra samples inside (t0, t1) are sub_*[start[i]:start[i + 1]]
    sub_t: np.ndarray,  # [M] float64 times (us), increasing within a pixel
    sub_L: np.ndarray,  # [M] float64 unfiltered log levels
    sub_a: np.ndarray,  # [M] float64 low-pass step weights
    ref: np.ndarray,  # [P] float64 reference level at t0, updated in place to its value at t1
    last_t: np.ndarray,  # [P] float64 time of last emitted event (us), updated in place
    c_on: np.ndarray,  # [P] float64
    c_off: np.ndarray,  # [P] float64
    leak_per_us: np.ndarray,  # [P] float64 reference drift (log units per us, >= 0)
    t0: float,
    t1: float,
    refractory: float,
    lowpass: bool,  # photoreceptor low-pass on
    lp_out: np.ndarray,  # [P] float64 (filtered) log level at t1, written
    out_idx: np.ndarray,  # [cap] int64 pixel index
    out_t: np.ndarray,  # [cap] float64 time (us)
    out_p: np.ndarray,  # [cap] int8
) -> int:
    """Emit the crossings of every pixel in (t0, t1]; returns the count (> capacity: nothing is valid).

    Each pixel walks its own samples (its extra ones, then the common one at t1); between two samples its
    log level is linear in time, so per-pixel sample times cost nothing extra here. Events come out
    pixel-major, in time order within a pixel."""
    cap = out_idx.shape[0]
    n = 0
    for i in range(lp.shape[0]):
        la = lp[i]
        ta = t0
        r = ref[i]
        con = c_on[i]
        coff = c_off[i]
        lt = last_t[i]
        for j in range(start[i], start[i + 1] + 1):
            last = j == start[i + 1]
            tb = t1 if last else sub_t[j]
            lb = L1[i] if last else sub_L[j]
            if lowpass:  # first-order IIR, exact for a piecewise-constant input over dt (weights empty if off)
                alpha = a1[i] if last else sub_a[j]
                lb = la + alpha * (lb - la)
            dt = tb - ta
            leak = leak_per_us[i] * dt
            # D(tau) = la + a tau - r, tau in [0, 1]; the leak lowers the reference linearly, i.e. adds slope.
            a = lb - la + leak
            tau = 0.0
            while True:
                d = la + a * tau - r
                if d >= con:
                    pol = 1
                elif d <= -coff:
                    pol = -1
                else:
                    if a > 0.0:
                        tc = (r + con - la) / a
                        pol = 1
                    elif a < 0.0:
                        tc = (r - coff - la) / a
                        pol = -1
                    else:
                        break
                    if tc > 1.0:
                        break
                    tau = max(tc, tau)
                if pol > 0:
                    r += con
                else:
                    r -= coff
                te = ta + tau * dt
                if te - lt >= refractory:
                    lt = te
                    if n < cap:
                        out_idx[n] = i
                        out_t[n] = te
                        out_p[n] = pol
                    n += 1
            r -= leak
            la = lb
            ta = tb
        lp_out[i] = la
        ref[i] = r
        last_t[i] = lt
    return n


@numba.njit(cache=True, nogil=True)
def _lowpass_alpha(intensity: np.ndarray, dt_us: np.ndarray, cutoff_hz: float, out: np.ndarray) -> None:
    """Step weights of the photoreceptor low-pass: ``1 - exp(-2 pi fc dt)``, cutoff ``fc`` scaling with
    intensity (dark pixels are slower, as in v2e). A separate plain loop: it vectorises, the kernel does not."""
    for i in range(intensity.shape[0]):
        fc = cutoff_hz * (intensity[i] + 0.1) / 1.1
        out[i] = 1.0 - np.exp(-2.0 * np.pi * fc * (dt_us[i] * 1e-6))


_NO_INT = np.zeros(0, np.int64)  # "no extra samples": pixel indices, times
_NO_F = np.zeros(0, np.float64)  # and intensities / weights


class EventSimulator:
    """Streaming event camera of ``width`` x ``height`` pixels.

    >>> sim = EventSimulator(320, 180, EsimConfig.clean(), seed=0)
    >>> sim.step(frame0, 0)          # initialises, returns no events
    >>> ev = sim.step(frame1, 500)   # events in (0, 500] us, sorted by t
    """

    def __init__(self, width: int, height: int, config: EsimConfig, seed: int):
        if width <= 0 or height <= 0 or width > 65535 or height > 65535:
            raise InputError(f"EventSimulator: bad sensor size {width}x{height}")
        self.width = int(width)
        self.height = int(height)
        self.config = config
        self.rng = np.random.default_rng(seed)
        n = self.width * self.height
        c = config
        self.c_on = np.maximum(c.C + c.sigma * self.rng.standard_normal(n), c.min_threshold)
        self.c_off = np.maximum(c.C + c.sigma * self.rng.standard_normal(n), c.min_threshold)
        self.leak_per_us = (c.leak_rate_hz * 1e-6) * self.c_on
        self.t_us: int | None = None
        self._lp: np.ndarray | None = None  # filtered log intensity at t_us, [P] float64
        self._ref: np.ndarray | None = None
        self._last_raw: np.ndarray | None = None  # unfiltered log intensity of the last sample
        self._last_t = np.full(n, -np.inf)
        self._cap = 4 * n
        self._buf_idx = np.empty(self._cap, np.int64)
        self._buf_t = np.empty(self._cap, np.float64)
        self._buf_p = np.empty(self._cap, np.int8)
        self.n_events = 0  # emitted so far
        self._no_start = np.zeros(n + 1, np.int64)  # CSR offsets of "no extra samples"

    def log_intensity(self, intensity: np.ndarray) -> np.ndarray:
        """``log(I + eps)`` as float64 [P] (I clipped to [0, 1])."""
        return np.log(np.clip(intensity.astype(np.float64, copy=False).ravel(), 0.0, 1.0) + self.config.eps)

    def max_log_change(self, intensity: np.ndarray) -> float:
        """Largest |change of log intensity| over pixels from the last sample to ``intensity`` (unfiltered).

        A renderer uses it to refine its sampling until this stays below a fraction of C."""
        if self._last_raw is None:
            return 0.0
        return float(np.abs(self.log_intensity(intensity) - self._last_raw).max())

    def step(self, intensity: np.ndarray, t_us: int) -> Events:
        """Advance to time ``t_us`` with the sensor seeing ``intensity`` [H, W] (linear, [0, 1]).

        Returns the events in (previous t_us, t_us], sorted by t (int64 us, rounded from the
        interpolated crossing time). The first call only sets the state and returns no events."""
        return self.step_with_samples(intensity, t_us, _NO_INT, _NO_INT, _NO_F)

    def step_with_samples(
        self, intensity: np.ndarray, t_us: int, pix: np.ndarray, pix_t_us: np.ndarray, pix_intensity: np.ndarray
    ) -> Events:
        """:meth:`step`, with extra samples of some pixels inside the interval (adaptive refinement).

        ``pix`` [M] flat pixel indices (``y * width + x``), ``pix_t_us`` [M] int times strictly inside
        (previous t_us, ``t_us``), ``pix_intensity`` [M] linear intensity; any order, but at most one sample
        per pixel and time. Each pixel's log level is then linear between its own samples, and leak,
        low-pass and refractory period follow its own sample times. Stepping every pixel through extra
        samples at a time t gives the same events and state as a :meth:`step` to t in between (shot noise
        aside: it is drawn once per call over the whole interval). Events are sorted by t as in :meth:`step`."""
        check_shape("intensity", intensity, (self.height, self.width))
        t_us = int(t_us)
        if not np.all(np.isfinite(intensity)):
            raise InputError("EventSimulator.step: intensity has NaN or inf")
        inten = np.clip(np.asarray(intensity, dtype=np.float64).ravel(), 0.0, 1.0)
        L = np.log(inten + self.config.eps)
        c = self.config
        if self._lp is None:
            if len(pix):
                raise InputError("EventSimulator.step_with_samples: the first call has no interval for extra samples")
            self.t_us = t_us
            self._lp = L.copy()
            self._last_raw = L
            self._ref = L.copy()
            if c.random_initial_reference:
                self._ref -= self.rng.uniform(0.0, 1.0, L.shape) * self.c_on
            return Events.empty()
        assert self.t_us is not None
        if t_us < self.t_us:
            raise InputError(f"EventSimulator.step: time goes backwards ({self.t_us} us -> {t_us} us)")
        start, sub_t, sub_L, sub_I = self._sort_samples(pix, pix_t_us, pix_intensity, t_us)
        self._last_raw = L
        if t_us == self.t_us:
            # No time passes: the sensor jumps to the new level at the next step. Nothing fires.
            return Events.empty()
        ref_backup, last_backup = self._ref.copy(), self._last_t.copy()
        L1 = np.empty_like(L)  # filtered log level at t_us
        a1, sub_a = self._lowpass_weights(inten, start, sub_t, sub_I, float(t_us))
        while True:
            n = _esim_kernel(
                self._lp, L, a1, start, sub_t, sub_L, sub_a, self._ref, self._last_t, self.c_on, self.c_off,
                self.leak_per_us, float(self.t_us), float(t_us), float(c.refractory_us), c.cutoff_hz > 0, L1,
                self._buf_idx, self._buf_t, self._buf_p,
            )  # fmt: skip
            if n <= self._cap:
                break
            # Rare: more crossings than buffer; restore the state and rerun with room for all of them.
            self._ref[:], self._last_t[:] = ref_backup, last_backup
            self._cap = int(n * 1.5)
            self._buf_idx = np.empty(self._cap, np.int64)
            self._buf_t = np.empty(self._cap, np.float64)
            self._buf_p = np.empty(self._cap, np.int8)
        idx, tf, p = self._buf_idx[:n].copy(), self._buf_t[:n].copy(), self._buf_p[:n].copy()
        if c.shot_noise_rate_hz > 0:
            idx, tf, p = self._add_shot_noise(idx, tf, p, inten, L1, self.t_us, t_us)
        order = np.argsort(tf, kind="stable")
        t_int = np.clip(np.rint(tf[order]).astype(np.int64), self.t_us, t_us)
        idx = idx[order]
        ev = Events((idx % self.width).astype(np.uint16), (idx // self.width).astype(np.uint16), t_int, p[order])
        self._lp = L1
        self.t_us = t_us
        self.n_events += len(ev)
        return ev

    def _lowpass_weights(
        self, inten: np.ndarray, start: np.ndarray, sub_t: np.ndarray, sub_I: np.ndarray, t1: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Low-pass step weights of the final samples [P] and of the extra ones [M] (each over its own dt)."""
        if not self.config.cutoff_hz > 0:
            return _NO_F, _NO_F
        t0 = float(self.t_us)
        dt1 = np.full(inten.shape[0], t1 - t0)
        dt_sub = np.empty(len(sub_t))
        if len(sub_t):
            has = start[1:] > start[:-1]  # pixels with extra samples: their last step starts at their last sample
            dt1[has] = t1 - sub_t[start[1:][has] - 1]
            dt_sub[1:] = sub_t[1:] - sub_t[:-1]
            first = start[:-1][has]
            dt_sub[first] = sub_t[first] - t0
        a1, sub_a = np.empty(inten.shape[0]), np.empty(len(sub_t))
        _lowpass_alpha(inten, dt1, float(self.config.cutoff_hz), a1)
        _lowpass_alpha(sub_I, dt_sub, float(self.config.cutoff_hz), sub_a)
        return a1, sub_a

    def _sort_samples(
        self, pix: np.ndarray, t: np.ndarray, inten: np.ndarray, t1: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Validate extra samples and group them by pixel in time order: (start [P + 1], t, log level, intensity)."""
        npix = self.width * self.height
        pix, t, inten = np.asarray(pix).ravel(), np.asarray(t).ravel(), np.asarray(inten).ravel()
        if not (len(pix) == len(t) == len(inten)):
            raise InputError(
                f"EventSimulator.step_with_samples: pix, t, intensity lengths differ ({len(pix)}, {len(t)}, {len(inten)})"
            )
        if len(pix) == 0:
            return self._no_start, _NO_F, _NO_F, _NO_F
        if not (np.issubdtype(pix.dtype, np.integer) and np.issubdtype(t.dtype, np.integer)):
            raise InputError("EventSimulator.step_with_samples: pixel indices and times must be integers")
        if pix.min() < 0 or pix.max() >= npix:
            raise InputError(f"EventSimulator.step_with_samples: pixel index outside [0, {npix})")
        if t.min() <= self.t_us or t.max() >= t1:
            raise InputError(f"EventSimulator.step_with_samples: sample times must lie strictly inside ({self.t_us}, {t1}) us")
        if not np.all(np.isfinite(inten)):
            raise InputError("EventSimulator.step_with_samples: intensity has NaN or inf")
        pix, t = pix.astype(np.int64), t.astype(np.int64)
        span = t1 - self.t_us
        if span < 2**62 // npix:
            order = np.argsort(pix * span + (t - self.t_us))  # by pixel, then time: one sort of unique keys
        else:  # (hours-long steps would overflow the key)
            order = np.lexsort((t, pix))
        pix, t = pix[order], t[order]
        if np.any((np.diff(pix) == 0) & (np.diff(t) == 0)):
            raise InputError("EventSimulator.step_with_samples: two samples of one pixel at the same time")
        I = np.clip(inten[order].astype(np.float64), 0.0, 1.0)
        start = np.zeros(npix + 1, np.int64)
        np.cumsum(np.bincount(pix, minlength=npix), out=start[1:])
        return start, t.astype(np.float64), np.log(I + self.config.eps), I

    def _add_shot_noise(
        self, idx: np.ndarray, tf: np.ndarray, p: np.ndarray, inten: np.ndarray, L1: np.ndarray, t0: int, t1: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Append Poisson shot-noise events in (t0, t1]; each resets its pixel's reference to the level at t1."""
        c = self.config
        npix = inten.shape[0]
        # Candidates at the peak rate (I = 0), thinned by (1 - 0.75 I): mean rate at I = 0.5 is shot_noise_rate_hz.
        lam = c.shot_noise_rate_hz / 0.625 * npix * (t1 - t0) * 1e-6
        k = int(self.rng.poisson(lam))
        if k == 0:
            return idx, tf, p
        pix = self.rng.integers(0, npix, k)
        keep = self.rng.uniform(0.0, 1.0, k) < (1.0 - 0.75 * inten[pix])
        ts = t0 + self.rng.uniform(0.0, 1.0, k) * (t1 - t0)
        pol = np.where(self.rng.uniform(0.0, 1.0, k) < 0.5, 1, -1).astype(np.int8)
        pix, ts, pol = pix[keep], ts[keep], pol[keep]
        assert self._ref is not None
        self._ref[pix] = L1[pix]
        return np.concatenate([idx, pix]), np.concatenate([tf, ts]), np.concatenate([p, pol])

    def signed_count_image(self, events: Events) -> np.ndarray:
        """Sum of polarities per pixel, [H, W] int32 (helper for tests and visualisation)."""
        img = np.zeros(self.height * self.width, np.int32)
        np.add.at(img, events.y.astype(np.int64) * self.width + events.x.astype(np.int64), events.p.astype(np.int32))
        return img.reshape(self.height, self.width)


def simulate_events(frames: np.ndarray, t_us: np.ndarray, config: EsimConfig, seed: int) -> Events:
    """Bulk helper: events from a sequence of intensity frames [N, H, W] at times ``t_us`` [N] (int us).

    Same result as calling :meth:`EventSimulator.step` on each frame in order."""
    check_shape("frames", frames, ("N", None, None))
    t_us = np.asarray(t_us)
    check_shape("t_us", t_us, (frames.shape[0],))
    sim = EventSimulator(frames.shape[2], frames.shape[1], config, seed)
    parts = [sim.step(frames[k], int(t_us[k])) for k in range(frames.shape[0])]
    return Events.concatenate(parts)


def esim_reference(
    L0: np.ndarray, L1: np.ndarray, ref: np.ndarray, c_on: np.ndarray, c_off: np.ndarray, t0: float, t1: float
) -> list[tuple[int, float, int]]:
    """Pure-python reference of the ideal crossing rule (no leak, no refractory) for tests.

    Returns (pixel, time_us, polarity) per crossing, pixel-major, and updates ``ref`` in place."""
    out: list[tuple[int, float, int]] = []
    for i in range(len(L0)):
        a, b = float(L0[i]), float(L1[i])
        r = float(ref[i])
        # Enumerate the levels r + k C+ (or r - k C-) that the segment a -> b passes, in order.
        if b > a:
            k = 1
            while r + k * c_on[i] <= b:
                lvl = r + k * c_on[i]
                out.append((i, t0 + (lvl - a) / (b - a) * (t1 - t0), 1))
                k += 1
            r += (k - 1) * c_on[i]
        elif b < a:
            k = 1
            while r - k * c_off[i] >= b:
                lvl = r - k * c_off[i]
                out.append((i, t0 + (lvl - a) / (b - a) * (t1 - t0), -1))
                k += 1
            r -= (k - 1) * c_off[i]
        ref[i] = r
    return out
