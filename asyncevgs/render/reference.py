"""Pure-torch rasterization (autograd): the reference the numba kernels are tested against, and the
"pure-torch tiled path" baseline of ``bench/raster.py``. Selected by ``rasterization(backend="torch")``.

Same compositing rules as gsplat 1.5.3 / :mod:`asyncevgs.render.kernels_cpu`, written as dense
tensor ops per tile: ``alpha = min(0.999, o exp(-sigma))``, zero where ``sigma < 0`` or
``alpha < 1/255``; a Gaussian composites only while the transmittance after it stays above 1e-4
(the first one that would cross stops the pixel, exclusive), which a cumulative product expresses.
"""

from __future__ import annotations

import torch
from torch import Tensor

ALPHA_MAX = 0.999
ALPHA_THRESHOLD = 1.0 / 255.0
T_MIN = 1e-4


def composite_dense(pix: Tensor, means2d: Tensor, conics: Tensor, colors: Tensor, opacities: Tensor) -> tuple[Tensor, Tensor]:
    """Composite G depth-sorted Gaussians over P pixel centres ``pix`` [P, 2].

    ``means2d`` [G,2], ``conics`` [G,3] (xx, xy, yy), ``colors`` [G,D], ``opacities`` [G].
    Returns colours [P, D] (no background) and final transmittance [P].
    """
    d = means2d[None, :, :] - pix[:, None, :]  # [P,G,2]
    dx, dy = d[..., 0], d[..., 1]
    sigma = 0.5 * (conics[:, 0] * dx * dx + conics[:, 2] * dy * dy) + conics[:, 1] * dx * dy
    alpha = torch.clamp(opacities * torch.exp(-sigma), max=ALPHA_MAX)
    alpha = torch.where((sigma >= 0) & (alpha >= ALPHA_THRESHOLD), alpha, torch.zeros_like(alpha))
    with torch.no_grad():
        keep = torch.cumprod(1.0 - alpha, dim=1) > T_MIN
    alpha = alpha * keep
    one_minus = 1.0 - alpha
    T_incl = torch.cumprod(one_minus, dim=1)
    T_excl = torch.cat([torch.ones_like(T_incl[:, :1]), T_incl[:, :-1]], dim=1)
    w = alpha * T_excl
    return w @ colors, T_incl[:, -1] if T_incl.shape[1] else torch.ones_like(pix[:, 0])


def rasterize_torch(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    radii: Tensor,
    depths: Tensor,
    backgrounds: Tensor | None,
    width: int,
    height: int,
    tile_size: int = 16,
) -> tuple[Tensor, Tensor]:
    """Tiled pure-torch compositing of ``[C, N]`` projected Gaussians.

    ``colors`` [C,N,D], ``opacities`` [C,N], ``radii`` [C,N,2] int (0: invisible), ``depths`` [C,N],
    ``backgrounds`` [C,D] or None. Returns colours [C,H,W,D] and alphas [C,H,W,1]. A tile gets the
    Gaussians whose gsplat tile rectangle covers it, front to back (stable depth sort).
    """
    C, N, D = colors.shape
    ts = tile_size
    tw, th = -(-width // ts), -(-height // ts)
    dev, dt = means2d.device, means2d.dtype
    out_c, out_a = [], []
    ly, lx = torch.meshgrid(torch.arange(ts, device=dev, dtype=dt), torch.arange(ts, device=dev, dtype=dt), indexing="ij")
    local = torch.stack([lx.reshape(-1), ly.reshape(-1)], -1) + 0.5  # [P,2]
    for c in range(C):
        vis = (radii[c] > 0).all(-1)
        idx = torch.nonzero(vis)[:, 0]
        idx = idx[torch.argsort(depths[c, idx].detach(), stable=True)]
        m = means2d[c, idx].detach()
        r = radii[c, idx].to(dt)
        tx0 = torch.clamp(torch.floor((m[:, 0] - r[:, 0]) / ts), 0, tw)
        tx1 = torch.clamp(torch.ceil((m[:, 0] + r[:, 0]) / ts), 0, tw)
        ty0 = torch.clamp(torch.floor((m[:, 1] - r[:, 1]) / ts), 0, th)
        ty1 = torch.clamp(torch.ceil((m[:, 1] + r[:, 1]) / ts), 0, th)
        img = torch.zeros(th * ts, tw * ts, D, device=dev, dtype=dt)
        Timg = torch.ones(th * ts, tw * ts, device=dev, dtype=dt)
        rows_c, rows_t = [], []
        for ty in range(th):
            tiles_c, tiles_t = [], []
            for tx in range(tw):
                sel = idx[(tx0 <= tx) & (tx < tx1) & (ty0 <= ty) & (ty < ty1)]
                pix = local + torch.tensor([tx * ts, ty * ts], device=dev, dtype=dt)
                if len(sel) == 0:
                    tiles_c.append(torch.zeros(ts, ts, D, device=dev, dtype=dt))
                    tiles_t.append(torch.ones(ts, ts, device=dev, dtype=dt))
                    continue
                col, T = composite_dense(pix, means2d[c, sel], conics[c, sel], colors[c, sel], opacities[c, sel])
                tiles_c.append(col.reshape(ts, ts, D))
                tiles_t.append(T.reshape(ts, ts))
            rows_c.append(torch.cat(tiles_c, dim=1))
            rows_t.append(torch.cat(tiles_t, dim=1))
        img = torch.cat(rows_c, dim=0)[:height, :width]
        Timg = torch.cat(rows_t, dim=0)[:height, :width]
        if backgrounds is not None:
            img = img + Timg[..., None] * backgrounds[c]
        out_c.append(img)
        out_a.append(1.0 - Timg[..., None])
    return torch.stack(out_c), torch.stack(out_a)
