"""Torch-facing wrappers of the numba kernels: tile binning and the differentiable compositing op."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import Tensor

from asyncevgs.render import kernels_bin as kb
from asyncevgs.render import kernels_cpu as kc

ALPHA_MAX = 0.999
ALPHA_THRESHOLD = 1.0 / 255.0
T_MIN = 1e-4


def _consts(dtype: np.dtype) -> np.ndarray:
    return np.array([ALPHA_MAX, ALPHA_THRESHOLD, T_MIN, 0.5, 1.0], dtype=dtype)


@dataclass
class Binning:
    """Tile-sorted intersections of one render call (all arrays numpy, Gaussians flat ``c*N + n``)."""

    tile_offsets: np.ndarray  # [C*th*tw + 1] int64: tile t owns flat_ids[off[t]:off[t+1]]
    flat_ids: np.ndarray  # [n_isect] int32, front to back within each tile
    isect_rows: np.ndarray  # [n_isect, ceil(ts/8)] int32: rows i0 | i1 << 16 to composite per column block
    counts: np.ndarray  # [C*N] int32 tiles touched per Gaussian
    gstart: np.ndarray  # [C*N + 1] int64 prefix sum of counts
    isect_pos: np.ndarray  # [n_isect] int64: position in flat_ids of Gaussian g's k-th tile
    tile_width: int
    tile_height: int


def bin_gaussians(
    means2d: np.ndarray,
    conics: np.ndarray,
    opacities: np.ndarray,
    radii: np.ndarray,
    depths: np.ndarray,
    width: int,
    height: int,
    tile_size: int,
) -> Binning:
    """Bin projected Gaussians ``[C, N, ...]`` into tiles, sorted by depth within each tile.

    A Gaussian goes to the tiles of gsplat's 3-sigma box that its alpha >= 1/255 ellipse actually
    touches (tighter than the box, same image). Order within a tile: depth, ties by index.
    """
    C, N = depths.shape
    tw = (width + tile_size - 1) // tile_size
    th = (height + tile_size - 1) // tile_size
    m2 = means2d.reshape(C * N, 2)
    co = conics.reshape(C * N, 3)
    op = opacities.reshape(C * N)
    ra = radii.reshape(C * N, 2)
    caps = np.empty(C * N, np.int64)
    kb.box_sizes(m2, ra, tile_size, width, height, caps)
    bstart = np.empty(C * N + 1, np.int64)
    bstart[0] = 0
    np.cumsum(caps, out=bstart[1:])
    scratch = np.empty(int(bstart[-1]), np.int64)
    nbk = (tile_size + kb.HL - 1) // kb.HL
    scratch_rows = np.empty((len(scratch), nbk), np.int32)
    counts = np.empty(C * N, np.int32)
    colrows = np.empty((C * N, kb.MAXB, 2), np.int32)
    kb.list_tiles(m2, co, op, ra, tile_size, width, height, N, bstart, scratch, scratch_rows, counts, colrows)
    gstart = np.empty(C * N + 1, np.int64)
    gstart[0] = 0
    np.cumsum(counts, out=gstart[1:])
    if depths.dtype == np.float32:
        order = kb.depth_order(np.ascontiguousarray(depths).reshape(C * N).view(np.uint32), counts, C, N)
    else:
        orders = []
        for c in range(C):
            vis = np.flatnonzero(counts[c * N : (c + 1) * N])
            orders.append(c * N + vis[np.argsort(depths[c, vis], kind="stable")])
        order = np.concatenate(orders).astype(np.int64) if orders else np.zeros(0, np.int64)
    n_tot = C * th * tw
    n_isect = int(gstart[-1])
    tile_offsets = np.empty(n_tot + 1, np.int64)
    flat_ids = np.empty(n_isect, np.int32)
    isect_rows = np.empty((n_isect, nbk), np.int32)
    isect_pos = np.empty(n_isect, np.int64)
    kb.sort_into_tiles(
        order,
        bstart,
        scratch,
        scratch_rows,
        counts,
        gstart,
        n_tot,
        tile_offsets,
        flat_ids,
        isect_rows,
        isect_pos,
        numba.get_num_threads(),
    )
    return Binning(tile_offsets, flat_ids, isect_rows, counts, gstart, isect_pos, tw, th)


def _np(t: Tensor, dtype=None) -> np.ndarray:
    t = t.detach()
    if dtype is not None:
        t = t.to(dtype)
    return t.contiguous().numpy()


class _RasterFn(torch.autograd.Function):
    """Front-to-back compositing of [C, N] projected Gaussians with an explicit backward."""

    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, backgrounds, binning, width, height, tile_size, absgrad):
        C, N, D = colors.shape
        dt = means2d.dtype
        npd = {torch.float32: np.float32, torch.float64: np.float64}[dt]
        m2 = _np(means2d).reshape(C * N, 2)
        co = _np(conics).reshape(C * N, 3)
        cl = _np(colors, dt).reshape(C * N, D)
        op = _np(opacities, dt).reshape(C * N)
        use_bg = backgrounds is not None
        bg = _np(backgrounds, dt) if use_bg else np.zeros((C, D), npd)
        out_c = np.empty((C, height, width, D), npd)
        out_T = np.empty((C, height, width), npd)
        out_last = np.empty((C, height, width), np.int32)
        kc.raster_fwd(
            m2,
            co,
            cl,
            op,
            bg,
            use_bg,
            binning.tile_offsets,
            binning.flat_ids,
            binning.isect_rows,
            width,
            height,
            tile_size,
            _consts(npd),
            out_c,
            out_T,
            out_last,
            numba.get_num_threads(),
        )
        ctx.np_in = (m2, co, cl, op, bg, use_bg)
        ctx.np_out = (out_T, out_last)
        ctx.binning = binning
        ctx.args = (width, height, tile_size, absgrad, C, N, D)
        # gsplat attaches .absgrad to the means2d the caller holds (meta["means2d"]).
        ctx.means2d_ref = means2d if absgrad else None
        colors_t = torch.from_numpy(out_c)
        alphas_t = torch.from_numpy(1.0 - out_T)[..., None]
        return colors_t, alphas_t

    @staticmethod
    def backward(ctx, v_colors, v_alphas):
        m2, co, cl, op, bg, use_bg = ctx.np_in
        out_T, out_last = ctx.np_out
        b: Binning = ctx.binning
        width, height, tile_size, absgrad, C, N, D = ctx.args
        npd = m2.dtype
        vc = _np(v_colors, v_colors.dtype if v_colors.dtype in (torch.float32, torch.float64) else None)
        vc = vc.astype(npd, copy=False)
        va = _np(v_alphas).astype(npd, copy=False).reshape(C, height, width)
        isect = np.empty((len(b.flat_ids), kc.N_FIXED + D), npd)  # raster_bwd writes every row
        kc.raster_bwd(
            m2,
            co,
            cl,
            op,
            bg,
            use_bg,
            b.tile_offsets,
            b.flat_ids,
            b.isect_rows,
            width,
            height,
            tile_size,
            _consts(npd),
            out_T,
            out_last,
            vc,
            va,
            bool(absgrad),
            isect,
            numba.get_num_threads(),
        )
        v_means2d = np.empty((C, N, 2), npd)
        v_conics = np.empty((C, N, 3), npd)
        v_opac = np.empty((C, N), npd)
        v_abs = np.empty((C, N, 2), npd)
        v_cols = np.empty((C, N, D), npd)
        kc.reduce_isect_grads(
            isect,
            b.isect_pos,
            b.gstart,
            v_means2d.reshape(C * N, 2),
            v_conics.reshape(C * N, 3),
            v_opac.reshape(C * N),
            v_abs.reshape(C * N, 2),
            v_cols.reshape(C * N, D),
        )
        v_bg = None
        if use_bg and ctx.needs_input_grad[4]:
            v_bg = torch.from_numpy(np.einsum("chw,chwd->cd", out_T.astype(np.float64), vc.astype(np.float64)).astype(npd))
        if absgrad and ctx.means2d_ref is not None:
            ctx.means2d_ref.absgrad = torch.from_numpy(v_abs)
        return (
            torch.from_numpy(v_means2d),
            torch.from_numpy(v_conics),
            torch.from_numpy(v_cols),
            torch.from_numpy(v_opac),
            v_bg,
            None,
            None,
            None,
            None,
            None,
        )


def rasterize_numba(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    backgrounds: Tensor | None,
    binning: Binning,
    width: int,
    height: int,
    tile_size: int,
    absgrad: bool = False,
) -> tuple[Tensor, Tensor]:
    """Composite ``[C, N]`` Gaussians: colours [C,H,W,D] and alphas [C,H,W,1] (differentiable)."""
    return _RasterFn.apply(means2d, conics, colors, opacities, backgrounds, binning, width, height, tile_size, absgrad)
