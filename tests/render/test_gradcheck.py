"""float64 gradcheck of the numba path for every differentiable input, on tiny scenes."""

from __future__ import annotations

import pytest
import torch

from asyncevgs.render import rasterization

from .conftest import INPUTS, make_scene


def _check(seed: int, name: str, sh: int | None = None, **kw) -> None:
    s = make_scene(seed, n=6, n_cameras=2, width=20, height=14, sh=sh)
    fixed = {k: s[k].detach() for k in INPUTS}

    def f(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        args = dict(fixed)
        args[name] = x
        col, alp, _ = rasterization(
            args["means"],
            args["quats"],
            args["scales"],
            args["opacities"],
            args["colors"],
            args["viewmats"],
            s["Ks"],
            s["width"],
            s["height"],
            backgrounds=args["backgrounds"],
            sh_degree=sh,
            backend="numba",
            **kw,
        )
        return col, alp

    x = fixed[name].clone().requires_grad_()
    # fast_mode checks random projections v^T J u: a full Jacobian would need one backward per pixel
    assert torch.autograd.gradcheck(f, (x,), eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


@pytest.mark.parametrize("name", INPUTS)
def test_gradcheck_classic(name: str) -> None:
    _check(11, name)


@pytest.mark.parametrize("name", ["means", "scales", "quats", "opacities", "viewmats"])
def test_gradcheck_antialiased_ed(name: str) -> None:
    _check(12, name, rasterize_mode="antialiased", render_mode="RGB+ED")


@pytest.mark.parametrize("name", ["means", "colors", "viewmats"])
def test_gradcheck_sh(name: str) -> None:
    _check(13, name, sh=2)
