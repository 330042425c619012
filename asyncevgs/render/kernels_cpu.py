"""Numba CPU kernels: tile binning, front-to-back compositing and its explicit backward.

Semantics follow gsplat 1.5.3's ``rasterize_to_pixels_3dgs`` CUDA kernels: pixel centres at
``+0.5``, ``sigma = 0.5 (a dx^2 + c dy^2) + b dx dy`` with ``(dx, dy) = mean2d - pixel``,
``alpha = min(0.999, o exp(-sigma))``, skip ``sigma < 0`` or ``alpha < 1/255``, stop (exclusive)
once the transmittance would fall to ``<= 1e-4``; the backward walks each tile's list from its last
contributing Gaussian to the front, as the CUDA backward does.

Layout: per-camera quantities are flattened to ``[C*N, ...]`` (index ``c*N + n``). A tile's pixel
state lives in flat 1-D arrays in column blocks of ``HL = 8`` pixels (one AVX2 vector), each block
row-major (see :func:`_lane`; colours as channel planes). Per Gaussian and column block that its
alpha >= 1/255 ellipse can reach, one branch-free loop runs over the block's rows the ellipse can
reach (padded to an even count: the loops are vectorised 2 x 8 lanes a step, so no scalar
remainder), through views, so that every index is provably non-negative (numba then emits no
wraparound code) and each loop writes few arrays (more defeat LLVM's vectoriser). Loop-carried
counters are kept in the float type: an int64 reduction makes LLVM pick 4-lane vectors. Parallel loops
run over tiles (and, in the reductions, over Gaussians); each iteration writes only its own slots,
and per-intersection gradients are reduced per Gaussian in a fixed order, so results are
deterministic for a given input and thread count alike.

``consts`` carries ``[alpha_max, alpha_threshold, t_min, 0.5, 1.0]`` in the working dtype so that
float32 code stays float32 (numba would widen Python float literals to float64).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import types
from numba.extending import overload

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
        # exp(-x) = exp(-x/16)^16 with a degree-5 near-minimax polynomial for exp on [-0.5, 0]
        # (relative error 1e-8 there, ~2e-6 after the squarings in float32), no table lookups or
        # bit casts, so the pixel loop vectorises. Inputs beyond 8 return exp(-8) ~ 3.4e-4 < 1/255,
        # which the alpha threshold rejects anyway.
        def impl(x):
            y = -min(x, np.float32(8.0)) * np.float32(0.0625)
            p = np.float32(0.006473124317816126)
            p = p * y + np.float32(0.040642448749591734)
            p = p * y + np.float32(0.16639898291505012)
            p = p * y + np.float32(0.4999677882169052)
            p = p * y + np.float32(0.9999985558489021)
            p = p * y + np.float32(0.9999999892354032)
            p = p * p
            p = p * p
            p = p * p
            return p * p

        return impl

    def impl64(x):
        return math.exp(-x)

    return impl64


@nb.njit(**_JIT)
def _ellipse_row_xrange(mx, my, a, b, c, s_thr, y_lo, y_hi):
    """x-extent of ``{sigma <= s_thr}`` over pixel-centre rows ``y in [y_lo, y_hi]``.

    Returns ``(x_left, x_right)``; empty when ``x_left > x_right``. Works in float64.
    """
    det = a * c - b * b
    if det <= 0.0 or s_thr <= 0.0 or a <= 0.0 or c <= 0.0:
        return 1.0, -1.0
    ymax = math.sqrt(2.0 * a * s_thr / det)
    d0 = max(y_lo - my, -ymax)
    d1 = min(y_hi - my, ymax)
    if d0 > d1:
        return 1.0, -1.0
    xmax = math.sqrt(2.0 * c * s_thr / det)
    dyr = -b / c * xmax  # row of the rightmost point; the leftmost is at -dyr
    if d0 <= dyr <= d1:
        right = xmax
    else:
        d = d0 if dyr < d0 else d1
        right = (-b * d + math.sqrt(max(0.0, 2.0 * a * s_thr - det * d * d))) / a
    if d0 <= -dyr <= d1:
        left = -xmax
    else:
        d = d0 if -dyr < d0 else d1
        left = (-b * d - math.sqrt(max(0.0, 2.0 * a * s_thr - det * d * d))) / a
    return mx + left, mx + right


@nb.njit(**_JIT)
def _s_thr(opacity):
    """Culling bound on sigma (alpha >= 1/255 needs sigma <= ln(255 o)), with float32 slack."""
    if opacity <= 0.0:
        return -1.0
    return math.log(255.0 * opacity) * 1.001 + 1e-3


@nb.njit(**_JIT)
def _tile_cols(mx, my, a, b, c, s_thr, ty, ts, width, height, tw, bx0, bx1):
    """Tile columns ``[t0, t1]`` of tile row ``ty`` that the ellipse touches (t0 > t1: none)."""
    y_lo = ty * ts + 0.5
    y_hi = min(ty * ts + ts, height) - 0.5
    xl, xr = _ellipse_row_xrange(mx, my, a, b, c, s_thr, y_lo, y_hi)
    if xl > xr:
        return 1, 0
    j0 = max(0, math.ceil(xl - 0.5))
    j1 = min(width - 1, math.floor(xr - 0.5))
    if j0 > j1:
        return 1, 0
    return max(j0 // ts, bx0), min(j1 // ts, bx1)


@nb.njit(**_JIT)
def _gauss_box(mx, my, rx, ry, ts, tw, th):
    """gsplat's tile rectangle of a Gaussian: ``[x0, x1) x [y0, y1)`` in tiles."""
    gx, gy = mx / ts, my / ts
    rtx, rty = rx / ts, ry / ts
    x0 = min(max(0, math.floor(gx - rtx)), tw)
    x1 = min(max(0, math.ceil(gx + rtx)), tw)
    y0 = min(max(0, math.floor(gy - rty)), th)
    y1 = min(max(0, math.ceil(gy + rty)), th)
    return x0, x1, y0, y1


@nb.njit(parallel=True, **_JIT)
def box_sizes(means2d, radii, ts, width, height, caps):
    """Per-Gaussian size (tiles) of gsplat's tile rectangle: room for :func:`list_tiles`."""
    tw = (width + ts - 1) // ts
    th = (height + ts - 1) // ts
    for g in nb.prange(means2d.shape[0]):
        caps[g] = 0
        if radii[g, 0] <= 0 or radii[g, 1] <= 0:
            continue
        x0, x1, y0, y1 = _gauss_box(np.float64(means2d[g, 0]), np.float64(means2d[g, 1]), radii[g, 0], radii[g, 1],
                                    ts, tw, th)
        caps[g] = (x1 - x0) * (y1 - y0)


@nb.njit(parallel=True, **_JIT)
def list_tiles(means2d, conics, opacities, radii, ts, width, height, N, bstart, scratch, counts, ext):
    """One pass: each Gaussian's touched tiles (gsplat's box intersected with the exact ellipse;
    global id ``cam * n_tiles + tile``) go to ``scratch[bstart[g]:]``, their number to ``counts[g]``,
    its ellipse extents (see :func:`_extent`) to ``ext[g]``."""
    tw = (width + ts - 1) // ts
    th = (height + ts - 1) // ts
    for g in nb.prange(means2d.shape[0]):
        counts[g] = 0
        ext[g, 0] = -1.0
        ext[g, 1] = -1.0
        if radii[g, 0] <= 0 or radii[g, 1] <= 0:
            continue
        cam = g // N
        mx, my = np.float64(means2d[g, 0]), np.float64(means2d[g, 1])
        a, b, c = np.float64(conics[g, 0]), np.float64(conics[g, 1]), np.float64(conics[g, 2])
        s = _s_thr(np.float64(opacities[g]))
        ext[g, 0], ext[g, 1] = _extent(a, b, c, s)
        x0, x1, y0, y1 = _gauss_box(mx, my, radii[g, 0], radii[g, 1], ts, tw, th)
        k = bstart[g]
        for ty in range(y0, y1):
            t0, t1 = _tile_cols(mx, my, a, b, c, s, ty, ts, width, height, tw, x0, x1 - 1)
            for tx in range(t0, t1 + 1):
                scratch[k] = cam * tw * th + ty * tw + tx
                k += 1
        counts[g] = k - bstart[g]


@nb.njit(parallel=True, **_JIT)
def compact_tiles(scratch, bstart, counts, gstart, g_tiles):
    """Move each Gaussian's tiles from its box slots to ``g_tiles[gstart[g]:gstart[g+1]]``."""
    for g in nb.prange(counts.shape[0]):
        b0 = bstart[g]
        k0 = gstart[g]
        for j in range(counts[g]):
            g_tiles[k0 + j] = scratch[b0 + j]


@nb.njit(**_JIT)
def depth_order(depth_bits, counts, C, N):
    """Flat ids ``c*N + n`` of the Gaussians with ``counts > 0``, by camera, then float32 depth
    (``depth_bits``: the depths' bit patterns as uint32), ties by id: an LSD radix sort (3 stable
    passes of 11, 11, 10 bits), the same order as numpy's stable argsort of the depths."""
    n_vis = 0
    for g in range(C * N):
        if counts[g] > 0:
            n_vis += 1
    out = np.empty(n_vis, dtype=np.int64)
    keys = np.empty(n_vis, dtype=np.uint32)
    ids = np.empty(n_vis, dtype=np.int64)
    keys2 = np.empty(n_vis, dtype=np.uint32)
    ids2 = np.empty(n_vis, dtype=np.int64)
    hist = np.empty(2048, dtype=np.int64)
    o = 0
    for c in range(C):
        m = 0
        for n in range(N):
            g = c * N + n
            if counts[g] > 0:
                u = depth_bits[g]
                if u == np.uint32(0x80000000):  # -0.0 ties with +0.0
                    u = np.uint32(0)
                # order-preserving map of IEEE floats to unsigned ints
                if u >= np.uint32(0x80000000):
                    u = ~u
                else:
                    u = u | np.uint32(0x80000000)
                keys[m] = u
                ids[m] = g
                m += 1
        for sh, nbits in ((0, 11), (11, 11), (22, 10)):
            mask = np.uint32((1 << nbits) - 1)
            hist[:] = 0
            for j in range(m):
                hist[(keys[j] >> np.uint32(sh)) & mask] += 1
            tot = 0
            for v in range(1 << nbits):
                h = hist[v]
                hist[v] = tot
                tot += h
            for j in range(m):
                d = (keys[j] >> np.uint32(sh)) & mask
                pos = hist[d]
                hist[d] = pos + 1
                keys2[pos] = keys[j]
                ids2[pos] = ids[j]
            keys, keys2 = keys2, keys
            ids, ids2 = ids2, ids
        for j in range(m):
            out[o + j] = ids[j]
        o += m
    return out


@nb.njit(**_JIT)
def sort_into_tiles(order, gstart, g_tiles, n_tiles_total, tile_offsets, flat_ids, isect_pos):
    """Counting sort of intersections by tile, keeping the depth order given by ``order``.

    ``order`` lists flat Gaussian ids ``c*N + n`` by (camera, depth), ties by id (a stable sort,
    as gsplat's radix sort of (tile, depth) keys). Fills ``tile_offsets`` [n_tiles_total + 1],
    ``flat_ids`` [n_isect] (Gaussian of each tile-sorted intersection) and ``isect_pos``
    [n_isect] (where each Gaussian's j-th intersection landed, for the gradient reduction).
    """
    cnt = np.zeros(n_tiles_total + 1, dtype=np.int64)
    for k in range(g_tiles.shape[0]):
        cnt[g_tiles[k] + 1] += 1
    tile_offsets[0] = 0
    for t in range(n_tiles_total):
        tile_offsets[t + 1] = tile_offsets[t] + cnt[t + 1]
    cursor = tile_offsets[:-1].copy()
    for o in range(order.shape[0]):
        g = order[o]
        for k in range(gstart[g], gstart[g + 1]):
            t = g_tiles[k]
            pos = cursor[t]
            cursor[t] = pos + 1
            flat_ids[pos] = g
            isect_pos[k] = pos


@nb.njit(**_JIT)
def _extent(a, b, c, s):
    """Half-width and half-height (pixels) of the ``sigma <= s`` ellipse, with slack; -1: empty.

    The compositing kernels skip the tile's column blocks and rows outside ``mean +- extent``.
    """
    det = a * c - b * b
    if s <= 0.0 or det <= 0.0 or a <= 0.0 or c <= 0.0:
        return -1.0, -1.0
    return math.sqrt(2.0 * c * s / det) * 1.0001 + 1e-3, math.sqrt(2.0 * a * s / det) * 1.0001 + 1e-3


HL = 8  # pixels per column block of a tile's pixel state (one AVX2 vector of float32)


@nb.njit(**_JIT)
def _lane(r, col, ts):
    """Index in a tile's pixel state of pixel (row ``r``, column ``col``): column blocks of
    :data:`HL` pixels, each stored row-major (``ts`` rows), so that the rows ``r0..r1`` of one
    block are contiguous."""
    blk = col // HL
    return blk * ts * HL + r * HL + (col - blk * HL)


@nb.njit(**_JIT)
def _pixel_centres(x0, y0, ts, dtype):
    """Pixel-centre coordinates (x and y) of every lane of the tile at top-left pixel (x0, y0)."""
    nbk = (ts + HL - 1) // HL
    pxs = np.empty(nbk * ts * HL, dtype=dtype)
    pys = np.empty(nbk * ts * HL, dtype=dtype)
    for blk in range(nbk):
        for r in range(ts):
            for l in range(HL):
                pxs[blk * ts * HL + r * HL + l] = x0 + blk * HL + l + 0.5
                pys[blk * ts * HL + r * HL + l] = y0 + r + 0.5
    return pxs, pys


@nb.njit(**_JIT)
def _span(m, e, first, n):
    """Rows (or columns) ``[i0, i1]`` of a tile, ``first`` the centre of its first one, that a
    Gaussian at ``m`` with half-extent ``e`` can reach; ``n`` the in-image count."""
    i0 = max(0, int(math.ceil(m - e - first)))
    i1 = min(n - 1, int(math.floor(m + e - first)))
    return i0, i1


@nb.njit(**_JIT)
def _pad_even(r0, r1, ts):
    """Pad the row range ``[r0, r1]`` to an even count where the tile allows, so that the vectorised
    loops (two 8-lane vectors a step) leave no scalar remainder; the extra lanes lie outside the
    ellipse and fail the per-lane tests on their own."""
    if (r1 - r0) % 2 == 0:
        if r1 + 1 < ts:
            r1 += 1
        elif r0 > 0:
            r0 -= 1
    return r0, r1


@nb.njit(parallel=True, fastmath=_FM, **_JIT)
def raster_fwd(means2d, conics, colors, opacities, ext, backgrounds, use_bg, tile_offsets, flat_ids,
               width, height, ts, consts, out_colors, out_T, out_last):
    """Composite every tile front to back.

    Inputs ``[C*N, ...]`` (``ext`` from :func:`list_tiles`); outputs ``out_colors`` [C, H, W, D] (background included),
    ``out_T`` [C, H, W] final transmittance, ``out_last`` [C, H, W] int32 number of list entries
    of the pixel's tile up to and including its last contributing Gaussian (0: none).
    """
    D = colors.shape[1]
    C = out_colors.shape[0]
    tw = (width + ts - 1) // ts
    th = (height + ts - 1) // ts
    amax, athr, tmin, half, one = consts[0], consts[1], consts[2], consts[3], consts[4]
    zero = half - half
    P = ((ts + HL - 1) // HL) * ts * HL
    for tid in nb.prange(C * th * tw):
        cam = tid // (th * tw)
        rem = tid - cam * th * tw
        ty = rem // tw
        tx = rem - ty * tw
        x0 = tx * ts
        y0 = ty * ts
        nrows = min(ts, height - y0)
        ncols = min(ts, width - x0)
        T = np.empty(P, dtype=colors.dtype)
        acc = np.zeros(D * P, dtype=colors.dtype)
        last = np.zeros(P, dtype=np.int32)
        wbuf = np.empty(P, dtype=colors.dtype)
        pxs, pys = _pixel_centres(x0, y0, ts, colors.dtype)
        y_first = y0 + 0.5  # centre of the tile's top pixel row
        x_first = x0 + 0.5
        for p in range(P):
            T[p] = -one  # pixels outside the image count as stopped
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
            r0, r1 = _span(my, ext[g, 1], y_first, nrows)
            c0, c1 = _span(mx, ext[g, 0], x_first, ncols)
            k1 = np.int32(i - tile_offsets[tid] + 1)
            if r1 < r0 or c1 < c0:
                continue
            r0, r1 = _pad_even(r0, r1, ts)
            hca = half * ca
            hcc = half * cc
            nq = (r1 - r0 + 1) * HL
            for blk in range(c0 // HL, c1 // HL + 1):
                # one branch-free loop over rows r0..r1 of a column block (flat views: indices from
                # range() are provably >= 0, so numba emits no wraparound code and LLVM vectorises)
                q0 = blk * ts * HL + r0 * HL
                Tq = T[q0:q0 + nq]
                Lq = last[q0:q0 + nq]
                pxq = pxs[q0:q0 + nq]
                pyq = pys[q0:q0 + nq]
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
                    accq = acc[kb:kb + nq]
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
def raster_bwd(means2d, conics, colors, opacities, ext, backgrounds, use_bg, tile_offsets, flat_ids,
               width, height, ts, consts, T_final, last_ids, v_colors_out, v_alphas_out, absgrad, isect_grads):
    """Backward of :func:`raster_fwd`: per-intersection gradients, back to front per tile.

    ``isect_grads`` [n_isect, 8 + D] receives, for each tile-sorted intersection, d/d means2d (2),
    d/d conic (3), d/d opacity, sum over pixels of |d/d means2d| (2, gsplat's absgrad) and
    d/d colour (D). ``v_colors_out`` [C, H, W, D], ``v_alphas_out`` [C, H, W]. Without
    ``absgrad`` the |d/d means2d| slots are left zero and a cheaper pixel loop runs.
    """
    D = colors.shape[1]
    C = v_colors_out.shape[0]
    tw = (width + ts - 1) // ts
    th = (height + ts - 1) // ts
    amax, athr, half, one = consts[0], consts[1], consts[3], consts[4]
    zero = half - half
    P = ((ts + HL - 1) // HL) * ts * HL
    for tid in nb.prange(C * th * tw):
        cam = tid // (th * tw)
        rem = tid - cam * th * tw
        ty = rem // tw
        tx = rem - ty * tw
        x0 = tx * ts
        y0 = ty * ts
        nrows = min(ts, height - y0)
        ncols = min(ts, width - x0)
        start = tile_offsets[tid]
        Tf = np.zeros(P, dtype=colors.dtype)
        lastp = np.zeros(P, dtype=np.int32)
        vr = np.zeros(D * P, dtype=colors.dtype)
        vfix = np.zeros(P, dtype=colors.dtype)  # T_final * (v_alpha - <background, v_color>)
        maxlast = 0
        for r in range(nrows):
            for l in range(ncols):
                p = _lane(r, l, ts)
                y = y0 + r
                x = x0 + l
                Tf[p] = T_final[cam, y, x]
                lastp[p] = last_ids[cam, y, x]
                maxlast = max(maxlast, lastp[p])
                bgdot = zero
                for k in range(D):
                    vr[k * P + p] = v_colors_out[cam, y, x, k]
                    if use_bg:
                        bgdot += backgrounds[cam, k] * v_colors_out[cam, y, x, k]
                vfix[p] = Tf[p] * (v_alphas_out[cam, y, x] - bgdot)
        T = Tf.copy()
        # per (column block, row): the largest last-contributor count of its pixels; the rows at
        # either end of a Gaussian's span whose pixels all stopped before it are skipped
        nbk = (ts + HL - 1) // HL
        rowlast = np.zeros(nbk * ts, dtype=np.int32)
        for q in range(nbk * ts):
            m_ = np.int32(0)
            for l in range(HL):
                m_ = max(m_, lastp[q * HL + l])
            rowlast[q] = m_
        # bv = sum_k v_color_k * (colour_k accumulated behind the current Gaussian), per pixel
        bv = np.zeros(P, dtype=colors.dtype)
        cv_b = np.empty(P, dtype=colors.dtype)
        fac_b = np.empty(P, dtype=colors.dtype)
        ra_b = np.empty(P, dtype=colors.dtype)
        va_b = np.empty(P, dtype=colors.dtype)
        vis_b = np.empty(P, dtype=colors.dtype)
        pxs, pys = _pixel_centres(x0, y0, ts, colors.dtype)
        y_first = y0 + 0.5  # centre of the tile's top pixel row
        x_first = x0 + 0.5
        vrgb = np.empty(D, dtype=colors.dtype)
        for i in range(start + maxlast, tile_offsets[tid + 1]):  # behind every pixel's last contributor
            for m in range(isect_grads.shape[1]):
                isect_grads[i, m] = zero
        for i in range(start + maxlast - 1, start - 1, -1):
            g = flat_ids[i]
            mx, my = means2d[g, 0], means2d[g, 1]
            ca, cb, cc = conics[g, 0], conics[g, 1], conics[g, 2]
            o = opacities[g]
            k1 = np.int32(i - start + 1)
            r0, r1 = _span(my, ext[g, 1], y_first, nrows)
            c0, c1 = _span(mx, ext[g, 0], x_first, ncols)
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
            if r1 >= r0 and c1 >= c0:
                for blk in range(c0 // HL, c1 // HL + 1):
                    b0 = r0
                    b1 = r1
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
                    Tq = T[q0:q0 + nq]
                    Lq = lastp[q0:q0 + nq]
                    Fq = vfix[q0:q0 + nq]
                    pxq = pxs[q0:q0 + nq]
                    pyq = pys[q0:q0 + nq]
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
                        Tn = Tq[l] * ra
                        fac_b[l] = alpha * Tn if valid else zero
                        ra_b[l] = ra if valid else zero  # 0 marks pixels this Gaussian does not touch
                        vis_b[l] = vis if (valid & (o * vis <= amax)) else zero
                        va_b[l] = Fq[l] * ra if valid else zero
                        Tq[l] = Tn if valid else Tq[l]
                    for l in range(nq):
                        cv_b[l] = zero
                    for k in range(D):
                        ck = colors[g, k]
                        kb = k * P + q0
                        vrq = vr[kb:kb + nq]
                        s = zero
                        for l in range(nq):
                            v = vrq[l]
                            s += fac_b[l] * v
                            cv_b[l] += ck * v  # <colour, v_color> per pixel
                        vrgb[k] += s
                    bvq = bv[q0:q0 + nq]
                    if absgrad:
                        for l in range(nq):
                            dx = mx - pxq[l]
                            dy = my - pyq[l]
                            rab = ra_b[l]
                            cv = cv_b[l]
                            # d/d alpha: Tq holds the transmittance in front of this Gaussian on touched
                            # pixels; bv the v_color-weighted colour composited behind it
                            va = va_b[l] + cv * Tq[l] * np.float32(rab > zero) - bvq[l] * rab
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
                            va = va_b[l] + cv * Tq[l] * np.float32(rab > zero) - bvq[l] * rab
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
