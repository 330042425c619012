"""meta contents, absgrad, input validation, CPU safety of the gsplat imports, DefaultStrategy on CPU."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.render import rasterization

from .conftest import make_scene


def _args(s: dict) -> dict:
    return {k: s[k] for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "width", "height")}


def test_meta_layout_and_absgrad() -> None:
    s = make_scene(20, n=50, n_cameras=3, dtype=torch.float32)
    col, alp, meta = rasterization(**_args(s), absgrad=True)
    C, N = 3, 50
    assert meta["radii"].dtype == torch.int32 and meta["radii"].shape == (C, N, 2)
    assert meta["means2d"].shape == (C, N, 2) and meta["depths"].shape == (C, N)
    assert meta["conics"].shape == (C, N, 3) and meta["opacities"].shape == (C, N)
    assert (meta["width"], meta["height"], meta["n_cameras"]) == (40, 30, C)
    assert meta["gaussian_ids"] is None
    assert meta["isect_offsets"].shape == (C, meta["tile_height"], meta["tile_width"])
    meta["means2d"].retain_grad()
    (col.sum() + alp.sum()).backward()
    grad, absgrad = meta["means2d"].grad, meta["means2d"].absgrad
    assert grad.shape == absgrad.shape == (C, N, 2)
    assert (absgrad >= grad.abs() - 1e-6).all()  # sum of |.| >= |sum|
    visible = (meta["radii"] > 0).all(-1)
    assert float(absgrad[visible].sum()) > 0 and float(absgrad[~visible].abs().sum()) == 0


def test_input_validation() -> None:
    s = make_scene(21, n=5, n_cameras=1)
    a = _args(s)
    with pytest.raises(ShapeError):
        rasterization(**{**a, "quats": a["quats"][:, :3]})
    with pytest.raises(ShapeError):
        rasterization(**{**a, "Ks": a["Ks"][:, :2]})
    with pytest.raises(ShapeError):
        rasterization(**{**a, "colors": torch.rand(4, 3, dtype=torch.float64)})
    with pytest.raises(InputError):
        rasterization(**a, render_mode="RGBD")
    with pytest.raises(InputError):
        rasterization(**a, rasterize_mode="fancy")
    with pytest.raises(InputError):
        rasterization(**a, packed=True)
    with pytest.raises(InputError):
        rasterization(**a, backend="gsplat")
    with pytest.raises(InputError):
        rasterization(**a, camera_model="fisheye")


def test_cpu_path_never_loads_gsplat_cuda_backend() -> None:
    code = (
        "import sys, torch\n"
        "from asyncevgs.render import rasterization, DefaultStrategyFixed\n"
        "m = torch.zeros(3, 3); m[:, 2] = 2\n"
        "q = torch.tensor([[1.0, 0, 0, 0]]).repeat(3, 1)\n"
        "K = torch.tensor([[[20.0, 0, 8], [0, 20, 8], [0, 0, 1]]])\n"
        "rasterization(m, q, torch.full((3, 3), 0.1), torch.full((3,), 0.5), torch.rand(3, 3), torch.eye(4)[None], K, 16, 16)\n"
        "bad = [k for k in sys.modules if k.startswith('gsplat') and (k.endswith('_backend') or k.endswith('_C'))]\n"
        "print('BAD', bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=170)
    assert out.returncode == 0, out.stderr
    assert "BAD []" in out.stdout


def _train(strategy, steps: int, seed: int = 0):
    torch.manual_seed(seed)
    s = make_scene(22, n=60, n_cameras=2, width=48, height=32, dtype=torch.float32)
    target, _, _ = rasterization(**_args(make_scene(23, n=60, n_cameras=2, width=48, height=32, dtype=torch.float32)))
    target = target.detach()
    params = torch.nn.ParameterDict(
        {
            "means": s["means"].detach().clone(),
            "scales": torch.log(s["scales"].detach().clone()),
            "quats": s["quats"].detach().clone(),
            "opacities": torch.logit(s["opacities"].detach().clone()),
            "colors": s["colors"].detach().clone(),
        }
    )
    with torch.no_grad():
        params["opacities"][:5] = -8.0  # these get pruned at the first refinement
    opts = {k: torch.optim.Adam([p], lr=1e-2) for k, p in params.items()}
    strategy.check_sanity(params, opts)
    state = strategy.initialize_state(scene_scale=1.0)
    history = []
    for step in range(steps):
        col, alp, info = rasterization(
            params["means"],
            params["quats"],
            torch.exp(params["scales"]),
            torch.sigmoid(params["opacities"]),
            params["colors"],
            s["viewmats"].detach(),
            s["Ks"],
            s["width"],
            s["height"],
            absgrad=strategy.absgrad,
        )
        loss = (col - target).abs().mean()
        strategy.step_pre_backward(params, opts, state, step, info)
        loss.backward()
        strategy.step_post_backward(params, opts, state, step, info)
        for o in opts.values():
            o.step()
            o.zero_grad(set_to_none=True)
        opa = torch.sigmoid(params["opacities"].detach())
        history.append((len(params["means"]), float(opa.max()), float(opa.min())))
    return history


@pytest.mark.parametrize("absgrad", [False, True])
def test_default_strategy_grows_and_prunes_on_cpu(absgrad: bool) -> None:
    from asyncevgs.render import DefaultStrategyFixed

    strat = DefaultStrategyFixed(
        refine_start_iter=1, refine_every=3, reset_every=1000, grow_grad2d=1e-5, prune_opa=0.005, absgrad=absgrad
    )
    hist = _train(strat, steps=4)
    n_before, n_after = hist[2][0], hist[3][0]
    assert n_before == 60 and hist[2][2] < 0.005  # the 5 transparent ones are still there
    # step 3 refines: with a tiny gradient threshold most Gaussians split (grow), and the 5
    # transparent ones are pruned
    assert n_after > n_before + 20
    assert hist[3][2] >= 0.005


def test_opacity_reset_fires_at_reset_every() -> None:
    from gsplat.strategy import DefaultStrategy

    from asyncevgs.render import DefaultStrategyFixed
    from asyncevgs.render.strategy import reset_bug_present

    assert reset_bug_present()  # gsplat 1.5.3: drop the workaround once this fails
    kw = dict(refine_start_iter=100, refine_every=100, reset_every=3, prune_opa=0.005)
    fixed = _train(DefaultStrategyFixed(**kw), steps=4)
    stock = _train(DefaultStrategy(**kw), steps=4)
    cap = 2 * 0.005
    assert fixed[2][1] > cap  # before the reset step opacities are unconstrained
    assert fixed[3][1] <= cap + 0.01  # reset at step 3 (then one Adam step of lr 1e-2 in logit space)
    assert stock[3][1] > cap + 0.01  # the stock 1.5.3 strategy never resets
