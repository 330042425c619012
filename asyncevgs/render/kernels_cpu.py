"""Numba CPU kernels: front-to-back compositing, its explicit backward and the gradient reduction.

Tile binning (which Gaussians each tile lists, in depth order, and which rows of each column
block they reach) is in :mod:`asyncevgs.render.kernels_bin`.

Semantics follow gsplat 1.5.3's ``rasterize_to_pixels_3dgs`` CUDA kernels: pixel centres at
``+0.5``, ``sigma = 0.5 (a dx^2 + c dy^2) + b dx dy`` with ``(dx, dy) = mean2d - pixel``,
``alpha = min(0.999, o exp(-sigma))``, skip ``sigma < 0`` or ``alpha < 1/255``, stop (exclusive)
once the transmittance would fall to ``<= 1e-4``; the backward walks each tile's list from its last
contributing Gaussian to the front, as the CUDA backward does.

Layout: per-camera quantities are flattened to ``[C*N, ...]`` (index ``c*N + n``). A tile's pixel
state lives in flat 1-D arrays in column blocks of ``HL = 8`` pixels (one AVX2 vector), each block
row-major (see :func:`_lane`; colours as channel planes). Per Gaussian and column block that its
alpha >= 1/255 ellipse reaches, one branch-free loop runs over the block's rows that the ellipse
reaches within the block's columns (``isect_rows``, computed once in the binning; padded to an even
count: the loops are vectorised 2 x 8 lanes a step, so no scalar remainder), through views, so
that every index is provably non-negative (numba then emits no wraparound code) and each loop
writes few arrays (more defeat LLVM's vectoriser). Loop-carried counters are kept in the float
type: an int64 reduction makes LLVM pick 4-lane vectors. Parallel loops run over workers that take
tiles round robin (and, in the reduction, over Gaussians); each tile writes only its own slots, and
per-intersection gradients are reduced per Gaussian in a fixed order, so results are identical for
a given input and any thread count.

``consts`` carries ``[alpha_max, alpha_threshold, t_min, 0.5, 1.0]`` in the working dtype so that
float32 code stays float32 (numba would widen Python float literals to float64).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import types
from numba.extending import overload

from asyncevgs.fastexp import exp_half
from asyncevgs.render.kernels_bin import HL, _pad_even  # HL: pixels per column block of a tile's state

_JIT = dict(cache=True, error_model="numpy")
# No nnan/ninf: the kernels compare against thresholds and must keep IEEE semantics for those.
_FM = {"reassoc", "contract", "nsz", "arcp"}
N_FIXED = 8  # per-intersection gradient slots before the colours: xy(2), conic(3), opacity, |xy|(2)


def exp_neg(x):  # pragma: no cover - replaced by the numba overload below
    """``exp(-x)`` for ``x >= 0``; float32 gets a vectorisable approximation."""
    return math.exp(-x)


@overload(exp_neg, inline="always", jit_options={"fastmath": _FM})
def _exp_neg_overload(x):
    if x == types.float32:
        # exp(-x) = exp(-x/16)^16 with fastexp's degree-5 polynomial for exp on [-0.5, 0]
        # (relative error 1e-8 there, ~2e-6 after the squarings in float32), no table lookups or
        # bit casts, so the pixel loop vectorises. Inputs beyond 8 return exp(-8) ~ 3.4e-4 < 1/255,
        # which the alpha threshold rejects anyway.
        def impl(x):
            p = exp_half(-min(x, np.float32(8.0)) * np.float32(0.0625))
            p = p * p
            p = p * p
            p = p * p
            return p * p

        return impl

    def impl64(x):
        return math.exp(-x)

    return impl64


@nb.njit(**_JIT)
def _lane(r, col, ts):
    """Index in a tile's pixel state of pixel (row ``r``, column ``col``): column blocks of
    :data:`HL` pixels, each stored row-major (``ts`` rows), so that the rows ``r0..r1`` of one
    block are contiguous."""
    blk = col // HL
    return blk * ts * HL + r * HL + (col - blk * HL)


@nb.njit(**_JIT)
def _pixel_centres(x0, y0, ts, pxs, pys):
    """Fill ``pxs``, ``pys`` with the pixel-centre coordinates (x and y) of every lane of the tile at
    top-left pixel (x0, y0)."""
    nbk = (ts + HL - 1) // HL
    for blk in range(nbk):
        for r in range(ts):
            for l in range(HL):
                pxs[blk * ts * HL + r * HL + l] = x0 + blk * HL + l + 0.5
                pys[blk * ts * HL + r * HL + l] = y0 + r + 0.5


@nb.njit(parallel=True, fastmath=_FM, **_JIT)
def raster_fwd(
    means2d,
    conics,
    colors,
    opacities,
    backgrounds,
    use_bg,
    tile_offsets,
    flat_ids,
    isect_rows,
    width,
    height,
    ts,
    consts,
    out_colors,
    out_T,
    out_last,
    nwork,
):
    """Composite every tile front to back.

    Inputs ``[C*N, ...]``; ``tile_offsets``, ``flat_ids``, ``isect_rows`` (the rows to run per
    intersection and column block) from :func:`kernels_bin.sort_into_tiles`. Outputs
    ``out_colors`` [C, H, W, D] (background included), ``out_T`` [C, H, W] final transmittance,
    ``out_last`` [C, H, W] int32 number of list entries of the pixel's tile up to and including
    its last contributing Gaussian (0: none). ``nwork``: parallel workers (the thread count; any
    value >= 1 gives the same result).
    """
    D = colors.shape[1]
    C = out_colors.shape[0]
    tw = (width + ts - 1) // ts
    th = (height + ts - 1) // ts
    amax, athr, tmin, half, one = consts[0], consts[1], consts[2], consts[3], consts[4]
    zero = half - half
    nbk = (ts + HL - 1) // HL  # column blocks per tile
    P = nbk * ts * HL
    n_tiles = C * th * tw
    for w in nb.prange(nwork):
        # round robin over tiles: numba's omp layer splits a prange into contiguous ranges, which
        # would hand one thread the denser part of the image (54 / 46 % of the lanes on the
        # benchmark scene); each tile's result does not depend on which worker runs it. A tile's
        # state is allocated once per worker and reset per tile.
        T = np.empty(P, dtype=colors.dtype)
        acc = np.empty(D * P, dtype=colors.dtype)
        last = np.empty(P, dtype=np.int32)
        wbuf = np.empty(P, dtype=colors.dtype)
        pxs = np.empty(P, dtype=colors.dtype)
        pys = np.empty(P, dtype=colors.dtype)
        for tid in range(w, n_tiles, nwork):
            cam = tid // (th * tw)
            rem = tid - cam * th * tw
            ty = rem // tw
            tx = rem - ty * tw
            x0 = tx * ts
            y0 = ty * ts
            nrows = min(ts, height - y0)
            ncols = min(ts, width - x0)
            _pixel_centres(x0, y0, ts, pxs, pys)
            for p in range(D * P):
                acc[p] = zero
            for p in range(P):
                T[p] = -one  # pixels outside the image count as stopped
                last[p] = 0
            for r in range(nrows):
                for l in range(ncols):
                    T[_lane(r, l, ts)] = one
            n_alive = nrows * ncols
            for i in range(tile_offsets[tid], tile_offsets[tid + 1]):
                if n_alive <= 0:
                    break
                g = flat_ids[i]
                mx, my = means2d[g, 0], means2d[g, 1]
                ca, cb, cc = conics[g, 0], conics[g, 1], conics[g, 2]
                o = opacities[g]
                k1 = np.int32(i - tile_offsets[tid] + 1)
                hca = half * ca
                hcc = half * cc
                for blk in range(nbk):
                    rr = isect_rows[i, blk]  # rows b0..b1 (padded) that the ellipse reaches in this block
                    b0 = rr & 0xFFFF
                    b1 = rr >> 16
                    if b1 < b0:
                        continue
                    nq = (b1 - b0 + 1) * HL
                    # one branch-free loop over rows b0..b1 of a column block (flat views: indices from
                    # range() are provably >= 0, so numba emits no wraparound code and LLVM vectorises)
                    q0 = blk * ts * HL + b0 * HL
                    Tq = T[q0 : q0 + nq]
                    Lq = last[q0 : q0 + nq]
                    pxq = pxs[q0 : q0 + nq]
                    pyq = pys[q0 : q0 + nq]
                    nd = zero  # pixels that stop here, counted in the working float type: an int64
                    for l in range(nq):  # reduction would make LLVM pick 4-lane vectors for the loop
                        dx = mx - pxq[l]
                        dy = my - pyq[l]
                        sigma = hca * dx * dx + hcc * dy * dy + cb * dx * dy
                        alpha = min(amax, o * exp_neg(sigma))
                        Tp = Tq[l]  # negative: the pixel has stopped (|T| is its transmittance)
                        valid = (sigma >= zero) & (alpha >= athr) & (Tp > zero)
                        nT = Tp * (one - alpha)
                        fin = valid & (nT <= tmin)
                        con = valid & (nT > tmin)
                        wbuf[l] = alpha * Tp if con else zero
                        Tk = nT if con else Tp
                        Tq[l] = -Tk if fin else Tk
                        Lq[l] = k1 if con else Lq[l]
                        nd += one if fin else zero
                    n_alive -= int(nd)
                    for k in range(D):
                        col = colors[g, k]
                        kb = k * P + q0
                        accq = acc[kb : kb + nq]
                        for l in range(nq):
                            accq[l] += wbuf[l] * col
            for r in range(nrows):
                for l in range(ncols):
                    p = _lane(r, l, ts)
                    y = y0 + r
                    x = x0 + l
                    Tp = abs(T[p])
                    out_T[cam, y, x] = Tp
                    out_last[cam, y, x] = last[p]
                    for k in range(D):
                        v = acc[k * P + p]
                        if use_bg:
                            v += Tp * backgrounds[cam, k]
                        out_colors[cam, y, x, k] = v


@nb.njit(parallel=True, fastmath=_FM, **_JIT)
def raster_bwd(
    means2d,
    conics,
    colors,
    opacities,
    backgrounds,
    use_bg,
    tile_offsets,
    flat_ids,
    isect_rows,
    width,
    height,
    ts,
    consts,
    T_final,
    last_ids,
    v_colors_out,
    v_alphas_out,
    absgrad,
    isect_grads,
    nwork,
):
    """Backward of :func:`raster_fwd`: per-intersection gradients, back to front per tile.

    ``isect_grads`` [n_isect, 8 + D] receives, for each tile-sorted intersection, d/d means2d (2),
    d/d conic (3), d/d opacity, sum over pixels of |d/d means2d| (2, gsplat's absgrad) and
    d/d colour (D). ``v_colors_out`` [C, H, W, D], ``v_alphas_out`` [C, H, W]. Without
    ``absgrad`` the |d/d means2d| slots are left zero and a cheaper pixel loop runs. ``nwork`` as
    in :func:`raster_fwd`.
    """
    D = colors.shape[1]
    C = v_colors_out.shape[0]
    tw = (width + ts - 1) // ts
    th = (height + ts - 1) // ts
    amax, athr, half, one = consts[0], consts[1], consts[3], consts[4]
    zero = half - half
    nbk = (ts + HL - 1) // HL  # column blocks per tile
    P = nbk * ts * HL
    n_tiles = C * th * tw
    for w in nb.prange(nwork):
        # round robin over tiles: numba's omp layer splits a prange into contiguous ranges, which
        # would hand one thread the denser part of the image (54 / 46 % of the lanes on the
        # benchmark scene); each tile's result does not depend on which worker runs it. A tile's
        # state is allocated once per worker and reset per tile.
        T = np.empty(P, dtype=colors.dtype)
        lastp = np.empty(P, dtype=np.int32)
        vr = np.empty(D * P, dtype=colors.dtype)
        vfix = np.empty(P, dtype=colors.dtype)  # T_final * (v_alpha - <background, v_color>)
        rowlast = np.empty(nbk * ts, dtype=np.int32)
        bv = np.empty(P, dtype=colors.dtype)  # sum_k v_color_k * colour_k composited behind, per pixel
        cv_b = np.empty(P, dtype=colors.dtype)
        fac_b = np.empty(P, dtype=colors.dtype)
        ra_b = np.empty(P, dtype=colors.dtype)
        vis_b = np.empty(P, dtype=colors.dtype)
        pxs = np.empty(P, dtype=colors.dtype)
        pys = np.empty(P, dtype=colors.dtype)
        vrgb = np.empty(D, dtype=colors.dtype)
        for tid in range(w, n_tiles, nwork):
            cam = tid // (th * tw)
            rem = tid - cam * th * tw
            ty = rem // tw
            tx = rem - ty * tw
            x0 = tx * ts
            y0 = ty * ts
            nrows = min(ts, height - y0)
            ncols = min(ts, width - x0)
            start = tile_offsets[tid]
            for p in range(D * P):
                vr[p] = zero
            for p in range(P):
                T[p] = zero
                lastp[p] = 0
                vfix[p] = zero
                bv[p] = zero
            maxlast = 0
            for r in range(nrows):
                for l in range(ncols):
                    p = _lane(r, l, ts)
                    y = y0 + r
                    x = x0 + l
                    T[p] = T_final[cam, y, x]
                    lastp[p] = last_ids[cam, y, x]
                    maxlast = max(maxlast, lastp[p])
                    bgdot = zero
                    for k in range(D):
                        vr[k * P + p] = v_colors_out[cam, y, x, k]
                        if use_bg:
                            bgdot += backgrounds[cam, k] * v_colors_out[cam, y, x, k]
                    vfix[p] = T[p] * (v_alphas_out[cam, y, x] - bgdot)
            # per (column block, row): the largest last-contributor count of its pixels; the rows at
            # either end of a Gaussian's span whose pixels all stopped before it are skipped
            for q in range(nbk * ts):
                m_ = np.int32(0)
                for l in range(HL):
                    m_ = max(m_, lastp[q * HL + l])
                rowlast[q] = m_
            _pixel_centres(x0, y0, ts, pxs, pys)
            for i in range(start + maxlast, tile_offsets[tid + 1]):  # behind every pixel's last contributor
                for m in range(isect_grads.shape[1]):
                    isect_grads[i, m] = zero
            for i in range(start + maxlast - 1, start - 1, -1):
                g = flat_ids[i]
                mx, my = means2d[g, 0], means2d[g, 1]
                ca, cb, cc = conics[g, 0], conics[g, 1], conics[g, 2]
                o = opacities[g]
                k1 = np.int32(i - start + 1)
                for k in range(D):
                    vrgb[k] = zero
                gx_s = zero
                gy_s = zero
                va_s = zero
                vb_s = zero
                vc_s = zero
                vo_s = zero
                ax_s = zero
                ay_s = zero
                sx_s = zero
                sy_s = zero
                for blk in range(nbk):
                    rr = isect_rows[i, blk]  # as in raster_fwd, then trimmed to rows not all stopped before
                    b0 = rr & 0xFFFF
                    b1 = rr >> 16
                    while b0 <= b1 and rowlast[blk * ts + b0] < k1:
                        b0 += 1
                    while b1 >= b0 and rowlast[blk * ts + b1] < k1:
                        b1 -= 1
                    if b1 < b0:
                        continue
                    b0, b1 = _pad_even(b0, b1, ts)
                    nq = (b1 - b0 + 1) * HL
                    # flat views over rows b0..b1 of a column block, as in raster_fwd
                    q0 = blk * ts * HL + b0 * HL
                    Tq = T[q0 : q0 + nq]
                    Lq = lastp[q0 : q0 + nq]
                    Fq = vfix[q0 : q0 + nq]
                    pxq = pxs[q0 : q0 + nq]
                    pyq = pys[q0 : q0 + nq]
                    hca = half * ca
                    hcc = half * cc
                    for l in range(nq):
                        dx = mx - pxq[l]
                        dy = my - pyq[l]
                        sigma = hca * dx * dx + hcc * dy * dy + cb * dx * dy
                        vis = exp_neg(sigma)
                        alpha = min(amax, o * vis)
                        valid = (sigma >= zero) & (alpha >= athr) & (k1 <= Lq[l])
                        ra = one / (one - alpha)
                        fac_b[l] = alpha * (Tq[l] * ra) if valid else zero
                        ra_b[l] = ra if valid else zero  # 0 marks pixels this Gaussian does not touch
                        vis_b[l] = vis if (valid & (o * vis <= amax)) else zero
                    ck = colors[g, 0]  # channel 0 starts <colour, v_color> per pixel in cv_b
                    vrq = vr[q0 : q0 + nq]
                    s = zero
                    for l in range(nq):
                        v = vrq[l]
                        s += fac_b[l] * v
                        cv_b[l] = ck * v
                    vrgb[0] += s
                    for k in range(1, D):
                        ck = colors[g, k]
                        kb = k * P + q0
                        vrq = vr[kb : kb + nq]
                        s = zero
                        for l in range(nq):
                            v = vrq[l]
                            s += fac_b[l] * v
                            cv_b[l] += ck * v
                        vrgb[k] += s
                    bvq = bv[q0 : q0 + nq]
                    if absgrad:
                        for l in range(nq):
                            dx = mx - pxq[l]
                            dy = my - pyq[l]
                            rab = ra_b[l]
                            cv = cv_b[l]
                            # d/d alpha: Tn is the transmittance in front of this Gaussian on touched
                            # pixels (T is brought forward here, not in the first loop: fewer arrays
                            # written per loop vectorise better); bv the v_color-weighted colour
                            # composited behind it
                            touched = rab > zero
                            Tn = Tq[l] * rab if touched else Tq[l]
                            Tq[l] = Tn
                            va = Fq[l] * rab + cv * Tn * np.float32(touched) - bvq[l] * rab
                            bvq[l] += fac_b[l] * cv
                            vsig = -o * vis_b[l] * va
                            va_s += half * vsig * dx * dx
                            vb_s += vsig * dx * dy
                            vc_s += half * vsig * dy * dy
                            gx = vsig * (ca * dx + cb * dy)
                            gy = vsig * (cb * dx + cc * dy)
                            gx_s += gx
                            gy_s += gy
                            ax_s += abs(gx)
                            ay_s += abs(gy)
                            vo_s += vis_b[l] * va
                    else:
                        # same sums without the per-pixel |d/d means2d|: d/d means2d = conic @ sum vsig d
                        for l in range(nq):
                            dx = mx - pxq[l]
                            dy = my - pyq[l]
                            rab = ra_b[l]
                            cv = cv_b[l]
                            touched = rab > zero
                            Tn = Tq[l] * rab if touched else Tq[l]
                            Tq[l] = Tn
                            va = Fq[l] * rab + cv * Tn * np.float32(touched) - bvq[l] * rab
                            bvq[l] += fac_b[l] * cv
                            vsig = -o * vis_b[l] * va
                            tx_ = vsig * dx
                            ty_ = vsig * dy
                            va_s += half * tx_ * dx
                            vb_s += tx_ * dy
                            vc_s += half * ty_ * dy
                            sx_s += tx_
                            sy_s += ty_
                            vo_s += vis_b[l] * va
                isect_grads[i, 0] = gx_s + ca * sx_s + cb * sy_s
                isect_grads[i, 1] = gy_s + cb * sx_s + cc * sy_s
                isect_grads[i, 2] = va_s
                isect_grads[i, 3] = vb_s
                isect_grads[i, 4] = vc_s
                isect_grads[i, 5] = vo_s
                isect_grads[i, 6] = ax_s
                isect_grads[i, 7] = ay_s
                for k in range(D):
                    isect_grads[i, N_FIXED + k] = vrgb[k]


@nb.njit(parallel=True, **_JIT)
def reduce_isect_grads(isect_grads, isect_pos, gstart, v_means2d, v_conics, v_opac, v_abs, v_colors):
    """Sum each Gaussian's per-intersection gradients (fixed order) straight into the per-Gaussian
    outputs ``v_means2d`` [C*N, 2], ``v_conics`` [C*N, 3], ``v_opac`` [C*N], ``v_abs`` [C*N, 2]
    and ``v_colors`` [C*N, D] (the layout of :func:`raster_bwd`'s slots)."""
    D = isect_grads.shape[1] - N_FIXED
    for g in nb.prange(v_opac.shape[0]):
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = isect_grads.dtype.type(0.0)  # working dtype
        if D == 3:  # RGB: colour sums in registers too (same order of additions)
            b0 = b1 = b2 = isect_grads.dtype.type(0.0)
            for k in range(gstart[g], gstart[g + 1]):
                pos = isect_pos[k]
                a0 += isect_grads[pos, 0]
                a1 += isect_grads[pos, 1]
                a2 += isect_grads[pos, 2]
                a3 += isect_grads[pos, 3]
                a4 += isect_grads[pos, 4]
                a5 += isect_grads[pos, 5]
                a6 += isect_grads[pos, 6]
                a7 += isect_grads[pos, 7]
                b0 += isect_grads[pos, N_FIXED]
                b1 += isect_grads[pos, N_FIXED + 1]
                b2 += isect_grads[pos, N_FIXED + 2]
            v_colors[g, 0] = b0
            v_colors[g, 1] = b1
            v_colors[g, 2] = b2
            v_means2d[g, 0] = a0
            v_means2d[g, 1] = a1
            v_conics[g, 0] = a2
            v_conics[g, 1] = a3
            v_conics[g, 2] = a4
            v_opac[g] = a5
            v_abs[g, 0] = a6
            v_abs[g, 1] = a7
            continue
        for m in range(D):
            v_colors[g, m] = 0.0
        for k in range(gstart[g], gstart[g + 1]):
            pos = isect_pos[k]
            a0 += isect_grads[pos, 0]
            a1 += isect_grads[pos, 1]
            a2 += isect_grads[pos, 2]
            a3 += isect_grads[pos, 3]
            a4 += isect_grads[pos, 4]
            a5 += isect_grads[pos, 5]
            a6 += isect_grads[pos, 6]
            a7 += isect_grads[pos, 7]
            for m in range(D):
                v_colors[g, m] += isect_grads[pos, N_FIXED + m]
        v_means2d[g, 0] = a0
        v_means2d[g, 1] = a1
        v_conics[g, 0] = a2
        v_conics[g, 1] = a3
        v_conics[g, 2] = a4
        v_opac[g] = a5
        v_abs[g, 0] = a6
        v_abs[g, 1] = a7
