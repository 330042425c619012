"""Stage 2 on the simulator's tiny scene: event views and counts, pose refinement, the event methods,
their run folders, ablations as weights, --stage1 reuse, resume equal to an uninterrupted run."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from asyncevgs.errors import InputError
from asyncevgs.train import checkpoint as ckpt
from asyncevgs.train.config import METHODS, StrategyConfig, TrainConfig, preset, stage1_config
from asyncevgs.train.pose_opt import CameraOpt, rotation_6d_to_matrix
from asyncevgs.train.run import split_steps, train_run


def _cfg(method: str, **kw) -> TrainConfig:
    base = preset("cpu", method)
    s2 = dataclasses.replace(base.stage2, stage1_steps=kw.pop("stage1_steps", 8), ref_refresh_every=4)
    base = dataclasses.replace(
        base,
        max_steps=kw.pop("max_steps", 12),
        sh_degree=1,
        sh_degree_interval=6,
        checkpoint_every=5,
        log_every=1,
        num_train_renders=1,
        stage2=s2,
        strategy=StrategyConfig(refine_start_iter=4, refine_stop_iter=10, refine_every=4, reset_every=8, grow_grad2d=2e-5),
    )
    return dataclasses.replace(base, **kw)


def _params(run: Path) -> dict[str, torch.Tensor]:
    return ckpt.load(run / "splats.ckpt")["params"]


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# ---- pose deltas ----------------------------------------------------------------------------------
def test_rotation_6d_is_orthonormal_and_identity_at_zero() -> None:
    R = rotation_6d_to_matrix(torch.randn(10, 6))
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(10, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(10), atol=1e-5)
    opt = CameraOpt(3)
    vm = torch.randn(3, 4, 4)
    assert torch.equal(opt(vm, torch.arange(3)), vm)  # zero delta: unchanged


def test_pose_delta_moves_the_camera_centre_by_dx_in_camera_axes(toy) -> None:
    opt = CameraOpt(1)
    with torch.no_grad():
        opt.embeds.weight[0, :3] = torch.tensor([0.1, -0.2, 0.05])
    T = torch.tensor(toy.cameras(1, 0.0, 0.0)[0], dtype=torch.float32)
    T2 = opt(T[None], torch.tensor([0]))[0]
    c = lambda M: -(M[:3, :3].T @ M[:3, 3])  # noqa: E731
    # camtoworld @ [I, dx]: the centre moves by R_cw dx, i.e. dx along the camera's own axes
    assert torch.allclose(c(T2) - c(T), T[:3, :3].T @ torch.tensor([0.1, -0.2, 0.05]), atol=1e-5)


def test_pose_refinement_recovers_a_perturbed_camera(toy) -> None:
    """Frozen toy Gaussians; a camera shifted by 3 cm is pulled back by the photometric gradient
    through the rasterizer's viewmat backward."""
    from asyncevgs.losses.blur import photometric_loss
    from asyncevgs.render import rasterization

    g = toy.gaussians()
    T = torch.tensor(toy.cameras(1, 0.1, 0.1)[0], dtype=torch.float32)
    K = torch.tensor(toy.K, dtype=torch.float32)
    target = torch.from_numpy(toy.render(g, T.numpy()))[None]
    T_bad = T.clone()
    T_bad[:3, 3] += torch.tensor([0.03, -0.02, 0.0])
    opt = CameraOpt(1)
    adam = torch.optim.Adam(opt.parameters(), lr=2e-3)

    def err() -> float:
        with torch.no_grad():
            return float((opt.refined(T_bad[None])[0][:3, 3] - T[:3, 3]).norm())

    e0 = err()
    for _ in range(150):
        vm = opt(T_bad[None], torch.tensor([0]))
        img, _, _ = rasterization(g["means"], g["quats"], g["scales"], g["opacities"], g["colors"], vm, K[None], toy.W, toy.H)
        photometric_loss(img, target, 0.2).backward()
        adam.step()
        adam.zero_grad()
    assert err() < 0.25 * e0, (e0, err())


# ---- configuration --------------------------------------------------------------------------------
def test_methods_and_ablations_set_their_parts() -> None:
    ours = preset("cpu", "ours").stage2
    assert ours.pose_opt and all(v > 0 for v in vars(ours.weights).values())
    ls = preset("cpu", "lsenerf").stage2
    assert not ls.pose_opt and (ls.weights.struct, ls.weights.reg_r, ls.weights.reg_e) == (0, 0, 0) and ls.weights.evs > 0
    assert not preset("cpu", "ours-no-pose-opt").stage2.pose_opt
    for name, term in (("ours-no-reg-r", "reg_r"), ("ours-no-struct", "struct"), ("ours-no-reg-e", "reg_e")):
        w = vars(preset("cpu", name).stage2.weights)
        assert w[term] == 0 and all(v > 0 for k, v in w.items() if k != term), name
    assert set(METHODS) >= {"3dgs", "deblurgs", "lsenerf", "ours"}
    s1 = stage1_config(preset("cpu", "ours"))
    assert s1.method == "deblurgs" and s1.max_steps == preset("cpu", "ours").stage2.stage1_steps
    assert preset("paper", "ours").max_steps == 30_000 and stage1_config(preset("paper", "ours")).max_steps == 10_000
    c = preset("cpu", "ours")
    c = dataclasses.replace(c, stage2=dataclasses.replace(c.stage2, stage1_max_width=160))
    assert stage1_config(c).max_width == 160 and c.max_width == 320
    # the demo preset: cpu's methods at 160 px under a lower cap, and ours' Stage 1 keeps that cap
    d, d1 = preset("demo", "ours"), stage1_config(preset("demo", "ours"))
    assert d.max_width == d1.max_width == 160 and d.strategy.cap_max == d1.strategy.cap_max < c.strategy.cap_max
    assert d1.max_steps == d.stage2.stage1_steps and d1.strategy.refine_stop_iter < d1.max_steps
    assert preset("demo", "3dgs").max_width == 160 and preset("demo", "3dgs").strategy.cap_max == d.strategy.cap_max


def test_max_steps_splits_in_the_schedules_proportion() -> None:
    cfg = dataclasses.replace(
        preset("cpu", "ours"), max_steps=900, stage2=dataclasses.replace(preset("cpu", "ours").stage2, stage1_steps=300)
    )
    assert split_steps(cfg, None) == (300, None)
    assert split_steps(cfg, 120) == (30, 90)
    assert split_steps(cfg, 10**6)[0] == 300


# ---- event views ----------------------------------------------------------------------------------
def test_event_views_counts_match_a_brute_force_count(event_scene, tmp_path: Path) -> None:
    from asyncevgs.events.open import open_events
    from asyncevgs.poses.folder import load_poses
    from asyncevgs.scene import load_scene
    from asyncevgs.train.event_views import attach_counts, load_event_views

    scene_dir, poses_dir = event_scene
    poses = load_poses(poses_dir, scene_dir)
    fr = poses.event_frames()
    ev = load_event_views(fr[::-1], [poses.image_path(f, scene_dir) for f in fr[::-1]], 0)  # sorted by t_us
    assert np.all(np.diff(ev.t_us) > 0) and ev.images.shape[-1] == 1 and len(ev) == 8
    scene = load_scene(scene_dir)
    W, H = ev.sensor
    attach_counts(ev, scene.events, W, H, tmp_path)
    with open_events(scene.events, W, H) as r:
        e = r.time_slice(int(ev.t_us[3]), int(ev.t_us[4]))
    brute = np.zeros((H, W))
    np.add.at(brute, (e.y.astype(int), e.x.astype(int)), e.p.astype(float))
    assert np.abs(brute).sum() > 0 and np.array_equal(ev.pair_counts(3).numpy(), brute.astype(np.float32))
    mtime = (tmp_path / "event_counts.npy").stat().st_mtime_ns
    attach_counts(ev, scene.events, W, H, tmp_path)  # same inputs: the cache is reused
    assert (tmp_path / "event_counts.npy").stat().st_mtime_ns == mtime
    with pytest.raises(InputError, match="event sensor"):
        attach_counts(ev, scene.events, W + 2, H, tmp_path)
    # at half resolution the counts are block means
    half = load_event_views(fr, [poses.image_path(f, scene_dir) for f in fr], W // 2)
    attach_counts(half, scene.events, W, H, tmp_path)
    assert half.factor == 2 and torch.allclose(
        half.pair_counts(3), torch.from_numpy(brute.reshape(H // 2, 2, W // 2, 2).mean(axis=(1, 3))).float()
    )


def test_event_views_refuse_bad_frames(event_scene) -> None:
    from asyncevgs.poses.folder import load_poses
    from asyncevgs.train.event_views import load_event_views

    scene_dir, poses_dir = event_scene
    poses = load_poses(poses_dir, scene_dir)
    fr = poses.event_frames()
    paths = [poses.image_path(f, scene_dir) for f in fr]
    with pytest.raises(InputError, match="at least 2 event views"):
        load_event_views(fr[:1], paths[:1], 0)
    dup = [dict(f) for f in fr[:2]]
    dup[1]["t_us"] = dup[0]["t_us"]
    with pytest.raises(InputError, match="share t_us"):
        load_event_views(dup, paths[:2], 0)


def test_event_method_without_event_views_is_refused(toy_scene: Path, toy_poses: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="event views"):
        train_run(toy_scene, toy_poses, tmp_path / "r", _cfg("lsenerf"), progress=False, tensorboard=False)


# ---- runs -----------------------------------------------------------------------------------------
def test_ours_runs_both_stages_and_writes_refined_cameras(event_scene, tmp_path: Path) -> None:
    scene_dir, poses_dir = event_scene
    run = tmp_path / "ours"
    s = train_run(scene_dir, poses_dir, run, _cfg("ours"), progress=False, tensorboard=False)
    assert s["complete"] and s["steps"] == 12 and s["stage1_steps"] == 8 and s["skipped_steps"] == 0
    assert s["event_views"] == 8 and s["pose_opt"] and s["pose_delta_max"]["translation"] > 0
    assert (run / "stage1" / "summary.json").is_file() and (run / "stage1.ckpt").is_file()
    assert s["train_seconds"] >= s["stage2_seconds"]  # Stage 1's time is counted
    log = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines()]
    assert {"blur", "struct", "evs", "reg_r", "reg_e"} <= set(log[-1])
    cams = json.loads((run / "cameras.json").read_text())
    given = {f["name"]: f for f in json.loads((poses_dir / "cameras.json").read_text())}
    assert {f["name"] for f in cams} == set(given) and all(f["refined"] for f in cams)
    moved = [np.abs(np.array(f["camera_from_world"]) - np.array(given[f["name"]]["camera_from_world"])).max() for f in cams]
    assert 0 < max(moved) < 0.05  # refined, by small deltas
    # the ablation without L_struct: same run without that term
    s2 = train_run(
        scene_dir, poses_dir, tmp_path / "nostruct", _cfg("ours-no-struct"), progress=False, tensorboard=False, stage1=run
    )
    log2 = [json.loads(ln) for ln in (tmp_path / "nostruct" / "log.jsonl").read_text().splitlines()]
    assert "struct" not in log2[-1] and "reg_e" in log2[-1]
    assert not (tmp_path / "nostruct" / "stage1").exists() and s2["stage1_source"].endswith("stage1.ckpt")
    assert _same(ckpt.load(run / "stage1.ckpt")["params"], ckpt.load(tmp_path / "nostruct" / "stage1.ckpt")["params"])


def test_lsenerf_trains_blur_and_evs_only(event_scene, tmp_path: Path) -> None:
    scene_dir, poses_dir = event_scene
    s = train_run(scene_dir, poses_dir, tmp_path / "ls", _cfg("lsenerf", max_steps=6), progress=False, tensorboard=False)
    log = json.loads((tmp_path / "ls" / "log.jsonl").read_text().splitlines()[-1])
    assert {"blur", "evs"} <= set(log) and not {"struct", "reg_r", "reg_e"} & set(log)
    assert not s["pose_opt"] and not (tmp_path / "ls" / "stage1").exists()
    cams = json.loads((tmp_path / "ls" / "cameras.json").read_text())
    assert not any(f.get("refined") for f in cams)
    with pytest.raises(InputError, match="--stage1"):
        train_run(scene_dir, poses_dir, tmp_path / "ls2", _cfg("lsenerf"), stage1=tmp_path / "ls", progress=False)


def test_ours_killed_in_stage2_and_resumed_equals_uninterrupted(event_scene, tmp_path: Path) -> None:
    scene_dir, poses_dir = event_scene
    cfg = _cfg("ours")
    cfg = dataclasses.replace(cfg, stage2=dataclasses.replace(cfg.stage2, learn_contrast=True))
    full = train_run(scene_dir, poses_dir, tmp_path / "full", cfg, progress=False, tensorboard=False)

    class Killed(Exception):
        pass

    def kill(trainer) -> None:
        if getattr(trainer, "events", None) is not None and trainer.step == 8:
            raise Killed

    with pytest.raises(Killed):
        train_run(scene_dir, poses_dir, tmp_path / "cut", cfg, progress=False, tensorboard=False, on_step=kill)
    res = train_run(scene_dir, poses_dir, tmp_path / "cut", cfg, resume=True, progress=False, tensorboard=False)
    assert res["steps"] == full["steps"] and res["contrast"] == full["contrast"] != 0.2
    assert _same(_params(tmp_path / "full"), _params(tmp_path / "cut"))
    a = json.loads((tmp_path / "full" / "cameras.json").read_text())
    b = json.loads((tmp_path / "cut" / "cameras.json").read_text())
    assert a == b


def test_ours_killed_in_stage1_and_resumed_equals_uninterrupted(event_scene, tmp_path: Path) -> None:
    scene_dir, poses_dir = event_scene
    cfg = _cfg("ours", max_steps=6)
    train_run(scene_dir, poses_dir, tmp_path / "full", cfg, progress=False, tensorboard=False)

    class Killed(Exception):
        pass

    def kill(trainer) -> None:
        if getattr(trainer, "events", None) is None and trainer.step == 7:  # Stage 1, after its checkpoint at 5
            raise Killed

    with pytest.raises(Killed):
        train_run(scene_dir, poses_dir, tmp_path / "cut", cfg, progress=False, tensorboard=False, on_step=kill)
    assert not (tmp_path / "cut" / "stage1.ckpt").exists()  # an unfinished Stage 1 is not G_ref
    res = train_run(scene_dir, poses_dir, tmp_path / "cut", cfg, resume=True, progress=False, tensorboard=False)
    assert res["complete"] and res["stage1_steps"] == 8
    assert _same(_params(tmp_path / "full"), _params(tmp_path / "cut"))


def test_ours_max_steps_then_resume_finishes_both_stages(event_scene, tmp_path: Path) -> None:
    scene_dir, poses_dir = event_scene
    cfg = _cfg("ours", max_steps=6)
    s = train_run(scene_dir, poses_dir, tmp_path / "r", cfg, stop_at=7, progress=False, tensorboard=False)
    assert not s["complete"] and not s["stage1_complete"] and s["stage1_steps"] == 4 and s["steps"] == 3
    assert not (tmp_path / "r" / "stage1.ckpt").exists()
    s = train_run(scene_dir, poses_dir, tmp_path / "r", cfg, resume=True, progress=False, tensorboard=False)
    assert s["complete"] and s["stage1_complete"] and s["stage1_steps"] == 8 and s["steps"] == 6
    assert _same(
        ckpt.load(tmp_path / "r" / "stage1.ckpt")["params"], ckpt.load(tmp_path / "r" / "stage1" / "splats.ckpt")["params"]
    )
    # an unfinished run cannot serve as --stage1; a finished one can
    cut = tmp_path / "cut"
    train_run(scene_dir, poses_dir, cut, cfg, stop_at=3, progress=False, tensorboard=False)
    with pytest.raises(InputError, match="did not finish|no stage1.ckpt"):
        train_run(scene_dir, poses_dir, tmp_path / "x", cfg, stage1=cut, progress=False, tensorboard=False)
    other = tmp_path / "other_poses"
    shutil.copytree(poses_dir, other)
    with pytest.raises(InputError, match="another poses folder"):
        train_run(scene_dir, other, tmp_path / "y", cfg, stage1=tmp_path / "r", progress=False, tensorboard=False)


def test_ours_without_event_views_is_refused_before_stage1(toy_scene: Path, toy_poses: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="event views"):
        train_run(toy_scene, toy_poses, tmp_path / "r", _cfg("ours"), progress=False, tensorboard=False)
    assert not (tmp_path / "r").exists()  # nothing trained, nothing written


@pytest.mark.parametrize("densify", [True, False])
def test_event_renders_feed_the_densification_only_when_asked(event_scene, tmp_path: Path, densify: bool) -> None:
    # an event render whose loss is small adds a camera with a near-zero gradient to gsplat's per-camera
    # average: lsenerf's Gaussians then grew to 12.8k instead of 19.5k on desk (bench/quality.py, session 18)
    from asyncevgs.train.run import load_event_data, load_training_data, make_trainer

    scene_dir, poses_dir = event_scene
    cfg = _cfg("lsenerf")
    cfg = dataclasses.replace(cfg, stage2=dataclasses.replace(cfg.stage2, densify_from_events=densify))
    trainer, _ = make_trainer(
        cfg, load_training_data(scene_dir, poses_dir, cfg), load_event_data(scene_dir, poses_dir, cfg), tmp_path
    )
    total, _, infos = trainer.losses(0, 0)
    total.backward()
    info = trainer.strategy_info(infos)
    n_rgb = trainer._n_rgb_infos
    assert (trainer.events.width, trainer.events.height) == (trainer.views.width, trainer.views.height)
    assert len(infos) == n_rgb + (2 if densify else 0)
    assert info["means2d"].shape[0] == 1 + (2 if densify else 0)


def test_train_cli_sets_the_event_loss_options_of_event_methods_only(tmp_path: Path) -> None:
    from asyncevgs.train.cli import Train

    base = dict(scene=tmp_path, poses=tmp_path, out=tmp_path / "run")
    s2 = Train(**base, method="ours", evs_gamma=1.0, evs_eps=1e-3, densify_from_events=True).config().stage2
    assert (s2.evs_gamma, s2.evs_eps, s2.densify_from_events) == (1.0, 1e-3, True)
    d = Train(**base, method="lsenerf").config().stage2
    assert (d.evs_gamma, d.evs_eps, d.densify_from_events) == (2.2, 1e-6, False)
    with pytest.raises(InputError, match="--evs-gamma needs an event method"):
        Train(**base, method="deblurgs", evs_gamma=2.0).config()
    with pytest.raises(InputError, match="--densify-from-events needs an event method"):
        Train(**base, method="3dgs", densify_from_events=True).config()
    from asyncevgs.options import check_options

    with pytest.raises(InputError, match="--evs-eps must be a positive number"):  # checked before any work
        check_options(Train(**base, method="ours", evs_eps=0.0))
    assert Train(**base, method="ours", reg_e_blur_sigma=2.0).config().stage2.reg_e_blur_sigma == 2.0
    assert d.reg_e_blur_sigma == 0.0
    for bad in (dict(method="lsenerf"), dict(method="ours-no-reg-e"), dict(method="ours", no_reg_e=True)):
        with pytest.raises(InputError, match="--reg-e-blur-sigma is an option of L_reg-e in ours"):
            Train(**base, **bad, reg_e_blur_sigma=2.0).config()
    with pytest.raises(InputError, match="--reg-e-blur-sigma must be"):
        check_options(Train(**base, method="ours", reg_e_blur_sigma=-1.0))


def test_configs_from_before_the_evs_options_keep_their_behaviour_and_refuse_a_resume(tmp_path: Path) -> None:
    from asyncevgs.train.config import from_json
    from asyncevgs.train.run import prepare_run_dir

    for method in ("lsenerf", "ours"):
        old = preset("cpu", method).to_json()
        for k in ("evs_gamma", "evs_eps", "densify_from_events"):
            del old["stage2"][k]
        s2 = from_json(old).stage2
        assert (s2.evs_gamma, s2.evs_eps, s2.densify_from_events) == (1.0, 1e-6, True)
        run = tmp_path / method
        run.mkdir()
        (run / "config.json").write_text(json.dumps(old))
        (run / "checkpoint.pt").write_bytes(b"")
        with pytest.raises(InputError, match="differ: stage2"):
            prepare_run_dir(run, preset("cpu", method), resume=True, overwrite=False)
    # methods without event views are untouched (their stage2 block is unused)
    d = preset("cpu", "deblurgs").to_json()
    del d["stage2"]["evs_gamma"]
    assert from_json(d) == preset("cpu", "deblurgs")


def test_reg_e_blur_sigma_reaches_the_trainers_l_reg_e(event_scene, tmp_path: Path, monkeypatch) -> None:
    import asyncevgs.train.stage2 as stage2
    from asyncevgs.train.run import load_event_data, load_training_data, make_trainer, splats_payload

    scene_dir, poses_dir = event_scene
    seen = []
    real = stage2.reg_event_loss
    monkeypatch.setattr(stage2, "reg_event_loss", lambda r, ref, s=0.0: seen.append(s) or real(r, ref, s))
    for sigma in (0.0, 2.0):
        cfg = _cfg("ours")
        cfg = dataclasses.replace(cfg, stage2=dataclasses.replace(cfg.stage2, reg_e_blur_sigma=sigma))
        training, events = load_training_data(scene_dir, poses_dir, cfg), load_event_data(scene_dir, poses_dir, cfg)
        plain, _ = make_trainer(dataclasses.replace(cfg, method="deblurgs"), training, None, tmp_path / f"p{sigma}")
        trainer, _ = make_trainer(cfg, training, events, tmp_path / f"o{sigma}", splats_payload(plain))
        trainer.losses(0, 0)
    assert seen == [0.0, 2.0]
