"""The shared trainer on toy inputs: overfitting, densification and opacity reset, NaN skip."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from asyncevgs.evaluate.metrics import psnr
from asyncevgs.train.config import StrategyConfig, TrainConfig
from asyncevgs.train.trainer import Trainer, view_order
from asyncevgs.train.views import Views


def _views(images: np.ndarray, cams: list[np.ndarray], K: np.ndarray) -> Views:
    return Views(
        [f"rgb/{i}" for i in range(len(cams))],
        torch.from_numpy(images).float(),
        torch.tensor(np.stack(cams), dtype=torch.float32),
        torch.tensor(np.stack([K] * len(cams)), dtype=torch.float32),
        1,
    )


def _no_refine(**kw) -> TrainConfig:
    return TrainConfig(
        max_steps=kw.pop("max_steps", 300),
        sh_degree=0,
        checkpoint_every=10**9,
        strategy=StrategyConfig(refine_start_iter=10**9, refine_stop_iter=10**9, reset_every=10**9),
        **kw,
    )


def test_view_order_visits_every_view_once_per_epoch() -> None:
    order = [view_order(3, s, 5) for s in range(15)]
    for e in range(3):
        assert sorted(order[5 * e : 5 * e + 5]) == [0, 1, 2, 3, 4]
    assert order != [view_order(4, s, 5) for s in range(15)]


def test_four_gaussians_overfit(toy) -> None:
    """4 Gaussians seen from 4 cameras: started from perturbed points and grey, training fits them."""
    K_TOY, render_toy, toy_cameras = toy.K, toy.render, toy.cameras
    g = toy.gaussians(4, seed=1)
    g["means"] = torch.tensor([[-0.5, -0.3, 3.0], [0.5, -0.3, 3.0], [-0.5, 0.3, 3.0], [0.5, 0.3, 3.0]])
    g["scales"] = torch.full((4, 3), 0.25)
    g["opacities"] = torch.full((4,), 0.9)
    cams = toy_cameras(4, -0.3, 0.3)
    imgs = np.stack([render_toy(g, T) for T in cams])
    xyz = g["means"].numpy() + np.random.default_rng(0).normal(0, 0.05, (4, 3))
    tr = Trainer(_no_refine(max_steps=600, init_opacity=0.5), _views(imgs, cams, K_TOY), xyz, np.full((4, 3), 0.5))
    with torch.no_grad():
        before = np.mean([psnr(tr.render(tr.views.viewmats[i], tr.views.Ks[i], 48, 32)[0][0], imgs[i]) for i in range(4)])
    for _ in range(600):
        tr.train_step()
    with torch.no_grad():
        after = np.mean([psnr(tr.render(tr.views.viewmats[i], tr.views.Ks[i], 48, 32)[0][0], imgs[i]) for i in range(4)])
    assert tr.num_gaussians == 4 and tr.skipped == 0
    assert after > 30.0 and after > before + 10.0, (before, after)


def _toy_trainer(toy, cfg: TrainConfig) -> Trainer:
    g = toy.gaussians()
    cams = toy.cameras(4, -0.4, 0.4)
    imgs = np.stack([toy.render(g, T) for T in cams])
    rng = np.random.default_rng(0)
    xyz = np.c_[rng.uniform(-1, 1, 30), rng.uniform(-0.6, 0.6, 30), rng.uniform(2.6, 3.4, 30)]
    return Trainer(cfg, _views(imgs, cams, toy.K), xyz, np.full((30, 3), 0.5))


def test_densification_and_opacity_reset_fire(toy) -> None:
    cfg = TrainConfig(
        max_steps=60,
        sh_degree=0,
        strategy=StrategyConfig(refine_start_iter=5, refine_stop_iter=55, refine_every=10, reset_every=40, grow_grad2d=1e-5),
    )
    tr = _toy_trainer(toy, cfg)
    counts = []
    for _ in range(41):  # steps 0..40: the reset fires inside step 40
        tr.train_step()
        counts.append(tr.num_gaussians)
    assert max(counts) > 30, "densification never grew a Gaussian"
    opa = torch.sigmoid(tr.params["opacities"].detach())
    assert float(opa.max()) <= 2 * cfg.strategy.prune_opa + 1e-6, "opacity reset did not fire at its step"
    # and it fires only at its step: one step later opacities may move again but were all reset
    tr.train_step()
    assert float(torch.sigmoid(tr.params["opacities"].detach()).max()) < 0.05


def test_cap_bounds_growth(toy) -> None:
    cfg = TrainConfig(
        max_steps=60,
        sh_degree=0,
        strategy=StrategyConfig(
            refine_start_iter=5, refine_stop_iter=55, refine_every=10, reset_every=10**6, grow_grad2d=1e-6, cap_max=40
        ),
    )
    tr = _toy_trainer(toy, cfg)
    for _ in range(50):
        tr.train_step()
    assert 30 < tr.num_gaussians <= 40


def test_nan_step_is_skipped_and_counted(toy) -> None:
    tr = _toy_trainer(toy, _no_refine(max_steps=20))
    tr.views.images[1] = float("nan")  # every step on view 1 has a NaN loss
    bad = sum(view_order(0, s, 4) == 1 for s in range(12))
    for _ in range(12):
        out = tr.train_step()
        assert out["skipped"] in (0.0, 1.0)
    assert tr.skipped == bad > 0
    assert all(bool(torch.isfinite(p).all()) for p in tr.params.values())


def test_deblurgs_step_trains_the_mlp(toy) -> None:
    cfg = dataclasses.replace(_no_refine(max_steps=10), method="deblurgs")
    tr = _toy_trainer(toy, cfg)
    w0 = tr.mlp.head_p.weight.detach().clone()
    losses = [tr.train_step()["blur"] for _ in range(10)]
    assert np.isfinite(losses).all()
    assert not torch.equal(w0, tr.mlp.head_p.weight.detach())


@pytest.mark.parametrize("bad", ["nope"])
def test_unknown_preset(bad: str) -> None:
    from asyncevgs.train.config import preset

    with pytest.raises(KeyError, match="unknown preset"):
        preset(bad, "3dgs")
