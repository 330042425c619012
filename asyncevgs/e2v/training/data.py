"""Training and evaluation sequences for the E2V network, built the way E2VID's were.

A still image (bundled ``skimage.data`` pictures or procedural textures) is taken as linear intensity
with a random contrast, and a ``width`` x ``height`` virtual sensor looks at it through a smooth random
similarity/affine motion over time (translation, rotation, zoom, shear, each a sum of a drift and a
sinusoid). The project's event simulator (``asyncevgs.synth.esim``) sees the warped image sampled so
finely that no pixel moves more than ``max_px_per_sample`` between samples (linear interpolation of
crossings is then honest). The stream is cut into windows of N events (N random per sequence); at
each window end the ground-truth linear frame is rendered at exactly that time.

Images are split by name into training and held-out sets, and procedural textures by seed parity, so
that evaluation never sees a training picture.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal, TypeVar

import numpy as np
from scipy import ndimage

from asyncevgs.e2v.inputs import ModelInput
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events
from asyncevgs.synth.esim import EsimConfig, EventSimulator

TRAIN_IMAGES = ("astronaut", "brick", "cat", "clock", "coffee", "grass", "hubble_deep_field", "immunohistochemistry",
                "moon", "page", "retina", "rocket", "text", "colorwheel", "logo")  # fmt: skip
HELDOUT_IMAGES = ("camera", "coins", "chelsea", "gravel")

Split = Literal["train", "heldout"]
R = TypeVar("R")
NoisePreset = Literal["clean", "realistic", "mixed"]


@dataclass
class SequenceConfig:
    """One family of simulated sequences."""

    width: int = 64  # sensor width, pixels
    height: int = 64  # sensor height, pixels
    num_windows: int = 16  # windows (= GT frames) per sequence
    num_bins: int = 5  # voxel-grid bins
    events_per_pixel: tuple[float, float] = (0.05, 0.6)  # window size N / (W H), log-uniform per sequence (sparse windows too)
    threshold_mean: float = 0.18  # contrast threshold C ~ N(mean, std) per sequence, log units
    threshold_std: float = 0.03
    noise: NoisePreset = "mixed"  # clean | realistic (v2e noisy) | mixed (half each, by sequence seed)
    speed_px_s: tuple[float, float] = (40.0, 250.0)  # typical image speed on the sensor, pixels/s
    max_px_per_sample: float = 0.4  # simulator sampling: largest pixel displacement between samples
    procedural_fraction: float = 0.35  # share of sequences on procedural textures
    hpf_inputs: tuple[float, ...] = ()  # cutoffs (Hz) of high-pass-filter input channels (inputs.py)
    # share of sequences simulated over the whole sweep with the windows taken at its end; the earlier
    # events only feed the hpf input states (a long recording's history: the 3D scenes have ~100x more
    # events before a frame than a 16-window sequence). 0 keeps the first presets' data bit for bit.
    preroll_fraction: float = 0.0
    # where the windows of a pre-roll sequence sit in the sweep: "end" (the last events) or "random"
    # (a uniform start, so filter states of every age from a fresh start to a full second are seen)
    preroll_start: Literal["end", "random"] = "end"
    # hand shake on top of the smooth motion: a sinusoidal translation per axis with amplitude uniform in
    # shake_px (sensor pixels) and frequency uniform in shake_hz. It raises the event rate toward that of
    # the 3D presets (~170-400 events per pixel and second at 160x90) without leaving the picture. (0, 0): none
    shake_px: tuple[float, float] = (0.0, 0.0)
    shake_hz: tuple[float, float] = (3.0, 12.0)


@dataclass
class Sequence:
    """One simulated sequence. T windows."""

    voxels: np.ndarray  # float32 [T, B (+ len(hpf_inputs)), H, W] network inputs (voxel grids, hpf states)
    gt: np.ndarray  # float32 [T, H, W] linear intensity in [0, 1] at each window end
    t_end_us: np.ndarray  # int64 [T] window end times (event clock)
    events: Events  # the whole stream (for baselines)
    threshold: float  # contrast threshold used (mean over pixels)
    noise: str  # clean | realistic


@lru_cache(maxsize=64)
def _image(name: str) -> np.ndarray:
    """A bundled skimage picture as float32 gray [H, W] in [0, 1] (display values)."""
    import skimage.data
    from skimage.color import rgb2gray, rgba2rgb

    im = getattr(skimage.data, name)()
    if im.dtype == bool:
        im = im.astype(np.float32)
    im = np.asarray(im)
    if im.ndim == 3 and im.shape[2] == 4:
        im = rgba2rgb(im)
    if im.ndim == 3:
        im = rgb2gray(im)
    im = im.astype(np.float32)
    if im.max() > 1.0:
        im = im / 255.0
    return im


def procedural_texture(rng: np.random.Generator, size: int = 384) -> np.ndarray:
    """Random texture [size, size] float32 in [0, 1]: multi-scale smooth noise, shapes or stripes."""
    kind = int(rng.integers(0, 3))
    if kind == 0:  # multi-octave smoothed noise
        img = np.zeros((size, size), np.float64)
        for k, s in enumerate((32.0, 12.0, 4.0, 1.5)):
            img += (0.6**k) * ndimage.gaussian_filter(rng.standard_normal((size, size)), s) * s
    elif kind == 1:  # random rectangles and discs on a gradient
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
        img = rng.uniform(0, 1) * xx / size + rng.uniform(0, 1) * yy / size
        for _ in range(int(rng.integers(15, 60))):
            cx, cy, r = rng.uniform(0, size), rng.uniform(0, size), rng.uniform(4, size / 6)
            v = rng.uniform(0, 1)
            if rng.uniform() < 0.5:
                img[(xx - cx) ** 2 + (yy - cy) ** 2 < r**2] = v
            else:
                img[(np.abs(xx - cx) < r) & (np.abs(yy - cy) < rng.uniform(0.3, 1.0) * r)] = v
        img = ndimage.gaussian_filter(img, 0.7)
    else:  # oriented stripes / checkers with smooth warping
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
        warp = ndimage.gaussian_filter(rng.standard_normal((size, size)), 20) * 200
        f1, f2 = rng.uniform(0.02, 0.15, 2)
        a = rng.uniform(0, np.pi)
        u = np.cos(a) * xx + np.sin(a) * yy + warp
        img = np.sin(f1 * u) + (np.sin(f2 * (-np.sin(a) * xx + np.cos(a) * yy)) if rng.uniform() < 0.5 else 0)
        img = ndimage.gaussian_filter(img, 0.8)
    img -= img.min()
    img /= max(img.max(), 1e-9)
    return img.astype(np.float32)


def _source_image(rng: np.random.Generator, split: Split, procedural_fraction: float) -> np.ndarray:
    if rng.uniform() < procedural_fraction:
        # procedural textures: seeds drawn so that train uses even and held-out odd sub-seeds
        sub = int(rng.integers(0, 2**30)) * 2 + (0 if split == "train" else 1)
        return procedural_texture(np.random.default_rng(sub))
    names = TRAIN_IMAGES if split == "train" else HELDOUT_IMAGES
    return _image(names[int(rng.integers(0, len(names)))])


class _Motion:
    """Smooth random affine map from sensor pixel (u, v) at time s in [0, 1] to source pixel (x, y)."""

    def __init__(self, rng: np.random.Generator, src_shape: tuple[int, int], width: int, height: int, travel_px: float):
        self.h, self.w = src_shape
        self.width, self.height = width, height
        # base zoom so the sensor covers a random part of the picture with margin for the motion
        fit = min(self.w, self.h) / (max(width, height) + 2 * travel_px + 8)
        self.zoom0 = float(np.clip(rng.uniform(0.35, 1.0) * fit, 0.25, max(fit, 0.25)))
        self.c0 = np.array([self.w / 2, self.h / 2]) + rng.uniform(-0.15, 0.15, 2) * np.array([self.w, self.h])
        d = rng.standard_normal(2)
        d /= np.linalg.norm(d) + 1e-9
        self.drift = d * travel_px * self.zoom0  # source px over the sequence
        self.wob_amp = rng.uniform(0, 0.5, 2) * travel_px * self.zoom0
        self.wob_f = rng.uniform(0.5, 2.5, 2)
        self.wob_ph = rng.uniform(0, 2 * np.pi, 2)
        self.rot_amp = rng.uniform(-0.25, 0.25) * travel_px / max(width, height)
        self.rot_f, self.rot_ph = rng.uniform(0.3, 1.5), rng.uniform(0, 2 * np.pi)
        self.zoom_amp = rng.uniform(-0.25, 0.25) * travel_px / max(width, height)
        self.shear = rng.uniform(-0.05, 0.05)
        self.shake_amp = np.zeros(2)
        self.shake_f = np.zeros(2)
        self.shake_ph = np.zeros(2)

    def add_shake(
        self, rng: np.random.Generator, amp_px: tuple[float, float], hz: tuple[float, float], duration_s: float
    ) -> None:
        """Add a sinusoidal hand shake per axis (amplitude in sensor pixels, frequency in Hz)."""
        self.shake_amp = rng.uniform(amp_px[0], amp_px[1], 2) * self.zoom0
        self.shake_f = rng.uniform(hz[0], hz[1], 2) * duration_s  # cycles over s in [0, 1]
        self.shake_ph = rng.uniform(0, 2 * np.pi, 2)

    def matrix(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """(A [2, 2], b [2]): source = A @ (pixel - centre) + b."""
        ang = self.rot_amp * np.sin(2 * np.pi * self.rot_f * s + self.rot_ph)
        z = self.zoom0 * (1.0 + self.zoom_amp * np.sin(np.pi * s))
        c, sn = np.cos(ang), np.sin(ang)
        A = z * np.array([[c, -sn], [sn, c]]) @ np.array([[1.0, self.shear], [0.0, 1.0]])
        b = self.c0 + self.drift * (s - 0.5) + self.wob_amp * np.sin(2 * np.pi * self.wob_f * s + self.wob_ph)
        if self.shake_amp.any():
            b = b + self.shake_amp * np.sin(2 * np.pi * self.shake_f * s + self.shake_ph)
        return A, b

    def max_sensor_motion(self, s0: float, s1: float) -> float:
        """Largest displacement, in sensor pixels, of the sensor's corners between s0 and s1."""
        corners = np.array([[0, 0], [self.width, 0], [0, self.height], [self.width, self.height]], float)
        corners -= np.array([self.width / 2, self.height / 2])
        A0, b0 = self.matrix(s0)
        A1, b1 = self.matrix(s1)
        src0 = corners @ A0.T + b0
        src1 = corners @ A1.T + b1
        return float(np.linalg.norm(src1 - src0, axis=1).max() / self.zoom0)

    def render(self, img: np.ndarray, s: float) -> np.ndarray:
        A, b = self.matrix(s)
        vv, uu = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        p = np.stack([uu + 0.5 - self.width / 2, vv + 0.5 - self.height / 2], -1) @ A.T + b
        # prefilter when zooming out (z > 1 source px per sensor px) so the samples do not alias
        return ndimage.map_coordinates(img, [p[..., 1] - 0.5, p[..., 0] - 0.5], order=1, mode="reflect").astype(np.float32)


def make_sequence(seed: int, cfg: SequenceConfig, split: Split = "train") -> Sequence:
    """Simulate one sequence; same seed and config -> same arrays."""
    if cfg.num_windows < 1:
        raise InputError(f"num_windows must be >= 1, got {cfg.num_windows}")
    rng = np.random.default_rng([seed, 0 if split == "train" else 1])
    img = _source_image(rng, split, cfg.procedural_fraction)
    # random contrast / brightness in linear space; display -> linear with gamma 2.2
    lo = rng.uniform(0.0, 0.15)
    hi = rng.uniform(0.5, 1.0)
    lin = lo + (hi - lo) * np.clip(img, 0, 1) ** 2.2
    if rng.uniform() < 0.5:
        lin = lin[:, ::-1]
    lin = np.ascontiguousarray(lin.astype(np.float32))
    W, H = cfg.width, cfg.height
    epp = float(np.exp(rng.uniform(np.log(cfg.events_per_pixel[0]), np.log(cfg.events_per_pixel[1]))))
    n_per = max(16, int(round(epp * W * H)))
    C = float(np.clip(rng.normal(cfg.threshold_mean, cfg.threshold_std), 0.08, 0.4))
    noise = cfg.noise if cfg.noise != "mixed" else ("clean" if rng.uniform() < 0.5 else "realistic")
    if noise == "clean":
        esim_cfg = EsimConfig.clean(C)
    elif noise == "realistic":
        esim_cfg = EsimConfig.realistic(C)
    else:
        raise InputError(f"unknown noise preset {noise!r} (clean | realistic | mixed)")
    speed = float(np.exp(rng.uniform(np.log(cfg.speed_px_s[0]), np.log(cfg.speed_px_s[1]))))
    # duration long enough for the windows: events ~ (edge density) x (pixels moved) / C; estimate
    # generously and simulate in segments until enough events exist
    duration_s = 1.0
    motion = _Motion(rng, lin.shape, W, H, travel_px=speed * duration_s)
    if cfg.shake_px[1] > 0:  # drawn only when used, so configs without shake keep their data bit for bit
        motion.add_shake(rng, cfg.shake_px, cfg.shake_hz, duration_s)
    sim = EventSimulator(W, H, esim_cfg, seed=int(rng.integers(0, 2**31)))
    # drawn last (and only when used) so that sequences without pre-roll stay as they were
    preroll = cfg.preroll_fraction > 0 and bool(rng.uniform() < cfg.preroll_fraction)
    T_us = int(duration_s * 1e6)
    need = n_per * cfg.num_windows
    parts: list[Events] = []
    have = 0
    s = 0.0
    sim.step(motion.render(lin, 0.0), 0)
    while (have < need or preroll) and s < 1.0:
        # step so that the sensor moves at most max_px_per_sample
        ds = 1e-3
        m = motion.max_sensor_motion(s, min(s + ds, 1.0))
        ds = min(ds * cfg.max_px_per_sample / max(m, 1e-9), 0.01, 1.0 - s)
        ds = max(ds, 1e-6)
        s = min(1.0, s + ds)
        t = int(round(s * T_us))
        ev = sim.step(motion.render(lin, s), t)
        if len(ev):
            parts.append(ev)
            have += len(ev)
    events = Events.concatenate(parts)
    if len(events) < cfg.num_windows * 4:
        raise InputError(f"sequence {seed}: only {len(events)} events; texture too flat")
    n_per = min(n_per, len(events) // cfg.num_windows)
    mk = ModelInput(cfg.num_bins, cfg.hpf_inputs, W, H, t_init=0)
    first = 0  # windows start here
    if preroll:
        last = len(events) - cfg.num_windows * n_per
        if cfg.preroll_start == "end":
            first = last
        elif cfg.preroll_start == "random":
            first = int(rng.integers(0, last + 1))
        else:
            raise InputError(f"unknown preroll_start {cfg.preroll_start!r} (end | random)")
    if first > 0:
        mk.advance(events[:first])
    voxels = np.zeros((cfg.num_windows, mk.channels, H, W), np.float32)
    gt = np.zeros((cfg.num_windows, H, W), np.float32)
    t_end = np.zeros(cfg.num_windows, np.int64)
    for k in range(cfg.num_windows):
        win = events[first + k * n_per : first + (k + 1) * n_per]
        voxels[k] = mk.array(win, int(win.t[-1]))
        t_end[k] = int(win.t[-1])
        gt[k] = motion.render(lin, t_end[k] / T_us)
    used = events[: first + cfg.num_windows * n_per]  # baselines see the pre-roll too
    return Sequence(voxels, np.clip(gt, 0, 1), t_end, used, C, noise)


def _simulate_one(sd: int, cfg: SequenceConfig, split: Split) -> tuple[np.ndarray, np.ndarray]:
    """Voxels and GT of seed ``sd``; a flat texture moves on to the next sub-seed (up to 5 tries)."""
    extra = 10_000_000
    for attempt in range(5):
        try:
            seq = make_sequence(int(sd) + attempt * extra, cfg, split)
            return seq.voxels, seq.gt
        except InputError:
            continue
    raise InputError(f"could not simulate a sequence for seed {sd}")


def map_seeds(
    fn: Callable[..., R],
    seeds: list[int],
    args: tuple,
    workers: int = 1,
    desc: str = "",
    progress: bool = True,
    chunksize: int = 1,
) -> list[R]:
    """``[fn(sd, *args) for sd in seeds]`` behind a progress bar; ``workers`` > 1 runs them in that many
    spawned processes (results in seed order; the same as serial when ``fn`` depends on its arguments only)."""
    from tqdm import tqdm

    bar = tqdm(total=len(seeds), desc=desc, disable=not progress)
    results: list[R] = []
    if workers <= 1 or len(seeds) < 2:
        for sd in seeds:
            results.append(fn(sd, *args))
            bar.update(1)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: the parent may hold OpenMP thread pools (torch, numba) that a fork would break
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
            for r in ex.map(fn, seeds, *([a] * len(seeds) for a in args), chunksize=chunksize):
                results.append(r)
                bar.update(1)
    bar.close()
    return results


def make_dataset(
    seeds: range | list[int], cfg: SequenceConfig, split: Split = "train", progress: bool = True, workers: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Stack sequences: voxels float32 [S, T, B, H, W], gt float32 [S, T, H, W]; flat textures are skipped
    (the next seed is tried) so the count is exact. ``workers`` > 1 simulates in that many processes;
    every sequence depends on its seed only, so the arrays are the same for any worker count."""
    seeds = [int(sd) for sd in seeds]
    results = map_seeds(_simulate_one, seeds, (cfg, split), workers, f"simulating {split} sequences", progress, chunksize=4)
    return np.stack([r[0] for r in results]), np.stack([r[1] for r in results])
