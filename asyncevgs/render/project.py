"""EWA projection of 3D Gaussians into pinhole cameras: a pure-torch reference and a fused numba op.

Both return ``(radii [C,N,2] int32, means2d [C,N,2], depths [C,N], conics [C,N,3],
compensations [C,N])`` with gsplat 1.5.3's conventions: wxyz quaternions (normalised here), linear
scales, OpenCV camera-from-world ``viewmats`` [C,4,4], ``Ks`` [C,3,3] in pixels, conic = inverse of
the ``eps2d``-blurred 2D covariance stored as (xx, xy, yy), opacity-aware radius, entries with
radii 0 invisible (their means2d / conics are zero). Gradients flow to means, quats, scales and
viewmats (not to Ks, as in gsplat).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from asyncevgs.render import kernels_proj as kp

ALPHA_THRESHOLD = 1.0 / 255.0


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices [..., 3, 3] from wxyz quaternions [..., 4] (normalised first)."""
    w, x, y, z = torch.nn.functional.normalize(quats, dim=-1).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(quats.shape[:-1] + (3, 3))


def project_torch(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    eps2d: float,
    near_plane: float,
    far_plane: float,
    radius_clip: float = 0.0,
    antialiased: bool = False,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Pure-torch projection (autograd); the reference for :func:`project_fused`."""
    R = quat_to_rotmat(quats)
    M = R * scales[:, None, :]
    covars = M @ M.transpose(-1, -2)  # [N,3,3]
    W = viewmats[:, None, :3, :3]  # [C,1,3,3]
    t = viewmats[:, None, :3, 3]
    p = (W @ means[None, :, :, None])[..., 0] + t  # [C,N,3]
    cc = W @ covars[None] @ W.transpose(-1, -2)  # [C,N,3,3]
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    lxp, lxn = (width - cx) / fx + 0.3 * tan_x, cx / fx + 0.3 * tan_x
    lyp, lyn = (height - cy) / fy + 0.3 * tan_y, cy / fy + 0.3 * tan_y
    x, y, z = p.unbind(-1)
    tx = z * torch.minimum(lxp, torch.maximum(-lxn, x / z))
    ty = z * torch.minimum(lyp, torch.maximum(-lyn, y / z))
    zero = torch.zeros_like(z)
    J = torch.stack([fx / z, zero, -fx * tx / z**2, zero, fy / z, -fy * ty / z**2], -1).reshape(z.shape + (2, 3))
    cov2d = J @ cc @ J.transpose(-1, -2)
    det_orig = cov2d[..., 0, 0] * cov2d[..., 1, 1] - cov2d[..., 0, 1] * cov2d[..., 1, 0]
    s00 = cov2d[..., 0, 0] + eps2d
    s11 = cov2d[..., 1, 1] + eps2d
    s01 = cov2d[..., 0, 1]
    det = s00 * s11 - s01 * s01
    safe_det = torch.where(det > 0, det, torch.ones_like(det))
    comps = torch.sqrt(torch.clamp(det_orig / safe_det, min=0.0))
    conics = torch.stack([s11 / safe_det, -s01 / safe_det, s00 / safe_det], -1)
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], -1)
    with torch.no_grad():
        opac = opacities[None].expand_as(z) * (comps if antialiased else 1.0)
        ok = (z >= near_plane) & (z <= far_plane) & (det > 0) & (opac >= ALPHA_THRESHOLD)
        extend = torch.clamp(torch.sqrt(2.0 * torch.log(torch.clamp(opac, min=1e-30) / ALPHA_THRESHOLD)), max=3.33)
        rx = torch.ceil(extend * torch.sqrt(torch.clamp(s00, min=0.0)))
        ry = torch.ceil(extend * torch.sqrt(torch.clamp(s11, min=0.0)))
        ok &= ~((rx <= radius_clip) & (ry <= radius_clip))
        m2 = means2d.detach()
        ok &= (m2[..., 0] + rx > 0) & (m2[..., 0] - rx < width) & (m2[..., 1] + ry > 0) & (m2[..., 1] - ry < height)
        radii = torch.stack([rx, ry], -1).nan_to_num(0.0)
        radii = torch.where(ok[..., None], radii, torch.zeros_like(radii)).to(torch.int32)
    okf = ok[..., None]
    means2d = torch.where(okf, means2d, torch.zeros_like(means2d))
    conics = torch.where(okf, conics, torch.zeros_like(conics))
    comps = torch.where(ok, comps, torch.zeros_like(comps))
    return radii, means2d, z, conics, comps


class _ProjectFn(torch.autograd.Function):
    """Fused numba projection with an explicit backward."""

    @staticmethod
    def forward(ctx, means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near, far, radius_clip, antialiased):
        C, N = viewmats.shape[0], means.shape[0]
        dt = means.dtype
        npd = {torch.float32: np.float32, torch.float64: np.float64}[dt]
        a = [t.detach().contiguous().numpy() for t in (means, quats, scales, opacities, viewmats, Ks)]
        # project_fwd writes every entry of its outputs
        radii = np.empty((C, N, 2), np.int32)
        means2d = np.empty((C, N, 2), npd)
        depths = np.empty((C, N), npd)
        conics = np.empty((C, N, 3), npd)
        comps = np.empty((C, N), npd)
        kp.project_fwd(
            *a,
            int(width),
            int(height),
            float(eps2d),
            float(near),
            float(far),
            float(radius_clip),
            bool(antialiased),
            radii,
            means2d,
            depths,
            conics,
            comps,
        )
        out = [torch.from_numpy(x) for x in (radii, means2d, depths, conics, comps)]
        ctx.save_for_backward(means, quats, scales, viewmats, Ks)
        ctx.np_out = (radii, conics, comps)
        ctx.args = (int(width), int(height), float(eps2d), bool(antialiased))
        ctx.mark_non_differentiable(out[0])
        return tuple(out)

    @staticmethod
    def backward(ctx, _v_radii, v_means2d, v_depths, v_conics, v_comps):
        means, quats, scales, viewmats, Ks = ctx.saved_tensors
        radii, conics, comps = ctx.np_out
        width, height, eps2d, antialiased = ctx.args
        C, N = viewmats.shape[0], means.shape[0]
        npd = conics.dtype
        a = [t.detach().contiguous().numpy() for t in (means, quats, scales, viewmats, Ks)]
        g = [t.detach().to(means.dtype).contiguous().numpy() for t in (v_means2d, v_depths, v_conics, v_comps)]
        v_means = np.empty((N, 3), npd)
        v_quats = np.empty((N, 4), npd)
        v_scales = np.empty((N, 3), npd)
        parts = np.empty(((N + kp.CHUNK - 1) // kp.CHUNK, C, 12), np.float64)
        kp.project_bwd(*a, width, height, eps2d, radii, conics, comps, *g, antialiased, v_means, v_quats, v_scales, parts)
        v_view = None
        if ctx.needs_input_grad[4]:
            red = np.empty((C, 12), np.float64)
            kp.reduce_view_grads(parts, red)
            v_view = torch.zeros((C, 4, 4), dtype=means.dtype)
            v_view[:, :3, :] = torch.from_numpy(red.astype(npd)).reshape(C, 3, 4)
        return (
            torch.from_numpy(v_means),
            torch.from_numpy(v_quats),
            torch.from_numpy(v_scales),
            None,
            v_view,
            None,
            None,
            None,
            None,
            None,
            None,
            None,
            None,
        )


def project_fused(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    eps2d: float,
    near_plane: float,
    far_plane: float,
    radius_clip: float = 0.0,
    antialiased: bool = False,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Numba projection (CPU tensors, all of one float dtype); same outputs as :func:`project_torch`."""
    return _ProjectFn.apply(
        means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near_plane, far_plane, radius_clip, antialiased
    )
