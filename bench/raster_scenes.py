"""Random benchmark scenes shared by bench/raster.py and bench/raster_gpu_check.py."""

from __future__ import annotations

import math

import torch


def random_scene(
    n: int, width: int, height: int, seed: int = 0, dtype: torch.dtype = torch.float32, n_cameras: int = 1, device: str = "cpu"
) -> dict:
    """N Gaussians filling a camera's view at depths 2-6, sized for a few pixels at 320x180.

    Returns rasterization() keyword arguments (leaf tensors that require grad, viewmats included).
    The world-space size scales with 1/sqrt(N) so that the number of Gaussians covering a pixel
    stays roughly constant across N at a fixed field of view.
    """
    g = torch.Generator().manual_seed(seed)
    f = 0.9 * width
    z = 2.0 + 4.0 * torch.rand(n, generator=g, dtype=torch.float64)
    x = (torch.rand(n, generator=g, dtype=torch.float64) - 0.5) * 1.1 * width / f * z
    y = (torch.rand(n, generator=g, dtype=torch.float64) - 0.5) * 1.1 * height / f * z
    means = torch.stack([x, y, z], -1)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    base = 0.025 * math.sqrt(30_000 / n)  # ~86k tile intersections at 30k @ 320x180
    scales = base * torch.exp(0.5 * torch.randn(n, 3, generator=g, dtype=torch.float64))
    opacities = 0.05 + 0.9 * torch.rand(n, generator=g, dtype=torch.float64)
    colors = torch.rand(n, 3, generator=g, dtype=torch.float64)
    viewmats = torch.eye(4, dtype=torch.float64)[None].repeat(n_cameras, 1, 1)
    for c in range(1, n_cameras):
        viewmats[c, 0, 3] = 0.1 * c
    Ks = torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    Ks = Ks[None].repeat(n_cameras, 1, 1)
    out = dict(means=means, quats=quats, scales=scales, opacities=opacities, colors=colors, viewmats=viewmats)
    out = {k: v.to(device=device, dtype=dtype).requires_grad_() for k, v in out.items()}
    out["Ks"] = Ks.to(device=device, dtype=dtype)
    out["width"] = width
    out["height"] = height
    return out
