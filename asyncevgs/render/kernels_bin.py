"""Numba CPU kernels for tile binning: which tiles each projected Gaussian touches, in depth order.

gsplat 1.5.3 lists a Gaussian in every tile of its 3-sigma rectangle; here a tile is kept only if the
Gaussian's ``alpha >= 1/255`` ellipse reaches it (same image, fewer intersections), and each entry
says which rows of the tile's column blocks the compositing kernels need to run over. Within a tile the list is ordered by depth, ties by Gaussian index, as gsplat's
stable radix sort of (tile, depth) keys. Per-camera quantities are flat ``[C*N, ...]`` (index
``c*N + n``). Parallel loops run over Gaussians and write only their own slots; the sorts are
stable, so the binning is identical for any thread count.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_JIT = dict(cache=True, error_model="numpy")
HL = 8  # pixels per column block of a tile's pixel state (one AVX2 vector of float32, kernels_cpu)
ROWS_EMPTY = 1  # packed row range (i0 | i1 << 16) with i0 > i1: the Gaussian misses that column block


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
        x0, x1, y0, y1 = _gauss_box(np.float64(means2d[g, 0]), np.float64(means2d[g, 1]), radii[g, 0], radii[g, 1], ts, tw, th)
        caps[g] = (x1 - x0) * (y1 - y0)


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
    if (r1 - r0) & 1 == 0:  # r1 >= r0
        if r1 + 1 < ts:
            r1 += 1
        elif r0 > 0:
            r0 -= 1
    return r0, r1


@nb.njit(**_JIT)
def _pack_rows(i0, i1, ts):
    """``i0 | i1 << 16`` of the non-empty row range ``[i0, i1]`` padded by :func:`_pad_even` (the same
    padding that raster_bwd applies after trimming a range)."""
    r0, r1 = _pad_even(i0, i1, ts)
    return r0 | (r1 << 16)


@nb.njit(**_JIT)
def _strip_yrange(mx, b, det, inv_c, ox, q, xl, xh):
    """y offsets ``(top, bottom)`` from the mean of the culling ellipse (see :func:`_extent`;
    ``det = a c - b^2``, ``inv_c = 1 / c``) over the column strip of pixel centres ``x in [xl, xh]``
    (which must overlap the ellipse's x-range). float64.

    The lower boundary of an ellipse is convex in x, with its minimum at the top point (offset
    ``ox``), the upper one concave with its maximum at ``-ox``: each extreme over the strip is at
    that point clamped to the strip. Why: a Gaussian that reaches a column block only at a corner
    (most do: they cross a block or tile edge) would otherwise cost all rows of its bounding box
    (17 % more lanes on the 30k benchmark scene).
    """
    u0 = xl - mx
    u1 = xh - mx
    ut = min(max(ox, u0), u1)
    ub = min(max(-ox, u0), u1)
    vt = (-b * ut - math.sqrt(max(0.0, q - det * ut * ut))) * inv_c
    vb = (-b * ub + math.sqrt(max(0.0, q - det * ub * ub))) * inv_c
    return vt - 1e-3, vb + 1e-3  # 1e-3 px of slack, as _extent's


MAXB = 8  # most image-wide column blocks per Gaussian whose rows list_tiles narrows (wider: bounding rows)


@nb.njit(parallel=True, **_JIT)
def list_tiles(means2d, conics, opacities, radii, ts, width, height, N, bstart, scratch, scratch_rows, counts, colrows):
    """One pass: each Gaussian's touched tiles (global id ``cam * n_tiles + tile``) go to
    ``scratch[bstart[g]:]``, their number to ``counts[g]``; ``scratch_rows[k, blk]`` (int32,
    ``i0 | i1 << 16``; ``i0 > i1``: none) gets, for tile entry k and each column block of
    :data:`HL` pixels of that tile, the tile rows that the compositing kernels run over, padded to
    an even count (:func:`_pack_rows`), computed here once for forward and backward.

    Tiles lie in gsplat's 3-sigma box. When ``ts`` is a multiple of HL the blocks form one
    image-wide grid of columns: for each of a Gaussian's (at most :data:`MAXB`) block columns the
    pixel rows that its ``alpha >= 1/255`` ellipse reaches within the block's columns
    (:func:`_strip_yrange`) go to ``colrows[g, j]`` (scratch [C*N, MAXB, 2] int32), and a tile is
    listed iff one of its blocks gets rows. Otherwise (other tile sizes, wider Gaussians) a tile is
    listed iff the ellipse reaches a pixel-centre column of it (:func:`_tile_cols`), and its blocks
    get the ellipse's bounding rows.
    """
    tw = (width + ts - 1) // ts
    th = (height + ts - 1) // ts
    nbk = (ts + HL - 1) // HL
    aligned = ts % HL == 0
    for g in nb.prange(means2d.shape[0]):
        counts[g] = 0
        if radii[g, 0] <= 0 or radii[g, 1] <= 0:
            continue
        cam = g // N
        mx, my = np.float64(means2d[g, 0]), np.float64(means2d[g, 1])
        a, b, c = np.float64(conics[g, 0]), np.float64(conics[g, 1]), np.float64(conics[g, 2])
        s = _s_thr(np.float64(opacities[g]))
        hw, hh, ox, q = _extent(a, b, c, s)
        det = a * c - b * b
        inv_c = 1.0 / c if c > 0.0 else 0.0
        j0 = max(0, int(math.floor((mx - hw - 0.5) / HL)))  # image-wide block columns in reach
        nj = min((width - 1) // HL, int(math.floor((mx + hw - 0.5) / HL))) - j0 + 1
        if not aligned or hw < 0.0 or nj > MAXB:
            nj = 0  # rare (tile size not a multiple of HL, Gaussian over MAXB blocks wide): bounding rows only
        else:
            for j in range(nj):  # once per block column, not per tile row: Gaussians span ~1.8 tile rows
                xl = (j0 + j) * HL + 0.5
                vt, vb = _strip_yrange(mx, b, det, inv_c, ox, q, xl, min(xl + (HL - 1), width - 0.5))
                colrows[g, j, 0] = int(math.ceil(my + vt - 0.5))  # pixel row y has its centre at y + 0.5
                colrows[g, j, 1] = int(math.floor(my + vb - 0.5))
        x0, x1, y0, y1 = _gauss_box(mx, my, radii[g, 0], radii[g, 1], ts, tw, th)
        k = bstart[g]
        for ty in range(y0, y1):
            y_first = ty * ts + 0.5  # centre of the tile's top pixel row
            r0, r1 = _span(my, hh, y_first, min(ts, height - ty * ts))
            if nj > 0:
                # the tiles of this row are those with a block column whose rows meet the tile's:
                # no separate ellipse-vs-tile test needed (blocks ascend, so tiles come in order)
                bpt = ts // HL
                tcur = -1
                for j in range(nj):
                    i0 = max(r0, colrows[g, j, 0] - ty * ts)
                    i1 = min(r1, colrows[g, j, 1] - ty * ts)
                    tx = (j0 + j) // bpt
                    if i0 > i1 or tx < x0 or tx >= x1:  # gsplat's box bounds the tiles, as below
                        continue
                    if tx != tcur:
                        scratch[k] = cam * tw * th + ty * tw + tx
                        for blk in range(nbk):
                            scratch_rows[k, blk] = ROWS_EMPTY
                        k += 1
                        tcur = tx
                    scratch_rows[k - 1, j0 + j - tx * bpt] = _pack_rows(i0, i1, ts)
                continue
            t0, t1 = _tile_cols(mx, my, a, b, c, s, ty, ts, width, height, tw, x0, x1 - 1)
            for tx in range(t0, t1 + 1):  # the ellipse's bounding rows in every block its x-extent reaches
                scratch[k] = cam * tw * th + ty * tw + tx
                c0, c1 = _span(mx, hw, tx * ts + 0.5, min(ts, width - tx * ts))
                for blk in range(nbk):
                    ok = (max(c0, blk * HL) <= min(c1, blk * HL + HL - 1)) & (r0 <= r1)
                    scratch_rows[k, blk] = _pack_rows(r0, r1, ts) if ok else ROWS_EMPTY
                k += 1
        counts[g] = k - bstart[g]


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


@nb.njit(parallel=True, **_JIT)
def sort_into_tiles(
    order, bstart, scratch, scratch_rows, counts, gstart, n_tiles_total, tile_offsets, flat_ids, isect_rows, isect_pos, nwork
):
    """Counting sort of intersections by tile, keeping the depth order given by ``order``.

    ``order`` lists flat Gaussian ids ``c*N + n`` by (camera, depth), ties by id (a stable sort,
    as gsplat's radix sort of (tile, depth) keys). Gaussian g's tiles are
    ``scratch[bstart[g]:bstart[g] + counts[g]]`` (as :func:`list_tiles` left them: no compaction
    pass). Fills ``tile_offsets`` [n_tiles_total + 1], ``flat_ids`` [n_isect] (Gaussian of each
    tile-sorted intersection), ``isect_rows`` [n_isect, nbk] (its row ranges, from
    ``scratch_rows``) and ``isect_pos`` [n_isect] (where Gaussian g's j-th intersection
    landed, at ``gstart[g] + j``, for the gradient reduction).

    Parallel in ``nwork`` consecutive parts of ``order``: each counts its tiles, then scatters from
    its own cursors, which start after the earlier parts' entries of each tile. A stable counting
    sort has one result, so any ``nwork >= 1`` gives the same arrays.
    """
    n = order.shape[0]
    hist = np.zeros((nwork, n_tiles_total), dtype=np.int64)
    for w in nb.prange(nwork):
        for o in range(w * n // nwork, (w + 1) * n // nwork):
            g = order[o]
            b0 = bstart[g]
            for j in range(counts[g]):
                hist[w, scratch[b0 + j]] += 1
    tile_offsets[0] = 0
    for t in range(n_tiles_total):  # hist becomes each part's first slot in each tile
        pos = tile_offsets[t]
        for w in range(nwork):
            h = hist[w, t]
            hist[w, t] = pos
            pos += h
        tile_offsets[t + 1] = pos
    for w in nb.prange(nwork):
        for o in range(w * n // nwork, (w + 1) * n // nwork):
            g = order[o]
            b0 = bstart[g]
            k0 = gstart[g]
            for j in range(counts[g]):
                t = scratch[b0 + j]
                pos = hist[w, t]
                hist[w, t] = pos + 1
                flat_ids[pos] = g
                for m in range(isect_rows.shape[1]):
                    isect_rows[pos, m] = scratch_rows[b0 + j, m]
                isect_pos[k0 + j] = pos


@nb.njit(**_JIT)
def _extent(a, b, c, s):
    """Extents (pixels, offsets from the mean) of the ``sigma <= s`` ellipse, for the culling in
    :func:`list_tiles`: ``(half_width, half_height, ox, q)``, ``(-1, -1, 0, 0)`` when empty.

    Half-width and half-height carry slack. ``ox``: x offset of the ellipse's top point (smallest
    y; the bottom point sits at ``-ox``); ``q = 2 c s``: at x offset ``u`` the ellipse spans the y
    offsets ``(-b u +- sqrt(q - det u^2)) / c``, ``det = a c - b^2`` (see :func:`_strip_yrange`).
    """
    det = a * c - b * b
    if s <= 0.0 or det <= 0.0 or a <= 0.0 or c <= 0.0:
        return -1.0, -1.0, 0.0, 0.0
    ymax = math.sqrt(2.0 * a * s / det)
    return (math.sqrt(2.0 * c * s / det) * 1.0001 + 1e-3, ymax * 1.0001 + 1e-3, b * ymax / a, 2.0 * c * s)
