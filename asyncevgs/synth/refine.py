"""Adaptive per-pixel refinement of the event camera's sampling (the per-sample log-intensity bound).

The event sub-frames are spaced by image motion (``SimConfig.flow_px_per_sample``), which on busy textures
still lets a pixel's log intensity jump by several C between two sub-frames; the ESIM then interpolates
crossing times linearly across the jump. Here, after two consecutive full sub-frames at ``t0`` and ``t1``,
only the pixels whose ``|log I(t1) - log I(t0)|`` exceeds a target (a fraction of C) are ray-cast again
at the midpoint, recursively (bisection, bounded depth), with exactly the anti-aliasing of the full frame
(:func:`render_pixels` gives bit-identical values). The extra samples go to
:meth:`~asyncevgs.synth.esim.EventSimulator.step_with_samples`, so each pixel's crossing times are
interpolated between samples that satisfy the bound. Steps that still exceed it at the depth limit are
counted, not hidden: they are true discontinuities of the rendered signal, mostly one of an edge pixel's
ss x ss point samples crossing an occlusion edge (a jump of ~1/ss^2 of the edge's contrast at one instant);
bisection still pins such a jump to within step / 2^depth in time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from asyncevgs.errors import InputError, check_shape
from asyncevgs.synth.raycast import Renderer, _intersect, _row_active, _shade, _supersample, available_cores

__all__ = ["render_pixels", "bisect_samples", "BoundStats"]


@numba.njit(cache=True, nogil=True, fastmath=True)
def _pixels_kernel(
    H, W, fx, fy, cx, cy, Rwc, Cw, bboxes, ss, jx, jy, adaptive, view, pix,
    kind, params, uvscale, density, tex, tint, texels, offsets, sizes, light, ambient, diffuse, background,
    out_rgb,
):  # fmt: skip
    """The pixels ``pix`` [M] of views ``view`` [M] (sorted by view), as ``_render_kernel`` renders them.

    Adaptive mode needs the centre-sample hit of the 4 neighbours (the edge test): traced without shading,
    once per view, into a scratch map. Primitives are culled for rows i-1..i+1 together: a superset of what
    the full kernel keeps per row, which does not change any hit (the culling is conservative)."""
    P = kind.shape[0]
    ids = np.full(H * W, -3, np.int64)  # -3: not traced yet for the current view
    touched = np.empty(5 * pix.shape[0] + 1, np.int64)
    nt = 0
    tmp = np.empty(3)
    tmp2 = np.empty(3)
    active = np.empty(P, np.int64)
    cur = -1
    for m in range(pix.shape[0]):
        v = view[m]
        if v != cur:
            for k in range(nt):
                ids[touched[k]] = -3
            nt = 0
            cur = v
        q = pix[m]
        i = q // W
        j = q - i * W
        bbox = bboxes[v]
        R = Rwc[v]
        C = Cw[v]
        na = _row_active(bbox, i - 1, i + 2, active)
        edge = not adaptive
        if adaptive:
            best, hit, hu, hv, nx, ny, nz, dx, dy, dz, dnorm = _intersect(
                j + 0.5, i + 0.5, fx, fy, cx, cy, R, C, active, na, bbox, kind, params, uvscale
            )  # fmt: skip
            if ids[q] == -3:
                ids[q] = hit
                touched[nt] = q
                nt += 1
            for nb in range(4):
                ii = i - 1 if nb == 0 else (i + 1 if nb == 1 else i)
                jj = j - 1 if nb == 2 else (j + 1 if nb == 3 else j)
                if ii < 0 or ii >= H or jj < 0 or jj >= W:
                    continue
                qq = ii * W + jj
                if ids[qq] == -3:  # the edge test needs only the neighbour's hit, not its colour
                    ids[qq] = _intersect(jj + 0.5, ii + 0.5, fx, fy, cx, cy, R, C, active, na, bbox, kind, params, uvscale)[1]
                    touched[nt] = qq
                    nt += 1
                if ids[qq] != hit:
                    edge = True
                    break
            if not edge:  # the centre sample, filtered over the whole pixel (foot_ss 1), as in the full kernel
                r, g, b = _shade(
                    best, hit, hu, hv, nx, ny, nz, dx, dy, dz, dnorm, 1.0, fx, density, tex, tint, texels, offsets,
                    sizes, light, ambient, diffuse, background, tmp, tmp2,
                )  # fmt: skip
                out_rgb[m, 0] = r
                out_rgb[m, 1] = g
                out_rgb[m, 2] = b
                continue
        r, g, b, _ = _supersample(
            j, i, ss, jx, jy, fx, fy, cx, cy, R, C, active, na, bbox, kind, params, uvscale, density, tex, tint, texels,
            offsets, sizes, light, ambient, diffuse, background, tmp, tmp2,
        )  # fmt: skip
        out_rgb[m, 0] = r
        out_rgb[m, 1] = g
        out_rgb[m, 2] = b


@numba.njit(cache=True, nogil=True)
def _screen_bboxes_many(corners: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``Renderer._screen_bboxes`` for V views at once: [V, P, 4] (x0, x1, y0, y1), conservative pixel boxes.

    corners [P, 8, 3] world AABB corners, R [V, 3, 3], t [V, 3] camera_from_world (loops: thousands of views)."""
    V, P = R.shape[0], corners.shape[0]
    out = np.empty((V, P, 4))
    for v in range(V):
        for k in range(P):
            x0, x1, y0, y1 = 1e300, -1e300, 1e300, -1e300
            n_behind = 0
            for c in range(8):
                p = corners[k, c]
                X = R[v, 0, 0] * p[0] + R[v, 0, 1] * p[1] + R[v, 0, 2] * p[2] + t[v, 0]
                Y = R[v, 1, 0] * p[0] + R[v, 1, 1] * p[1] + R[v, 1, 2] * p[2] + t[v, 1]
                Z = R[v, 2, 0] * p[0] + R[v, 2, 1] * p[1] + R[v, 2, 2] * p[2] + t[v, 2]
                if Z <= 1e-6:
                    n_behind += 1
                zc = max(Z, 1e-9)
                u = K[0, 0] * X / zc + K[0, 2]
                w = K[1, 1] * Y / zc + K[1, 2]
                x0, x1, y0, y1 = min(x0, u), max(x1, u), min(y0, w), max(y1, w)
            if n_behind == 8:  # behind the camera: empty
                out[v, k, 0], out[v, k, 1], out[v, k, 2], out[v, k, 3] = 1.0, -1.0, 1.0, -1.0
            elif n_behind > 0:  # straddles the camera plane: the whole image
                out[v, k, 0], out[v, k, 1], out[v, k, 2], out[v, k, 3] = -1e9, 1e9, -1e9, 1e9
            else:
                out[v, k, 0], out[v, k, 1], out[v, k, 2], out[v, k, 3] = x0 - 1, x1 + 1, y0 - 1, y1 + 1
    return out


def render_pixels(
    renderer: Renderer, K: np.ndarray, poses: np.ndarray, width: int, height: int, view: np.ndarray, pix: np.ndarray,
    ss: int = 2, adaptive: bool = True, jitter: tuple[float, float] = (0.5, 0.5), threads: int = 0,
) -> np.ndarray:  # fmt: skip
    """Linear radiance [M, 3] float32 of pixels ``pix`` [M] (flat ``y * width + x``) seen from ``poses[view]``.

    ``poses`` [V, 4, 4] camera_from_world; ``view`` [M] int index into it. Each value is bit-identical to
    ``renderer.render(K, poses[v], width, height, ss, jitter, adaptive)[0]`` at that pixel, and does not
    depend on ``threads`` (0: one per available core) or on which other pixels are asked for."""
    check_shape("K", K, (3, 3))
    check_shape("poses", poses, ("V", 4, 4))
    view, pix = np.asarray(view, np.int64).ravel(), np.asarray(pix, np.int64).ravel()
    if view.shape != pix.shape:
        raise InputError(f"render_pixels: view and pix lengths differ ({len(view)}, {len(pix)})")
    if ss < 1:
        raise InputError(f"render_pixels: ss must be >= 1, got {ss}")
    out = np.empty((len(pix), 3), np.float32)
    if len(pix) == 0:
        return out
    if pix.min() < 0 or pix.max() >= width * height or view.min() < 0 or view.max() >= len(poses):
        raise InputError("render_pixels: pixel or view index out of range")
    R = np.ascontiguousarray(poses[:, :3, :3], np.float64)
    t = np.asarray(poses[:, :3, 3], np.float64)
    Rwc = np.ascontiguousarray(R.transpose(0, 2, 1))
    Cw = np.ascontiguousarray(-np.einsum("vij,vj->vi", Rwc, t))
    bboxes = _screen_bboxes_many(renderer._corners, np.asarray(K, np.float64), R, np.ascontiguousarray(t))
    order = np.lexsort((pix, view))
    sv, sp = view[order], pix[order]
    lt = renderer.lighting
    args = (
        renderer.geo[0], renderer.geo[1], renderer.geo[2], renderer.geo[3], renderer.geo[4], renderer.geo[5],
        renderer.atlas.texels, renderer.atlas.offsets, renderer.atlas.sizes,
        renderer._light, float(lt.ambient), float(lt.diffuse), np.asarray(lt.background, np.float64),
    )  # fmt: skip
    res = np.empty((len(pix), 3), np.float32)

    def run(a: int, b: int) -> None:
        _pixels_kernel(
            int(height), int(width), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), Rwc, Cw, bboxes,
            int(ss), float(jitter[0]), float(jitter[1]), bool(adaptive), sv[a:b], sp[a:b], *args, res[a:b],
        )  # fmt: skip

    n = min(threads or available_cores(), max(1, len(pix) // 1024))  # small requests: threads cost more than they save
    bounds = np.linspace(0, len(pix), n + 1).astype(int)
    if n <= 1:
        run(0, len(pix))
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=n) as ex:
            list(ex.map(lambda k: run(bounds[k], bounds[k + 1]), range(n)))
    out[order] = res
    return out


SampleFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def bisect_samples(
    sample: SampleFn, pix: np.ndarray, t_a: np.ndarray, t_b: np.ndarray, L_a: np.ndarray, L_b: np.ndarray,
    max_step: float, max_depth: int, eps: float, min_dt_us: int = 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:  # fmt: skip
    """Bisect pixel-steps ``(pix, t_a -> t_b)`` [S] (int us; log levels ``L_a``, ``L_b``) until each
    sub-step's ``|d log I| <= max_step`` or ``max_depth`` levels or ``min_dt_us`` are reached.

    ``sample(times [U] int64 us, view [M] index into times, pix [M]) -> intensity [M]`` renders the extra
    samples (one call per level, all steps together). Returns (pix [N], t [N] int64, intensity [N]) of
    the extra samples, the |d log I| [S + N] of every final sub-step, and how many of them still exceed
    ``max_step`` (unresolved within the limits)."""
    pix, t_a, t_b = (np.asarray(a, np.int64) for a in (pix, t_a, t_b))
    L_a, L_b = np.asarray(L_a, np.float64), np.asarray(L_b, np.float64)
    out_p, out_t, out_i, leaves = [], [], [], []
    unresolved = 0
    for _ in range(max_depth):
        if len(pix) == 0:
            break
        splittable = t_b - t_a >= min_dt_us
        if not splittable.all():
            stuck = np.abs(L_b[~splittable] - L_a[~splittable])
            leaves.append(stuck)
            unresolved += len(stuck)
            pix, t_a, t_b, L_a, L_b = pix[splittable], t_a[splittable], t_b[splittable], L_a[splittable], L_b[splittable]
        if len(pix) == 0:
            break
        t_m = (t_a + t_b) // 2
        times, view = np.unique(t_m, return_inverse=True)
        I = np.asarray(sample(times, view.ravel(), pix), np.float32)
        L_m = np.log(I.astype(np.float64) + eps)
        out_p.append(pix)
        out_t.append(t_m)
        out_i.append(I)
        d_left, d_right = np.abs(L_m - L_a), np.abs(L_b - L_m)
        go_l, go_r = d_left > max_step, d_right > max_step
        leaves += [d_left[~go_l], d_right[~go_r]]
        pix = np.concatenate([pix[go_l], pix[go_r]])
        t_a, t_b = np.concatenate([t_a[go_l], t_m[go_r]]), np.concatenate([t_m[go_l], t_b[go_r]])
        L_a, L_b = np.concatenate([L_a[go_l], L_m[go_r]]), np.concatenate([L_m[go_l], L_b[go_r]])
    # what is left at the depth limit stays as it is
    leaves.append(np.abs(L_b - L_a))
    unresolved += len(pix)
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
    return cat(out_p, np.int64), cat(out_t, np.int64), cat(out_i, np.float32), cat(leaves, np.float64), unresolved


@dataclass
class BoundStats:
    """|d log I| / C over every pixel-step that reaches the event simulator, after refinement."""

    C: float
    target: float  # the refinement bound, in units of C
    bin_width: float = 0.01  # histogram bin (units of C) for the 99th percentile
    hist: np.ndarray = field(default_factory=lambda: np.zeros(5001, np.int64))  # last bin: >= 50 C
    n_steps: int = 0
    above_C: int = 0
    above_target: int = 0
    max_over_C: float = 0.0
    extra_samples: int = 0
    unresolved: int = 0
    refined_steps: int = 0  # coarse pixel-steps that were bisected at least once

    def add(self, dlog: np.ndarray) -> None:
        """Count final pixel-steps with these |d log I| (log units)."""
        r = np.asarray(dlog, np.float64) / self.C
        if len(r) == 0:
            return
        self.n_steps += len(r)
        self.above_C += int((r > 1.0).sum())
        self.above_target += int((r > self.target).sum())
        self.max_over_C = max(self.max_over_C, float(r.max()))
        b = np.minimum((r / self.bin_width).astype(np.int64), len(self.hist) - 1)
        self.hist += np.bincount(b, minlength=len(self.hist))

    def summary(self, n_pixels: int) -> dict:
        """JSON-ready statistics (fractions of all final pixel-steps; p99 to one histogram bin)."""
        n = max(self.n_steps, 1)
        k = int(np.searchsorted(np.cumsum(self.hist), 0.99 * self.n_steps)) if self.n_steps else 0
        return {
            "target_over_C": self.target, "pixel_steps": self.n_steps,
            "frac_dlog_gt_C": self.above_C / n, "frac_dlog_gt_target": self.above_target / n,
            "p99_dlog_over_C": (k + 1) * self.bin_width, "max_dlog_over_C": self.max_over_C,
            "refined_pixel_steps": self.refined_steps, "extra_pixel_samples": self.extra_samples,
            "extra_samples_in_frames": self.extra_samples / max(n_pixels, 1),
            "unresolved_pixel_steps": self.unresolved, "frac_unresolved": self.unresolved / n,
        }  # fmt: skip
