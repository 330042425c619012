"""Projection and SH against gsplat 1.5.3's own pure-torch implementations (CPU-safe modules)."""

from __future__ import annotations

import pytest
import torch
from gsplat.cuda._torch_impl import _fully_fused_projection, _quat_scale_to_covar_preci, _spherical_harmonics

from asyncevgs.render.project import project_fused, project_torch
from asyncevgs.render.sh import spherical_harmonics

from .conftest import make_scene


@pytest.mark.parametrize("degree", [0, 1, 2, 3, 4])
def test_sh_matches_gsplat_torch(degree: int) -> None:
    g = torch.Generator().manual_seed(degree)
    dirs = torch.randn(50, 3, generator=g, dtype=torch.float64)
    coeffs = torch.randn(50, 25, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(spherical_harmonics(degree, dirs, coeffs), _spherical_harmonics(degree, dirs, coeffs))


@pytest.mark.parametrize("project", [project_fused, project_torch])
def test_projection_matches_gsplat_torch(project) -> None:
    s = make_scene(40, n=80, n_cameras=3)
    args = [s[k].detach() for k in ("means", "quats", "scales", "opacities", "viewmats")] + [s["Ks"]]
    radii, means2d, depths, conics, comps = project(*args, s["width"], s["height"], 0.3, 0.01, 1e10, 0.0, True)
    covars, _ = _quat_scale_to_covar_preci(args[1], args[2], compute_preci=False, triu=False)
    g_radii, g_means2d, g_depths, g_conics, g_comps = _fully_fused_projection(
        args[0], covars, args[4], args[5], s["width"], s["height"], calc_compensations=True
    )
    vis = (radii > 0).all(-1)
    assert int(vis.sum()) > 100
    # gsplat's torch version uses a fixed 3.33-sigma radius; ours adds the CUDA opacity-aware bound
    assert ((radii <= g_radii) | ~vis[..., None]).all()
    torch.testing.assert_close(means2d[vis], g_means2d[vis])
    torch.testing.assert_close(depths, g_depths)
    torch.testing.assert_close(conics[vis], g_conics[vis])
    torch.testing.assert_close(comps[vis], g_comps[vis])
