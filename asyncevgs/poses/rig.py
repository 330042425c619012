"""The rig model: a continuous event-camera trajectory, a constant extrinsic and a clock map.

The two cameras are bolted together and each clock runs steadily, so every RGB frame's camera is

    rgb_from_world(t_rgb) = inverse(event_from_rgb) @ event_from_world(a * t_rgb + b)

with ``event_from_rgb`` (4x4, rigid, in the output world's units), the clock rate ``a`` (1 + drift)
and offset ``b`` (microseconds): ``t_event_us = a * t_rgb_us + b``. :func:`fit_rig` finds all three
from the RGB frames that SfM could register; every other RGB frame is then placed by the model.

Assumptions, and when they break (documented in the README's poses section too):
- a rigid mount: a bracket that flexes, or a phone in a hand beside the event camera, makes the
  extrinsic vary and the residuals grow (report.json's ``rig.residual_*``);
- steady clocks: a clock that jumps (a dropped frame renumbered, a reset) breaks the single
  (a, b); the fit's robust loss then keeps the larger consistent part and marks the rest outliers;
- RGB timestamps per frame (scene.json ``rgb_camera.frames[].t_s``); without them the frame rate
  is used, which is only as good as the camera's real frame spacing;
- b is found by search over the offsets that map the RGB frames into the event trajectory's time
  range: RGB frames that were taken while the event camera was not recording cannot be placed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from asyncevgs.errors import InputError, check_shape

MAX_DRIFT_PPM = 500.0  # clock rate bound: quartz clocks drift by tens of ppm; 500 is generous
BASELINE_PRIOR = 0.1  # weight of the prior |baseline| / trajectory extent -> 0 (a compact mount)
ALT_TIMES_MARGIN = 0.9  # alternative RGB times replace the given ones only when they fit 10 % better
MIN_RATE_SPAN_US = 60e6  # below a minute of RGB frames the rate is fixed to 1 (see fit_rig)


def _rot():
    from scipy.spatial.transform import Rotation

    return Rotation


@dataclass
class Trajectory:
    """Camera poses at sorted times: t_us [M] (float64), camera_from_world [M, 4, 4].

    :meth:`at` interpolates on SE(3) piecewise (rotation slerp, centre linear), or with ``cubic``
    by C2 cubic splines (a handheld sweep shakes: between frames 33 ms apart the path curves),
    and extrapolates by the end segments' constant velocity up to ``max_extrapolate_us``."""

    t_us: np.ndarray
    camera_from_world: np.ndarray
    max_extrapolate_us: float = 0.0
    cubic: bool = False
    _wc: np.ndarray = field(init=False, repr=False)
    _splines: Any = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        self.t_us = np.asarray(self.t_us, np.float64)
        self.camera_from_world = np.asarray(self.camera_from_world, np.float64)
        check_shape("Trajectory.camera_from_world", self.camera_from_world, (len(self.t_us), 4, 4))
        if len(self.t_us) < 2:
            raise InputError(f"a trajectory needs at least 2 poses, got {len(self.t_us)}")
        if np.any(np.diff(self.t_us) <= 0):
            raise InputError("trajectory times must be strictly increasing")
        self._wc = np.linalg.inv(self.camera_from_world)

    @property
    def span(self) -> tuple[float, float]:
        return float(self.t_us[0] - self.max_extrapolate_us), float(self.t_us[-1] + self.max_extrapolate_us)

    def inside(self, t: np.ndarray) -> np.ndarray:
        lo, hi = self.span
        t = np.asarray(t, np.float64)
        return (t >= lo) & (t <= hi)

    def at(self, t: Any) -> np.ndarray:
        """camera_from_world [N, 4, 4] at times t [N] (µs); times outside :attr:`span` are clamped
        to its ends (check :meth:`inside` first where that matters)."""
        t = np.clip(np.atleast_1d(np.asarray(t, np.float64)), *self.span)
        if self.cubic and len(self.t_us) >= 4:
            return self._cubic(t)
        return self._linear(t)

    def _linear(self, t: np.ndarray) -> np.ndarray:
        R = _rot()
        j = np.clip(np.searchsorted(self.t_us, t, side="right") - 1, 0, len(self.t_us) - 2)
        t0, t1 = self.t_us[j], self.t_us[j + 1]
        a = (t - t0) / (t1 - t0)
        w0, w1 = self._wc[j], self._wc[j + 1]
        r0 = R.from_matrix(w0[:, :3, :3])
        rel = (r0.inv() * R.from_matrix(w1[:, :3, :3])).as_rotvec()
        rot = (r0 * R.from_rotvec(rel * a[:, None])).as_matrix()
        c = w0[:, :3, 3] + a[:, None] * (w1[:, :3, 3] - w0[:, :3, 3])
        out = np.zeros((len(t), 4, 4))
        out[:, :3, :3] = np.swapaxes(rot, 1, 2)
        out[:, :3, 3] = -np.einsum("nji,nj->ni", rot, c)
        out[:, 3, 3] = 1.0
        return out

    def _cubic(self, t: np.ndarray) -> np.ndarray:
        """C2 cubic splines through the poses: scipy's RotationSpline for the rotations, a cubic
        spline per centre coordinate; beyond the ends, the end segments' linear extrapolation."""
        from scipy.interpolate import CubicSpline
        from scipy.spatial.transform import RotationSpline

        if self._splines is None:
            rots = _rot().from_matrix(self._wc[:, :3, :3])
            self._splines = (RotationSpline(self.t_us, rots), CubicSpline(self.t_us, self._wc[:, :3, 3]))
        rs, cs = self._splines
        inner = np.clip(t, self.t_us[0], self.t_us[-1])
        rot = rs(inner).as_matrix()
        c = cs(inner)
        outside = t != inner
        if outside.any():  # constant velocity past the ends, as the linear path does
            lin = self._linear(t[outside])
            wc = np.linalg.inv(lin)
            rot[outside], c[outside] = wc[:, :3, :3], wc[:, :3, 3]
        out = np.zeros((len(t), 4, 4))
        out[:, :3, :3] = np.swapaxes(rot, 1, 2)
        out[:, :3, 3] = -np.einsum("nji,nj->ni", rot, c)
        out[:, 3, 3] = 1.0
        return out

    def extent(self) -> float:
        """Largest distance between two camera centres (the trajectory's size, world units)."""
        c = self._wc[:, :3, 3]
        return float(np.max(np.ptp(c, axis=0))) if len(c) else 0.0


@dataclass
class RigFit:
    """A fitted rig: event_from_rgb [4, 4], clock t_event_us = a * t_rgb_us + b, which RGB times
    were used ("as_given" or an alt_times label: see fit_rig), per-frame residuals and inliers."""

    event_from_rgb: np.ndarray
    a: float
    b: float
    times: str
    rate_fitted: bool
    inliers: np.ndarray
    rotation_residual_deg: np.ndarray
    centre_residual: np.ndarray  # world units
    extent: float

    def place(self, traj: Trajectory, t_rgb_us: Any) -> tuple[np.ndarray, np.ndarray]:
        """RGB camera_from_world [N, 4, 4] at RGB times [N] and whether each lies in the trajectory's span."""
        te = self.a * np.asarray(t_rgb_us, np.float64) + self.b
        return np.linalg.inv(self.event_from_rgb)[None] @ traj.at(te), traj.inside(te)

    def to_json(self) -> dict[str, Any]:
        return {
            "event_from_rgb": self.event_from_rgb.tolist(),
            "clock": {"a": self.a, "b": self.b},
            "rgb_times": self.times,
            "rate_fitted": self.rate_fitted,
            "n_frames": len(self.inliers),
            "n_inliers": int(self.inliers.sum()),
            "residual_rotation_deg_median": float(np.median(self.rotation_residual_deg[self.inliers])),
            "residual_centre_pct_median": float(100 * np.median(self.centre_residual[self.inliers]) / max(self.extent, 1e-12)),
        }


def _se3(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _rot().from_rotvec(p[:3]).as_matrix()
    T[:3, 3] = p[3:6]
    return T


def _residuals(E: np.ndarray, te: np.ndarray, T_rgb: np.ndarray, traj: Trajectory, scale: float) -> np.ndarray:
    """[N, 6]: rotation (rotvec, rad) and centre (/ scale) residuals of the rig prediction."""
    pred = np.linalg.inv(E)[None] @ traj.at(te)
    R = _rot()
    dr = (R.from_matrix(pred[:, :3, :3]) * R.from_matrix(T_rgb[:, :3, :3]).inv()).as_rotvec()
    cp = -np.einsum("nji,nj->ni", pred[:, :3, :3], pred[:, :3, 3])
    cg = -np.einsum("nji,nj->ni", T_rgb[:, :3, :3], T_rgb[:, :3, 3])
    return np.concatenate([dr, (cp - cg) / scale], 1)


def _consensus(E_all: np.ndarray, scale: float) -> tuple[np.ndarray, float]:
    """The candidate extrinsic (one per frame) that best explains all frames, and its robust cost."""
    R = _rot()
    rv = R.from_matrix(E_all[:, :3, :3])
    best, best_cost = E_all[0], np.inf
    for k in range(len(E_all)):
        dr = (rv * R.from_matrix(E_all[k, :3, :3]).inv()).magnitude()
        dt = np.linalg.norm(E_all[:, :3, 3] - E_all[k, :3, 3], axis=1) / scale
        cost = float(np.mean(np.minimum(dr**2 + dt**2, 0.05**2)))  # truncated: outliers cost a constant
        if cost < best_cost:
            best, best_cost = E_all[k], cost
    return best, best_cost


def fit_rig(
    t_rgb_us: Any,
    rgb_camera_from_world: Any,
    traj: Trajectory,
    alt_times: dict[str, Any] | None = None,
    fit_rate: bool | None = None,
    inlier_sigma: float = 3.0,
    baseline_prior: float = BASELINE_PRIOR,
) -> RigFit:
    """Fit event_from_rgb and the clock map to registered RGB frames.

    t_rgb_us [N]: the frames' RGB-clock times (µs); rgb_camera_from_world [N, 4, 4]: their SfM
    poses in the trajectory's world. alt_times (optional): other candidate times per frame, by
    label (e.g. ``{"exposure_mid": t + exposure / 2}`` when the given times are exposure starts:
    a blurred frame's pose is about its mid-exposure one); each is fitted and the best is kept
    (``times`` says which: "as_given" or a label). An alternative must lower the robust cost by
    10 % (ALT_TIMES_MARGIN) to be chosen: with a constant exposure the two differ only by an
    offset that b absorbs, and the clock is then best kept on the times as given.

    Steps: a grid search over the offset b (rate 1) that maps all frames into the trajectory,
    scoring the consensus of the per-frame extrinsics; then robust least squares (soft-L1) over
    the extrinsic, b and, with ``fit_rate``, the rate (in ppm, bounded by MAX_DRIFT_PPM). By default
    the rate is fitted only when the RGB frames span MIN_RATE_SPAN_US or more: over a few seconds
    100 ppm moves a frame by 100 µs, far below what poses can resolve, so the fit would only turn
    pose noise into a false rate. Frames with residuals above ``inlier_sigma`` x the
    median (and above 0.5 % of the extent / 0.3 deg) are outliers and the fit is redone without
    them. A weak prior (``baseline_prior`` x |baseline| / extent, one residual) pulls the
    baseline toward zero: the two cameras sit centimetres apart while the sweep covers a metre or
    so, and where the frames' centres are too noisy to tell the baseline, none is the better guess.
    Needs at least 3 frames.
    """
    from scipy.optimize import least_squares

    t = np.asarray(t_rgb_us, np.float64)
    T = np.asarray(rgb_camera_from_world, np.float64)
    check_shape("rgb_camera_from_world", T, (len(t), 4, 4))
    if len(t) < 3:
        raise InputError(f"the rig fit needs at least 3 registered RGB frames, got {len(t)}")
    scale = max(traj.extent(), 1e-9)
    if fit_rate is None:
        fit_rate = bool(np.ptp(t) >= MIN_RATE_SPAN_US)
    variants = [("as_given", t)] + [(k, np.asarray(v, np.float64)) for k, v in (alt_times or {}).items()]
    best: tuple[float, RigFit] | None = None
    for label, tv in variants:
        fit = _fit_one(tv, T, traj, scale, fit_rate, inlier_sigma, least_squares, baseline_prior)
        fit.times = label
        cost = float(
            np.mean(np.minimum(np.sum(_residuals(fit.event_from_rgb, fit.a * tv + fit.b, T, traj, scale) ** 2, 1), 0.05**2))
        )
        if best is None or cost < ALT_TIMES_MARGIN * best[0]:
            best = (cost, fit)
    assert best is not None
    return best[1]


def _fit_one(
    t: np.ndarray,
    T: np.ndarray,
    traj: Trajectory,
    scale: float,
    fit_rate: bool,
    inlier_sigma: float,
    least_squares: Any,
    baseline_prior: float,
) -> RigFit:
    tc = float(np.mean(t))
    lo, hi = traj.span
    b_lo, b_hi = lo - t.min(), hi - t.max()
    if b_lo > b_hi:  # the RGB sequence is longer than the trajectory: let frames fall outside
        b_lo, b_hi = lo - tc, hi - tc
    step = max(float(np.median(np.diff(traj.t_us))) / 4.0, 1.0)
    grid = np.arange(b_lo, b_hi + step, step)
    best_b, best_cost, best_E = grid[0], np.inf, np.eye(4)
    for b in grid:
        te = t + b
        ok = traj.inside(te)
        if ok.sum() < 3:
            continue
        E_all = traj.at(te[ok]) @ np.linalg.inv(T[ok])
        E, cost = _consensus(E_all, scale)
        cost = (cost * ok.sum() + 0.05**2 * (~ok).sum()) / len(t)
        if cost < best_cost:
            best_b, best_cost, best_E = b, cost, E
    R = _rot()
    p0 = np.concatenate([R.from_matrix(best_E[:3, :3]).as_rotvec(), best_E[:3, 3], [best_b + tc, 0.0]])
    # parameters: rotvec, translation, b' (offset at the mean time), drift in ppm

    def unpack(p: np.ndarray) -> tuple[np.ndarray, float, float]:
        a = 1.0 + (p[7] * 1e-6 if fit_rate else 0.0)
        return _se3(p), a, p[6] - a * tc

    def fun(p: np.ndarray, keep: np.ndarray) -> np.ndarray:
        E, a, b = unpack(p)
        r = _residuals(E, a * t[keep] + b, T[keep], traj, scale).ravel()
        return np.concatenate([r, baseline_prior * p[3:6] / scale])

    keep = traj.inside(t + best_b)
    lim = MAX_DRIFT_PPM if fit_rate else 1e-9
    bounds = (np.array([-np.inf] * 7 + [-lim]), np.array([np.inf] * 7 + [lim]))
    x_scale = np.array([0.01] * 3 + [0.01 * scale] * 3 + [step, 10.0])
    p = least_squares(fun, p0, args=(keep,), loss="soft_l1", f_scale=0.005, x_scale=x_scale, bounds=bounds).x
    for _ in range(2):
        E, a, b = unpack(p)
        res = _residuals(E, a * t + b, T, traj, scale)
        rot_deg, cen = np.degrees(np.linalg.norm(res[:, :3], axis=1)), np.linalg.norm(res[:, 3:], axis=1)
        inside = traj.inside(a * t + b)
        keep = (
            inside
            & (rot_deg <= max(inlier_sigma * np.median(rot_deg[inside]), 0.3))
            & (cen <= max(inlier_sigma * np.median(cen[inside]), 0.005))
        )
        if keep.sum() < 3:
            keep = inside
        p = least_squares(fun, p, args=(keep,), loss="soft_l1", f_scale=0.005, x_scale=x_scale, bounds=bounds).x
    E, a, b = unpack(p)
    res = _residuals(E, a * t + b, T, traj, scale)
    return RigFit(
        E,
        float(a),
        float(b),
        "as_given",
        fit_rate,
        keep,
        np.degrees(np.linalg.norm(res[:, :3], axis=1)),
        np.linalg.norm(res[:, 3:], axis=1) * scale,
        scale,
    )


def align_sequence(
    t_rgb_us: Any, rgb_camera_from_world: Any, traj: Trajectory, min_inside: float = 0.8
) -> tuple[np.ndarray, dict[str, Any]]:
    """RGB cameras from an RGB-only reconstruction (its own world and scale) brought into the
    trajectory's world, for when no RGB frame matches an event frame.

    The rig links the two sequences without any cross-modal match: (1) the angle of each RGB
    frame-to-frame rotation equals the event camera's over the same interval whatever the
    extrinsic, which fixes the clock offset b (1-D search, rate 1); (2) a similarity between the
    two worlds is fitted on the cameras at the same times (evaluate.align.fit_sim3, centres and
    rotations), leaving the extrinsic (a few degrees, centimetres) in the result. Returns
    camera_from_world [N, 4, 4] in the trajectory's world and a report (b, residual). A starting
    point for :func:`fit_rig` and guided matching, not a final estimate (a hand-eye solve on
    the relative rotations' axes was tried and is ill-conditioned on sweeps that turn mostly about
    one axis). Needs rotation in the sweep (a pure translation leaves b undetermined), 3+ frames.
    """
    R = _rot()
    t = np.asarray(t_rgb_us, np.float64)
    T2 = np.asarray(rgb_camera_from_world, np.float64)
    check_shape("rgb_camera_from_world", T2, (len(t), 4, 4))
    if len(t) < 3:
        raise InputError(f"aligning the RGB sequence needs at least 3 frames, got {len(t)}")
    order = np.argsort(t)
    t, T2 = t[order], T2[order]
    Q2 = R.from_matrix(np.swapaxes(T2[:, :3, :3], 1, 2))  # world_from_camera rotations
    theta_rgb = (Q2[:-1].inv() * Q2[1:]).magnitude()
    lo, hi = traj.span
    dt = float(np.median(np.diff(traj.t_us)))
    mid = float(np.median(t))

    def cost(b: float) -> float:
        ok = (t[:-1] + b >= lo) & (t[1:] + b <= hi)
        if ok.sum() < max(2, int(np.ceil(min_inside * (len(t) - 1)))):
            return np.inf
        Qa = R.from_matrix(np.swapaxes(traj.at(t[:-1][ok] + b)[:, :3, :3], 1, 2))
        Qb = R.from_matrix(np.swapaxes(traj.at(t[1:][ok] + b)[:, :3, :3], 1, 2))
        return float(np.median(np.abs((Qa.inv() * Qb).magnitude() - theta_rgb[ok])))

    grid = np.arange(traj.t_us[0] - mid, traj.t_us[-1] - mid + dt / 4, dt / 4)
    costs = np.array([cost(b) for b in grid])
    if not np.isfinite(costs).any():
        raise InputError("the RGB and event sequences do not overlap in time under any clock offset")
    b0 = grid[int(np.argmin(costs))]
    fine = np.linspace(b0 - dt / 4, b0 + dt / 4, 41)
    b = float(fine[int(np.argmin([cost(x) for x in fine]))])
    inside = traj.inside(t + b)
    if inside.sum() < 3:
        raise InputError("fewer than 3 RGB frames fall inside the event trajectory under the found clock offset")
    from asyncevgs.evaluate.align import fit_sim3

    # the worlds' similarity from the RGB cameras against the event cameras at the same times:
    # the extrinsic (degrees, centimetres) is left to fit_rig and the matching after it
    sim = fit_sim3(T2[inside], traj.at(t[inside] + b))
    out = sim.apply_camera_from_world(T2)
    back = np.empty_like(out)
    back[order] = out
    return back, {
        "b": b,
        "angle_residual_deg_median": float(np.degrees(costs.min())),
        "scale": float(sim.scale),
        "n_frames": int(inside.sum()),
    }
