"""Exact ray casting of textured primitives (parallelograms, axis-aligned boxes, spheres), numba.

Independent of the Gaussian rasterizer on purpose (no inverse crime). Output is linear radiance:
``albedo(texture, linear) * tint * (ambient + diffuse * max(0, n . l))`` with one directional light,
no shadows. Anti-aliasing: ``ss x ss`` stratified samples per pixel plus trilinear mip-mapping of the
textures with an analytic footprint (distance / focal / |cos| of the hit), so thin lines and text do
not alias or sparkle under motion (which would fire spurious events).

What it renders (primitives, textures) is described in ``asyncevgs.synth.geometry``. Cameras follow
CONVENTIONS.md: OpenCV pinhole, ``K`` in pixels with pixel centres at ``i + 0.5``, ``camera_from_world`` 4x4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from asyncevgs.errors import InputError, check_shape
from asyncevgs.synth.geometry import BOX, NPARAM, QUAD, SPHERE, Geometry, TextureAtlas, Vec3

# the scene description (Geometry, TextureAtlas) lives in geometry.py and stays importable from here
__all__ = ["BOX", "NPARAM", "QUAD", "SPHERE", "Geometry", "Lighting", "Renderer", "TextureAtlas", "Vec3", "available_cores"]


@numba.njit(cache=True, inline="always", fastmath=True)
def _bilinear(texels, off, size, u, v, out):
    """Wrapped (tiling) bilinear lookup at texture coordinates (u, v), in repeats; writes rgb into out[0:3]."""
    x = (u - np.floor(u)) * size - 0.5
    y = (v - np.floor(v)) * size - 0.5
    x0 = int(np.floor(x))
    y0 = int(np.floor(y))
    fx = x - x0
    fy = y - y0
    x0 %= size
    y0 %= size
    x1 = (x0 + 1) % size
    y1 = (y0 + 1) % size
    for c in range(3):
        a = texels[off + (y0 * size + x0) * 3 + c]
        b = texels[off + (y0 * size + x1) * 3 + c]
        cc = texels[off + (y1 * size + x0) * 3 + c]
        d = texels[off + (y1 * size + x1) * 3 + c]
        out[c] = (a * (1 - fx) + b * fx) * (1 - fy) + (cc * (1 - fx) + d * fx) * fy


@numba.njit(cache=True, inline="always", fastmath=True)
def _intersect(px, py, fx, fy, cx, cy, Rwc, C, active, na, bbox, kind, params, uvscale):
    """Closest hit of the ray through image point (px, py) among the ``na`` active primitives.

    Returns (depth z, primitive or -1, texture u, v, normal x, y, z facing the ray, ray dx, dy, dz, |d|)."""
    dcx = (px - cx) / fx
    dcy = (py - cy) / fy
    # world direction R^T d_cam, not normalised: the ray parameter t is then the camera depth z
    dx = Rwc[0, 0] * dcx + Rwc[0, 1] * dcy + Rwc[0, 2]
    dy = Rwc[1, 0] * dcx + Rwc[1, 1] * dcy + Rwc[1, 2]
    dz = Rwc[2, 0] * dcx + Rwc[2, 1] * dcy + Rwc[2, 2]
    dnorm = np.sqrt(dx * dx + dy * dy + dz * dz)
    # inverse direction for the slab tests (inf for axis-parallel rays; handled there)
    ix = 1.0 / dx if abs(dx) >= 1e-15 else 0.0
    iy = 1.0 / dy if abs(dy) >= 1e-15 else 0.0
    iz = 1.0 / dz if abs(dz) >= 1e-15 else 0.0
    best = 1e30
    hit = -1
    hu = 0.0
    hv = 0.0
    nx = 0.0
    ny = 0.0
    nz = 0.0
    for ka in range(na):
        k = active[ka]
        if px < bbox[k, 0] or px > bbox[k, 1]:
            continue
        q = params[k]
        if kind[k] == 0:
            den = dx * q[3] + dy * q[4] + dz * q[5]
            if abs(den) < 1e-12:
                continue
            t = ((q[0] - C[0]) * q[3] + (q[1] - C[1]) * q[4] + (q[2] - C[2]) * q[5]) / den
            if t <= 1e-6 or t >= best:
                continue
            rx = C[0] + t * dx - q[0]
            ry = C[1] + t * dy - q[1]
            rz = C[2] + t * dz - q[2]
            a = rx * q[6] + ry * q[7] + rz * q[8]
            b = rx * q[9] + ry * q[10] + rz * q[11]
            if a < 0.0 or a > 1.0 or b < 0.0 or b > 1.0:
                continue
            best = t
            hit = k
            hu = a * uvscale[k, 0]
            hv = b * uvscale[k, 1]
            s = -1.0 if den > 0 else 1.0
            nx = s * q[3]
            ny = s * q[4]
            nz = s * q[5]
        elif kind[k] == 1:
            t0 = -1e30
            t1 = 1e30
            ax = -1
            ok = True
            for d_ in range(3):
                dd = dx if d_ == 0 else (dy if d_ == 1 else dz)
                if abs(dd) < 1e-15:
                    if C[d_] < q[d_] or C[d_] > q[3 + d_]:
                        ok = False
                        break
                    continue
                inv = ix if d_ == 0 else (iy if d_ == 1 else iz)
                ta = (q[d_] - C[d_]) * inv
                tb = (q[3 + d_] - C[d_]) * inv
                if ta > tb:
                    ta, tb = tb, ta
                if ta > t0:
                    t0 = ta
                    ax = d_
                if tb < t1:
                    t1 = tb
            if not ok or t0 > t1 or t0 <= 1e-6 or t0 >= best or ax < 0:
                continue
            best = t0
            hit = k
            dd = dx if ax == 0 else (dy if ax == 1 else dz)
            nx = 0.0
            ny = 0.0
            nz = 0.0
            sg = -1.0 if dd > 0 else 1.0
            if ax == 0:
                nx = sg
            elif ax == 1:
                ny = sg
            else:
                nz = sg
            a0 = (ax + 1) % 3
            a1 = (ax + 2) % 3
            pa = C[a0] + t0 * (dx if a0 == 0 else (dy if a0 == 1 else dz))
            pb = C[a1] + t0 * (dx if a1 == 0 else (dy if a1 == 1 else dz))
            hu = (pa - q[a0]) * uvscale[k, 0]
            hv = (pb - q[a1]) * uvscale[k, 1]
        else:
            ox = C[0] - q[0]
            oy = C[1] - q[1]
            oz = C[2] - q[2]
            aa = dx * dx + dy * dy + dz * dz
            bb = ox * dx + oy * dy + oz * dz
            cc = ox * ox + oy * oy + oz * oz - q[3] * q[3]
            disc = bb * bb - aa * cc
            if disc < 0:
                continue
            t = (-bb - np.sqrt(disc)) / aa
            if t <= 1e-6 or t >= best:
                continue
            best = t
            hit = k
            nx = (ox + t * dx) / q[3]
            ny = (oy + t * dy) / q[3]
            nz = (oz + t * dz) / q[3]
            hu = (np.arctan2(nx, nz) / (2 * np.pi) + 0.5) * uvscale[k, 0]
            hv = np.arccos(min(1.0, max(-1.0, -ny))) / np.pi * uvscale[k, 1]
    return best, hit, hu, hv, nx, ny, nz, dx, dy, dz, dnorm


@numba.njit(cache=True, inline="always", fastmath=True)
def _sample(
    px, py, foot_ss, fx, fy, cx, cy, Rwc, C, active, na, bbox,
    kind, params, uvscale, density, tex, tint, texels, offsets, sizes, light, ambient, diffuse, background, tmp, tmp2,
):  # fmt: skip
    """Trace one ray through image point (px, py); returns (r, g, b, depth z, primitive or -1).

    ``foot_ss``: the ray stands for 1/foot_ss of the pixel's width (sets the mip footprint)."""
    best, hit, hu, hv, nx, ny, nz, dx, dy, dz, dnorm = _intersect(
        px, py, fx, fy, cx, cy, Rwc, C, active, na, bbox, kind, params, uvscale
    )
    r, g, b_ = _shade(best, hit, hu, hv, nx, ny, nz, dx, dy, dz, dnorm, foot_ss, fx, density, tex, tint, texels, offsets,
                      sizes, light, ambient, diffuse, background, tmp, tmp2)  # fmt: skip
    return r, g, b_, (best if hit >= 0 else 0.0), hit


@numba.njit(cache=True, inline="always", fastmath=True)
def _shade(
    best, hit, hu, hv, nx, ny, nz, dx, dy, dz, dnorm, foot_ss, fx, density, tex, tint, texels, offsets, sizes, light,
    ambient, diffuse, background, tmp, tmp2,
):  # fmt: skip
    """Linear radiance (r, g, b) of a hit from :func:`_intersect` (background where ``hit < 0``)."""
    L = sizes.shape[0]
    if hit < 0:
        return background[0], background[1], background[2]
    # trilinear mip lookup: level from the texel footprint of this ray on the surface
    cosang = abs(nx * dx + ny * dy + nz * dz) / dnorm
    foot = sizes[0] * density[hit] * best * dnorm / (fx * foot_ss * max(cosang, 0.15))
    lev = np.log2(max(foot, 1e-6))
    lev = min(max(lev, 0.0), L - 1.0)
    l0 = int(lev)
    l1 = min(l0 + 1, L - 1)
    w1 = lev - l0
    ti = tex[hit]
    _bilinear(texels, offsets[ti, l0], sizes[l0], hu, hv, tmp)
    if l1 != l0 and w1 > 1e-4:
        _bilinear(texels, offsets[ti, l1], sizes[l1], hu, hv, tmp2)
    else:  # magnified (level 0) or coarsest level: one lookup
        w1 = 0.0
        tmp2[0] = tmp[0]
        tmp2[1] = tmp[1]
        tmp2[2] = tmp[2]
    shade = ambient + diffuse * max(0.0, nx * light[0] + ny * light[1] + nz * light[2])
    r = ((1 - w1) * tmp[0] + w1 * tmp2[0]) * tint[hit, 0] * shade
    g = ((1 - w1) * tmp[1] + w1 * tmp2[1]) * tint[hit, 1] * shade
    b_ = ((1 - w1) * tmp[2] + w1 * tmp2[2]) * tint[hit, 2] * shade
    return r, g, b_


@numba.njit(cache=True, inline="always", fastmath=True)
def _supersample(
    x, y, ss, jx, jy, fx, fy, cx, cy, Rwc, C, active, na, bbox,
    kind, params, uvscale, density, tex, tint, texels, offsets, sizes, light, ambient, diffuse, background, tmp, tmp2,
):  # fmt: skip
    """Mean radiance of ``ss x ss`` rays over pixel (x, y) (jitter jx, jy in [0, 1)); returns (r, g, b,
    depth of the first ray). One function for the full-frame and the per-pixel kernels (refine.py), so
    both give bit-identical values."""
    acc0 = 0.0
    acc1 = 0.0
    acc2 = 0.0
    dep0 = 0.0
    inv_ss = 1.0 / ss
    for si in range(ss):
        for sj in range(ss):
            r, g, b, dep, hit = _sample(
                x + (sj + jx) * inv_ss, y + (si + jy) * inv_ss, float(ss), fx, fy, cx, cy, Rwc, C, active, na,
                bbox, kind, params, uvscale, density, tex, tint, texels, offsets, sizes, light, ambient,
                diffuse, background, tmp, tmp2,
            )  # fmt: skip
            if si == 0 and sj == 0:
                dep0 = dep
            acc0 += r
            acc1 += g
            acc2 += b
    norm = 1.0 / (ss * ss)
    return acc0 * norm, acc1 * norm, acc2 * norm, dep0


@numba.njit(cache=True, inline="always")
def _row_active(bbox, y0, y1, active):
    """Indices of primitives whose screen box meets rows [y0, y1] (culling: most books of a shelf do not)."""
    na = 0
    for k in range(bbox.shape[0]):
        if bbox[k, 2] <= y1 and bbox[k, 3] >= y0:
            active[na] = k
            na += 1
    return na


@numba.njit(cache=True, nogil=True, fastmath=True)
def _render_kernel(
    H, W, fx, fy, cx, cy, Rwc, C, ss, jx, jy, adaptive, bbox,
    kind, params, uvscale, density, tex, tint,
    texels, offsets, sizes,
    light, ambient, diffuse, background,
    out_rgb, out_depth,
):  # fmt: skip
    """ss x ss stratified samples per pixel; with ``adaptive``, one centre sample per pixel (mip footprint of
    the whole pixel) and the ss x ss grid only where the hit primitive differs from a 4-neighbour's."""
    P = kind.shape[0]
    ids = np.full((H, W), -2, np.int64)
    if adaptive:
        for i in range(H):
            tmp = np.empty(3)
            tmp2 = np.empty(3)
            active = np.empty(P, np.int64)
            na = _row_active(bbox, i, i + 1, active)
            for j in range(W):
                r, g, b, dep, hit = _sample(
                    j + 0.5, i + 0.5, 1.0, fx, fy, cx, cy, Rwc, C, active, na, bbox, kind, params, uvscale, density,
                    tex, tint, texels, offsets, sizes, light, ambient, diffuse, background, tmp, tmp2,
                )  # fmt: skip
                out_rgb[i, j, 0] = r
                out_rgb[i, j, 1] = g
                out_rgb[i, j, 2] = b
                out_depth[i, j] = dep
                ids[i, j] = hit
    for i in range(H):
        tmp = np.empty(3)
        tmp2 = np.empty(3)
        active = np.empty(P, np.int64)
        na = _row_active(bbox, i, i + 1, active)
        for j in range(W):
            if adaptive:
                c = ids[i, j]
                edge = (
                    (i > 0 and ids[i - 1, j] != c) or (i + 1 < H and ids[i + 1, j] != c)
                    or (j > 0 and ids[i, j - 1] != c) or (j + 1 < W and ids[i, j + 1] != c)
                )  # fmt: skip
                if not edge:
                    continue
            r, g, b, dep0 = _supersample(
                j, i, ss, jx, jy, fx, fy, cx, cy, Rwc, C, active, na, bbox, kind, params, uvscale, density, tex, tint,
                texels, offsets, sizes, light, ambient, diffuse, background, tmp, tmp2,
            )  # fmt: skip
            out_rgb[i, j, 0] = r
            out_rgb[i, j, 1] = g
            out_rgb[i, j, 2] = b
            if not adaptive:
                out_depth[i, j] = dep0


def _world_corners(kind: np.ndarray, params: np.ndarray) -> np.ndarray:
    """The 8 corners of each primitive's world-space AABB, [P, 8, 3]."""
    out = np.zeros((len(kind), 8, 3))
    for k, (kd, q) in enumerate(zip(kind, params)):
        if kd == QUAD:
            o = q[0:3]
            # recover the edges from the dual basis: u, v are the columns of inv([A; B; n]) for (a, b) axes
            M = np.linalg.inv(np.stack([q[6:9], q[9:12], q[3:6]]))
            u, v = M[:, 0], M[:, 1]
            pts = np.stack([o, o + u, o + v, o + u + v])
            lo, hi = pts.min(0), pts.max(0)
        elif kd == BOX:
            lo, hi = q[0:3], q[3:6]
        else:
            lo, hi = q[0:3] - q[3], q[0:3] + q[3]
        for c in range(8):
            out[k, c] = [hi[0] if c & 1 else lo[0], hi[1] if c & 2 else lo[1], hi[2] if c & 4 else lo[2]]
    return out


@dataclass
class Lighting:
    """One directional light plus ambient; radiance = albedo * (ambient + diffuse * max(0, n . l))."""

    direction: tuple[float, float, float] = (0.3, -0.8, -0.5)  # towards the light, world frame (normalised on use)
    ambient: float = 0.35  # ambient term
    diffuse: float = 0.65  # diffuse term
    background: tuple[float, float, float] = (0.55, 0.65, 0.8)  # radiance of rays that hit nothing


class Renderer:
    """Holds a scene (geometry, textures, lighting) and renders views of it."""

    def __init__(self, geometry: Geometry, atlas: TextureAtlas, lighting: Lighting | None = None):
        self.geo = geometry.arrays()
        self.atlas = atlas
        self.lighting = lighting or Lighting()
        ld = np.asarray(self.lighting.direction, np.float64)
        self._light = ld / np.linalg.norm(ld)
        self._corners = _world_corners(*self.geo[:2])  # [P, 8, 3]

    def _screen_bboxes(self, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, height: int) -> np.ndarray:
        """Conservative pixel bounding boxes [P, 4] (x0, x1, y0, y1) of every primitive; empty if behind.

        Projected corners of each primitive's world AABB bound its image (the shape lies in their convex
        hull); a box that straddles the camera plane gets the whole image."""
        pc = self._corners @ R.T + t  # [P, 8, 3]
        z = pc[..., 2]
        zc = np.maximum(z, 1e-9)
        u = K[0, 0] * pc[..., 0] / zc + K[0, 2]
        v = K[1, 1] * pc[..., 1] / zc + K[1, 2]
        bb = np.stack([u.min(1) - 1, u.max(1) + 1, v.min(1) - 1, v.max(1) + 1], 1)
        straddle = (z <= 1e-6).any(1)
        bb[straddle] = (-1e9, 1e9, -1e9, 1e9)
        behind = (z <= 1e-6).all(1)
        bb[behind] = (1.0, -1.0, 1.0, -1.0)
        return np.ascontiguousarray(bb)

    def render(
        self, K: np.ndarray, camera_from_world: np.ndarray, width: int, height: int, ss: int = 2,
        jitter: tuple[float, float] = (0.5, 0.5), adaptive: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Render one view: (rgb [H, W, 3] float32 linear radiance, depth [H, W] float32, 0 = no hit).

        ``ss`` x ``ss`` stratified samples per pixel at offsets ``(k + jitter) / ss`` within the pixel;
        depth is the camera z of the first sample. ``adaptive``: one sample at the pixel centre (textures
        filtered over the whole pixel by the mip map) and the ss x ss grid only at geometric edges, where
        the hit primitive changes; depth then comes from the centre sample."""
        check_shape("K", K, (3, 3))
        check_shape("camera_from_world", camera_from_world, (4, 4))
        if ss < 1:
            raise InputError(f"render: ss must be >= 1, got {ss}")
        R = np.ascontiguousarray(camera_from_world[:3, :3], np.float64)
        t = np.asarray(camera_from_world[:3, 3], np.float64)
        Rwc = np.ascontiguousarray(R.T)
        C = -Rwc @ t
        bbox = self._screen_bboxes(K, R, t, width, height)
        rgb = np.empty((height, width, 3), np.float32)
        depth = np.empty((height, width), np.float32)
        lt = self.lighting
        _render_kernel(
            int(height), int(width), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), Rwc, C,
            int(ss), float(jitter[0]), float(jitter[1]), bool(adaptive), bbox, *self.geo,
            self.atlas.texels, self.atlas.offsets, self.atlas.sizes,
            self._light, float(lt.ambient), float(lt.diffuse), np.asarray(lt.background, np.float64), rgb, depth,
        )  # fmt: skip
        # depth along the unnormalised ray = camera z, as the direction has z = 1 in the camera frame
        return rgb, depth

    def render_many(self, views: list[dict], threads: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
        """Render ``views`` (each a dict of :meth:`render` keyword arguments) on ``threads`` threads
        (0: one per available core); results in order, identical to calling render one by one."""
        n = threads or available_cores()
        if n <= 1 or len(views) <= 1:
            return [self.render(**v) for v in views]
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=min(n, len(views))) as ex:
            return list(ex.map(lambda v: self.render(**v), views))


def available_cores() -> int:
    """CPU cores this process may run on."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1
