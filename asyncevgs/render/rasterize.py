"""``rasterization()``: gsplat 1.5.3's interface; CUDA tensors go to gsplat, CPU tensors to our kernels.

The CPU path supports the subset the project uses: un-batched inputs, pinhole cameras,
``packed=False``, render modes RGB / D / ED / RGB+D / RGB+ED, classic or antialiased. gsplat is
imported only inside the CUDA branch, so a CPU machine never reaches ``gsplat.cuda._C`` (which would
start a doomed nvcc build on a machine with nvcc but no GPU).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch
from torch import Tensor

from asyncevgs.errors import InputError, ShapeError, check_shape
from asyncevgs.render.project import project_fused, project_torch
from asyncevgs.render.raster_ops import bin_gaussians, rasterize_numba
from asyncevgs.render.reference import rasterize_torch
from asyncevgs.render.sh import spherical_harmonics

RenderMode = Literal["RGB", "D", "ED", "RGB+D", "RGB+ED"]
RasterizeMode = Literal["classic", "antialiased"]
Backend = Literal["auto", "numba", "torch", "gsplat"]


def rasterization(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4] wxyz
    scales: Tensor,  # [N, 3] linear
    opacities: Tensor,  # [N] in [0, 1]
    colors: Tensor,  # [(C,) N, D] or SH [(C,) N, K, 3]
    viewmats: Tensor,  # [C, 4, 4] camera-from-world (OpenCV)
    Ks: Tensor,  # [C, 3, 3]
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    radius_clip: float = 0.0,
    eps2d: float = 0.3,
    sh_degree: int | None = None,
    packed: bool = False,
    tile_size: int = 16,
    backgrounds: Tensor | None = None,  # [C, D]
    render_mode: RenderMode = "RGB",
    sparse_grad: bool = False,
    absgrad: bool = False,
    rasterize_mode: RasterizeMode = "classic",
    channel_chunk: int = 32,
    *,
    backend: Backend = "auto",
    **gsplat_kwargs: Any,
) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """Render N Gaussians into C cameras; same arguments, semantics and returns as gsplat 1.5.3.

    Positional order matches ``gsplat.rasterization`` (``packed`` defaults to False here so CPU and
    CUDA return the same meta layout). ``backend``: "auto" (CUDA -> gsplat, CPU -> numba),
    "numba" (CPU kernels), "torch" (pure-torch reference, any device), "gsplat" (CUDA only).
    Extra keyword arguments are forwarded to gsplat and rejected on the CPU paths.

    Returns ``render_colors`` [C, H, W, X] (X = D for RGB, 1 for D/ED, D+1 for RGB+D/RGB+ED),
    ``render_alphas`` [C, H, W, 1] and ``meta`` (radii int32 [C,N,2], means2d [C,N,2] whose
    ``.grad`` / ``.absgrad`` the densification strategy reads, depths [C,N], conics [C,N,3],
    opacities [C,N], width, height, n_cameras, gaussian_ids None, tile bookkeeping).
    """
    if render_mode not in ("RGB", "D", "ED", "RGB+D", "RGB+ED"):
        raise InputError(f"rasterization: unknown render_mode {render_mode!r}")
    if rasterize_mode not in ("classic", "antialiased"):
        raise InputError(f"rasterization: unknown rasterize_mode {rasterize_mode!r}")
    if backend not in ("auto", "numba", "torch", "gsplat"):
        raise InputError(f"rasterization: unknown backend {backend!r}")
    on_cuda = means.is_cuda
    if backend == "gsplat" or (backend == "auto" and on_cuda):
        if not on_cuda:
            raise InputError("rasterization: backend 'gsplat' needs CUDA tensors")
        import gsplat  # lazy: never imported on the CPU paths

        return gsplat.rasterization(
            means,
            quats,
            scales,
            opacities,
            colors,
            viewmats,
            Ks,
            width,
            height,
            near_plane=near_plane,
            far_plane=far_plane,
            radius_clip=radius_clip,
            eps2d=eps2d,
            sh_degree=sh_degree,
            packed=packed,
            tile_size=tile_size,
            backgrounds=backgrounds,
            render_mode=render_mode,
            sparse_grad=sparse_grad,
            absgrad=absgrad,
            rasterize_mode=rasterize_mode,
            channel_chunk=channel_chunk,
            **gsplat_kwargs,
        )
    if backend == "numba" and on_cuda:
        raise InputError("rasterization: backend 'numba' needs CPU tensors")
    if gsplat_kwargs:
        raise InputError(f"rasterization: options {sorted(gsplat_kwargs)} are only supported on CUDA (gsplat)")
    if packed or sparse_grad:
        raise InputError("rasterization: packed=True / sparse_grad=True are only supported on CUDA (gsplat)")
    N = check_shape("means", means, ("N", 3))["N"]
    check_shape("quats", quats, (N, 4))
    check_shape("scales", scales, (N, 3))
    check_shape("opacities", opacities, (N,))
    C = check_shape("viewmats", viewmats, ("C", 4, 4))["C"]
    check_shape("Ks", Ks, (C, 3, 3))
    if means.dtype not in (torch.float32, torch.float64):
        raise ShapeError(f"means: dtype must be float32 or float64, got {means.dtype}")
    width, height, tile_size = int(width), int(height), int(tile_size)
    if width <= 0 or height <= 0 or tile_size <= 0:
        raise InputError(f"rasterization: width, height, tile_size must be positive, got {width}, {height}, {tile_size}")
    dt = means.dtype
    quats, scales, opacities, viewmats, Ks = (t.to(dt) for t in (quats, scales, opacities, viewmats, Ks))
    antialiased = rasterize_mode == "antialiased"

    project = project_torch if backend == "torch" else project_fused
    radii, means2d, depths, conics, comps = project(
        means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near_plane, far_plane, radius_clip, antialiased
    )
    opac = opacities[None, :].expand(C, N)
    if antialiased:
        opac = opac * comps

    colors = _colors_per_camera(colors, sh_degree, means, viewmats, C, N).to(dt)
    D_user = colors.shape[-1]
    if backgrounds is not None:
        check_shape("backgrounds", backgrounds, (C, D_user))
        backgrounds = backgrounds.to(dt)
    if render_mode in ("RGB+D", "RGB+ED"):
        colors = torch.cat([colors, depths[..., None]], dim=-1)
        if backgrounds is not None:
            backgrounds = torch.cat([backgrounds, torch.zeros(C, 1, dtype=dt)], dim=-1)
    elif render_mode in ("D", "ED"):
        colors = depths[..., None]
        if backgrounds is not None:
            backgrounds = torch.zeros(C, 1, dtype=dt)

    tw, th = math.ceil(width / tile_size), math.ceil(height / tile_size)
    meta: dict[str, Any] = {
        "batch_ids": None,
        "camera_ids": None,
        "gaussian_ids": None,
        "radii": radii,
        "means2d": means2d,
        "depths": depths,
        "conics": conics,
        "opacities": opac,
        "tile_width": tw,
        "tile_height": th,
        "width": width,
        "height": height,
        "tile_size": tile_size,
        "n_batches": 1,
        "n_cameras": C,
    }
    if backend == "torch":
        render_colors, render_alphas = rasterize_torch(
            means2d, conics, colors, opac, radii, depths, backgrounds, width, height, tile_size
        )
    else:
        b = bin_gaussians(
            means2d.detach().numpy(),
            conics.detach().numpy(),
            opac.detach().numpy(),
            radii.numpy(),
            depths.detach().numpy(),
            width,
            height,
            tile_size,
        )
        meta.update(
            {
                "tiles_per_gauss": torch.from_numpy(b.counts).reshape(C, N),
                "flatten_ids": torch.from_numpy(b.flat_ids),
                "isect_offsets": torch.from_numpy(b.tile_offsets[:-1].astype("int32")).reshape(C, th, tw),
            }
        )
        render_colors, render_alphas = rasterize_numba(
            means2d, conics, colors.contiguous(), opac.contiguous(), backgrounds, b, width, height, tile_size, absgrad
        )
    if render_mode in ("ED", "RGB+ED"):
        render_colors = torch.cat([render_colors[..., :-1], render_colors[..., -1:] / render_alphas.clamp(min=1e-10)], dim=-1)
    return render_colors, render_alphas, meta


def _colors_per_camera(colors: Tensor, sh_degree: int | None, means: Tensor, viewmats: Tensor, C: int, N: int) -> Tensor:
    """Per-camera colours [C, N, D]: broadcast plain colours, or evaluate SH as gsplat does."""
    if sh_degree is None:
        if colors.dim() == 2:
            check_shape("colors", colors, (N, None))
            return colors[None].expand(C, N, colors.shape[-1])
        check_shape("colors", colors, (C, N, None))
        return colors
    if colors.dim() == 3:
        check_shape("colors", colors, (N, None, 3))
        shs = colors[None].expand(C, *colors.shape)
    else:
        check_shape("colors", colors, (C, N, None, 3))
        shs = colors
    if (sh_degree + 1) ** 2 > colors.shape[-2]:
        raise ShapeError(f"colors: sh_degree {sh_degree} needs {(sh_degree + 1) ** 2} coefficients, got {colors.shape[-2]}")
    campos = torch.inverse(viewmats.to(means.dtype))[:, :3, 3]  # [C,3]
    dirs = means[None, :, :] - campos[:, None, :]
    return torch.clamp_min(spherical_harmonics(sh_degree, dirs, shs.to(means.dtype)) + 0.5, 0.0)
