"""gsplat CUDA against our CPU kernels (needs a CUDA GPU; skipped otherwise)."""

from __future__ import annotations

import pytest
import torch

from asyncevgs.render import rasterization

from .conftest import INPUTS, make_scene

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")]


@pytest.mark.parametrize("mode", ["classic", "antialiased"])
def test_gsplat_cuda_matches_cpu(mode: str) -> None:
    res = {}
    for dev in ("cpu", "cuda"):
        s = make_scene(30, n=300, n_cameras=2, width=64, height=48, dtype=torch.float32)
        args = {k: (s[k].detach().to(dev).requires_grad_() if k in INPUTS else s[k]) for k in s}
        args["Ks"] = s["Ks"].to(dev)
        col, alp, _ = rasterization(**args, rasterize_mode=mode, render_mode="RGB+D")
        g = torch.Generator().manual_seed(1)
        w = torch.randn(col.shape, generator=g).to(dev)
        (col * w).sum().add(alp.sum()).backward()
        res[dev] = [col.detach().cpu(), alp.detach().cpu()] + [args[k].grad.cpu() for k in INPUTS]
    for name, a, b in zip(["colors_out", "alphas"] + list(INPUTS), res["cpu"], res["cuda"]):
        if name in ("colors_out", "alphas"):
            assert float((a - b).abs().max()) <= 1e-4 * max(1.0, float(b.abs().max())), name
        else:
            assert float((a - b).norm() / b.norm().clamp_min(1e-12)) <= 1e-3, name
