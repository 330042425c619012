"""Fixtures for the renderer tests: random scenes and an independent dense reference renderer.

The dense reference is written from the gsplat 1.5.3 conventions directly (SPEC.md), shares no code
with ``asyncevgs.render`` and composites sequentially, Gaussian by Gaussian, over all pixels.
"""

from __future__ import annotations

import math

import pytest
import torch

INPUTS = ("means", "quats", "scales", "opacities", "colors", "viewmats", "backgrounds")


def make_scene(
    seed: int,
    n: int = 40,
    n_cameras: int = 2,
    width: int = 40,
    height: int = 30,
    dtype: torch.dtype = torch.float64,
    sh: int | None = None,
) -> dict:
    """Random Gaussians in front of ``n_cameras`` cameras; leaf tensors that require grad."""
    g = torch.Generator().manual_seed(seed)
    f = 0.9 * width
    z = 2.0 + 2.0 * torch.rand(n, generator=g, dtype=torch.float64)
    x = (torch.rand(n, generator=g, dtype=torch.float64) - 0.5) * 1.2 * width / f * z
    y = (torch.rand(n, generator=g, dtype=torch.float64) - 0.5) * 1.2 * height / f * z
    means = torch.stack([x, y, z], -1)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    scales = 0.08 * torch.exp(0.4 * torch.randn(n, 3, generator=g, dtype=torch.float64))
    opacities = 0.1 + 0.85 * torch.rand(n, generator=g, dtype=torch.float64)
    if sh is None:
        colors = torch.rand(n, 3, generator=g, dtype=torch.float64)
    else:
        colors = 0.3 * torch.randn(n, (sh + 1) ** 2, 3, generator=g, dtype=torch.float64)
    viewmats = torch.eye(4, dtype=torch.float64)[None].repeat(n_cameras, 1, 1)
    for c in range(1, n_cameras):
        a = 0.1 * c
        viewmats[c, :3, :3] = torch.tensor(
            [[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]], dtype=torch.float64
        )
        viewmats[c, :3, 3] = torch.tensor([0.15 * c, -0.05 * c, 0.1 * c], dtype=torch.float64)
    Ks = torch.tensor([[f, 0.0, width / 2 + 0.3], [0.0, f * 1.05, height / 2 - 0.2], [0.0, 0.0, 1.0]], dtype=torch.float64)[
        None
    ].repeat(n_cameras, 1, 1)
    backgrounds = torch.rand(n_cameras, 3, generator=g, dtype=torch.float64)
    out = dict(
        means=means, quats=quats, scales=scales, opacities=opacities, colors=colors, viewmats=viewmats, backgrounds=backgrounds
    )
    out = {k: v.to(dtype).requires_grad_() for k, v in out.items()}
    out.update(Ks=Ks.to(dtype), width=width, height=height)
    return out


def dense_render(
    means,
    quats,
    scales,
    opacities,
    colors,
    viewmats,
    Ks,
    width,
    height,
    backgrounds=None,
    eps2d=0.3,
    near_plane=0.01,
    far_plane=1e10,
    antialiased=False,
):
    """Reference render [C,H,W,D] and alphas [C,H,W,1] for plain colours [N,D] (autograd)."""
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    R = torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    S = torch.diag_embed(scales)
    cov3 = R @ S @ S @ R.transpose(-1, -2)
    ys, xs = torch.meshgrid(torch.arange(height, dtype=means.dtype), torch.arange(width, dtype=means.dtype), indexing="ij")
    px, py = xs + 0.5, ys + 0.5
    imgs, alphas = [], []
    for c in range(viewmats.shape[0]):
        Wr, t = viewmats[c, :3, :3], viewmats[c, :3, 3]
        pc = means @ Wr.T + t
        fx, fy, cx, cy = Ks[c, 0, 0], Ks[c, 1, 1], Ks[c, 0, 2], Ks[c, 1, 2]
        limx_p = (width - cx) / fx + 0.3 * (0.5 * width / fx)
        limx_n = cx / fx + 0.3 * (0.5 * width / fx)
        limy_p = (height - cy) / fy + 0.3 * (0.5 * height / fy)
        limy_n = cy / fy + 0.3 * (0.5 * height / fy)
        T = torch.ones(height, width, dtype=means.dtype)
        done = torch.zeros(height, width, dtype=torch.bool)
        img = torch.zeros(height, width, colors.shape[-1], dtype=means.dtype)
        for n in torch.argsort(pc[:, 2].detach(), stable=True).tolist():
            X, Y, Z = pc[n]
            if not (near_plane <= Z.item() <= far_plane):
                continue
            u = torch.clamp(X / Z, -limx_n, limx_p) * Z
            v = torch.clamp(Y / Z, -limy_n, limy_p) * Z
            J = torch.stack([torch.stack([fx / Z, 0 * Z, -fx * u / Z**2]), torch.stack([0 * Z, fy / Z, -fy * v / Z**2])])
            cov2 = J @ Wr @ cov3[n] @ Wr.T @ J.T
            det0 = torch.det(cov2)
            cov2b = cov2 + eps2d * torch.eye(2, dtype=means.dtype)
            det = torch.det(cov2b)
            if det.item() <= 0:
                continue
            o = opacities[n]
            if antialiased:
                o = o * torch.sqrt(torch.clamp(det0 / det, min=0.0))
            if o.item() < 1 / 255:
                continue
            conic = torch.linalg.inv(cov2b)
            mx, my = fx * X / Z + cx, fy * Y / Z + cy
            ext = min(3.33, math.sqrt(2 * math.log(o.item() * 255)))
            rx = math.ceil(ext * math.sqrt(cov2b[0, 0].item()))
            ry = math.ceil(ext * math.sqrt(cov2b[1, 1].item()))
            if mx.item() + rx <= 0 or mx.item() - rx >= width or my.item() + ry <= 0 or my.item() - ry >= height:
                continue
            dx, dy = mx - px, my - py
            sig = 0.5 * (conic[0, 0] * dx * dx + conic[1, 1] * dy * dy) + conic[0, 1] * dx * dy
            a = torch.clamp(o * torch.exp(-sig), max=0.999)
            valid = (sig >= 0) & (a >= 1 / 255) & ~done
            fin = valid & (T * (1 - a) <= 1e-4)  # this pixel stops here, exclusive
            a = torch.where(valid & ~fin, a, torch.zeros_like(a))
            img = img + (a * T)[..., None] * colors[n]
            T = T * (1 - a)
            done = done | fin
        if backgrounds is not None:
            img = img + T[..., None] * backgrounds[c]
        imgs.append(img)
        alphas.append((1 - T)[..., None])
    return torch.stack(imgs), torch.stack(alphas)


@pytest.fixture
def dense():
    return dense_render
