"""The INRIA 3DGS PLY, exactly as the reference implementation's ``save_ply`` lays it out.

Fields, float32 little-endian, in this order: ``x y z nx ny nz f_dc_0..2 f_rest_0..44 opacity
scale_0..2 rot_0..3``; normals zero, ``f_rest`` channel-major (``f_rest_{c*15+k}`` is SH coefficient
k+1 of colour channel c), spherical harmonics zero-padded to degree 3, log scales, logit opacities,
wxyz quaternions. Viewers that read the file by field name accept gsplat's shorter layout (what
``asyncevgs train`` writes as RUN/point_cloud.ply); INRIA's own SIBR viewer reads the vertex records
as a fixed struct, so only this one loads there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from torch import Tensor

from asyncevgs.fileio import atomic_path

SH_REST = 15  # degree 3: 16 coefficients per channel, the DC term apart


def inria_fields() -> list[str]:
    """The vertex properties of an INRIA 3DGS PLY, in file order."""
    return (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(3 * SH_REST)]
        + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    )


def inria_rows(params: dict[str, Tensor]) -> np.ndarray:
    """[N, 62] float32 rows in :func:`inria_fields` order from trained parameters (means [N,3], scales
    (log) [N,3], quats [N,4], opacities (logit) [N], sh0 [N,1,3], shN [N,K,3], K <= 15)."""
    g = {k: v.detach().cpu().float().numpy() for k, v in params.items()}
    n = len(g["means"])
    rest = np.zeros((n, SH_REST, 3), np.float32)
    k = g["shN"].reshape(n, -1, 3).shape[1]
    rest[:, :k] = g["shN"].reshape(n, -1, 3)
    return np.concatenate(
        [
            g["means"],
            np.zeros((n, 3), np.float32),
            g["sh0"].reshape(n, 3),
            rest.transpose(0, 2, 1).reshape(n, -1),
            g["opacities"].reshape(n, 1),
            g["scales"],
            g["quats"],
        ],
        axis=1,
    ).astype("<f4")


def write_inria_ply(path: str | Path, params: dict[str, Tensor]) -> int:
    """Write the INRIA 3DGS PLY of ``params`` to ``path`` atomically; returns the Gaussian count."""
    rows = inria_rows(params)
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {len(rows)}\n"
    header += "".join(f"property float {name}\n" for name in inria_fields()) + "end_header\n"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header.encode("ascii"))
            f.write(np.ascontiguousarray(rows).tobytes())
    return len(rows)
