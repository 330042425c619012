"""Torch-facing wrappers of the numba kernels: tile binning and the differentiable compositing op."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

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
    counts: np.ndarray  # [C*N] int32 tiles touched per Gaussian
    gstart: np.ndarray  # [C*N + 1] int64 prefix sum of counts
    isect_pos: np.ndarray  # [n_isect] int64: position in flat_ids of Gaussian g's k-th tile
    yext: np.ndarray  # [C*N] float32/64 half-height of the alpha >= 1/255 ellipse (-1: invisible)
    tile_width: int
    tile_height: int


def bin_gaussians(means2d: np.ndarray, conics: np.ndarray, opacities: np.ndarray, radii: np.ndarray,
                  depths: np.ndarray, width: int, height: int, tile_size: int) -> Binning:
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
    counts = np.empty(C * N, np.int32)
    kc.count_tiles(m2, co, op, ra, tile_size, width, height, counts)
    gstart = np.zeros(C * N + 1, np.int64)
    np.cumsum(counts, out=gstart[1:])
    g_tiles = np.empty(int(gstart[-1]), np.int64)
    kc.list_tiles(m2, co, op, ra, tile_size, width, height, N, gstart, g_tiles)
    orders = []
    for c in range(C):
        vis = np.flatnonzero(counts[c * N:(c + 1) * N])
        orders.append(c * N + vis[np.argsort(depths[c, vis], kind="stable")])
    order = np.concatenate(orders) if orders else np.zeros(0, np.int64)
    n_tot = C * th * tw
    tile_offsets = np.empty(n_tot + 1, np.int64)
    flat_ids = np.empty(len(g_tiles), np.int32)
    isect_pos = np.empty(len(g_tiles), np.int64)
    kc.sort_into_tiles(order.astype(np.int64), gstart, g_tiles, n_tot, tile_offsets, flat_ids, isect_pos)
    yext = np.empty(C * N, conics.dtype)
    kc.y_extents(co, op, ra, yext)
    return Binning(tile_offsets, flat_ids, counts, gstart, isect_pos, yext, tw, th)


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
        kc.raster_fwd(m2, co, cl, op, binning.yext, bg, use_bg, binning.tile_offsets, binning.flat_ids, width, height,
                      tile_size, _consts(npd), out_c, out_T, out_last)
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
        isect = np.zeros((len(b.flat_ids), kc.N_FIXED + D), npd)
        kc.raster_bwd(m2, co, cl, op, b.yext, bg, use_bg, b.tile_offsets, b.flat_ids, width, height, tile_size,
                      _consts(npd), out_T, out_last, vc, va, isect)
        per_g = np.empty((C * N, kc.N_FIXED + D), npd)
        kc.reduce_isect_grads(isect, b.isect_pos, b.gstart, per_g)
        per_g = torch.from_numpy(per_g).reshape(C, N, kc.N_FIXED + D)
        v_means2d = per_g[..., 0:2].contiguous()
        v_conics = per_g[..., 2:5].contiguous()
        v_opac = per_g[..., 5].contiguous()
        v_cols = per_g[..., kc.N_FIXED:].contiguous()
        v_bg = None
        if use_bg and ctx.needs_input_grad[4]:
            v_bg = torch.from_numpy(np.einsum("chw,chwd->cd", out_T.astype(np.float64), vc.astype(np.float64)).astype(npd))
        if absgrad and ctx.means2d_ref is not None:
            ctx.means2d_ref.absgrad = per_g[..., 6:8].contiguous()
        return v_means2d, v_conics, v_cols, v_opac, v_bg, None, None, None, None, None


def rasterize_numba(means2d: Tensor, conics: Tensor, colors: Tensor, opacities: Tensor,
                    backgrounds: Tensor | None, binning: Binning, width: int, height: int,
                    tile_size: int, absgrad: bool = False) -> tuple[Tensor, Tensor]:
    """Composite ``[C, N]`` Gaussians: colours [C,H,W,D] and alphas [C,H,W,1] (differentiable)."""
    return _RasterFn.apply(means2d, conics, colors, opacities, backgrounds, binning, width, height,
                           tile_size, absgrad)
