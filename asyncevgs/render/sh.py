"""Real spherical harmonics up to degree 4, evaluated as gsplat 1.5.3 does (torch, autograd).

Basis order and constants follow Sloan, "Efficient Spherical Harmonic Evaluation" (JCGT 2013), the
same table gsplat's CUDA kernel uses; directions are normalised first.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from asyncevgs.errors import ShapeError

_C0 = 0.2820947917738781


def sh_bases(n_bases: int, dirs: Tensor) -> Tensor:
    """SH basis values [..., n_bases] at unit directions ``dirs`` [..., 3]; n_bases in {1,4,9,16,25}."""
    if n_bases not in (1, 4, 9, 16, 25):
        raise ShapeError(f"sh_bases: n_bases must be 1, 4, 9, 16 or 25, got {n_bases}")
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, _C0)]
    if n_bases > 1:
        a = -0.48860251190292
        out += [a * y, -a * z, a * x]
    if n_bases > 4:
        z2 = z * z
        tb = -1.092548430592079 * z
        ta = 0.5462742152960395
        c1 = x * x - y * y
        s1 = 2.0 * x * y
        out += [ta * s1, tb * y, 0.9461746957575601 * z2 - 0.3153915652525201, tb * x, ta * c1]
    if n_bases > 9:
        tc = -2.285228997322329 * z2 + 0.4570457994644658
        tb = 1.445305721320277 * z
        ta = -0.5900435899266435
        c2 = x * c1 - y * s1
        s2 = x * s1 + y * c1
        out += [ta * s2, tb * s1, tc * y, z * (1.865881662950577 * z2 - 1.119528997770346), tc * x, tb * c1, ta * c2]
    if n_bases > 16:
        td = z * (-4.683325804901025 * z2 + 2.007139630671868)
        tc = 3.31161143515146 * z2 - 0.47308734787878
        tb = -1.770130769779931 * z
        ta = 0.6258357354491763
        c3 = x * c2 - y * s2
        s3 = x * s2 + y * c2
        out += [
            ta * s3,
            tb * s2,
            tc * s1,
            td * y,
            1.984313483298443 * z2 * (1.865881662950577 * z2 - 1.119528997770346)
            - 1.006230589874905 * (0.9461746957575601 * z2 - 0.3153915652525201),
            td * x,
            tc * c1,
            tb * c2,
            ta * c3,
        ]
    return torch.stack(out, dim=-1)


def spherical_harmonics(degree: int, dirs: Tensor, coeffs: Tensor) -> Tensor:
    """Colours [..., 3] from SH ``coeffs`` [..., K, 3] (K >= (degree+1)^2) seen along ``dirs`` [..., 3].

    Only the first (degree+1)^2 coefficients are used (gsplat's "partial SH bands"); ``dirs`` need
    not be unit length. Returns the raw SH sum (gsplat adds 0.5 and clamps at 0 afterwards).
    """
    n = (degree + 1) ** 2
    if coeffs.shape[-1] != 3 or coeffs.shape[-2] < n:
        raise ShapeError(f"spherical_harmonics: coeffs must be [..., K>={n}, 3], got {tuple(coeffs.shape)}")
    bases = sh_bases(n, F.normalize(dirs, p=2, dim=-1))
    return (bases[..., None] * coeffs[..., :n, :]).sum(dim=-2)
