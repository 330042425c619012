"""The estimated pose backends on a small simulated scene, and their refusals of bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asyncevgs.errors import InputError
from asyncevgs.poses.estimate import estimate_poses, rgb_times_us
from asyncevgs.poses.folder import load_poses
from asyncevgs.poses.gt import gt_event_frames, gt_pose_errors
from asyncevgs.scene import load_scene


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> tuple[Path, Path]:
    from asyncevgs.synth.simulate import (
        EventCameraConfig,
        RgbCameraConfig,
        SimConfig,
        simulate,
    )

    root = tmp_path_factory.mktemp("rig")
    cfg = SimConfig(
        preset="room",
        duration_s=1.0,
        n_test=1,
        texture_size=256,
        severity_px=6.0,
        event_ss=1,
        sharp_ss=1,
        noise="clean",
        seed=1,
        rgb=RgbCameraConfig(width=160, height=96),
        event=EventCameraConfig(width=160, height=96),
        gt_event_rate_hz=40.0,
    )
    simulate(cfg, root / "scene", progress=False)
    return root / "scene", gt_event_frames(load_scene(root / "scene"), root / "frames", 30)


def _errors(scene: Path, poses: Path, cam: str) -> tuple[float, float]:
    """Median centre error (% of the GT extent) and rotation error (deg) after a Sim3 fit."""
    e = gt_pose_errors(load_scene(scene), json.loads((poses / "cameras.json").read_text()))[0][cam]
    return e["centre_pct_median"], e["rot_deg_median"]


def test_rig_poses_every_frame_of_both_cameras(sim, tmp_path):
    scene, frames = sim
    out = tmp_path / "poses"
    rep = estimate_poses(scene, frames, out, "rig", seed=0)
    n_rgb = len(list((scene / "rgb").glob("*.png")))
    assert rep["backend"] == "rig" and rep["registered"] == {"rgb": [n_rgb, n_rgb], "event": [30, 30]}
    p = load_poses(out, scene)
    assert len(p.rgb_frames()) == n_rgb and len(p.event_frames()) == 30
    assert {f["file"] for f in p.rgb_frames()} == {f"rgb/{i:06d}.png" for i in range(n_rgb)}
    assert all((out / f["file"]).is_file() for f in p.event_frames())
    rig = json.loads((out / "rig.json").read_text())
    assert set(rig) >= {"event_from_rgb", "clock"} and set(rig["clock"]) == {"a", "b"}
    assert set(rep["placed_by"].values()) <= {"sfm", "trajectory", "rig", "pnp"}
    assert rep["points"]["method"] == "triangulated" and rep["points"]["n_points"] > 200
    assert rep["rgb_pnp_stage2"] >= rep["rgb_pnp_stage1"] >= 3  # guided matching finds more, never fewer
    assert rep["points"]["n_gray"] < rep["points"]["n_points"] / 10  # event-only points get RGB colours
    for cam in ("rgb", "event"):  # loose bounds: accuracy is bench/poses.py's job
        centre, rot = _errors(scene, out, cam)
        assert centre < 6.0 and rot < 4.0, (cam, centre, rot)
    # the clock offset is recovered to within a frame interval (66 ms at 15 fps)
    g = json.loads((scene / "gt" / "rig.json").read_text())["clock"]
    a = 1 + g["drift"]
    tm = 1e6 * np.mean(rgb_times_us(load_scene(scene))[0]) / 1e6
    err_us = (rig["clock"]["a"] * tm + rig["clock"]["b"]) - (a * tm + 1e6 * (g["event_offset_s"] - a * g["rgb_offset_s"]))
    assert abs(err_us) < 66_000


def _refused(scene: Path, frames: Path, out: Path, match: str, backend: str = "rig") -> None:
    with pytest.raises(InputError, match=match) as e:
        estimate_poses(scene, frames, out, backend)
    assert "\n" not in str(e.value)
    assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))


def test_bad_inputs_give_one_line_and_write_nothing(sim, tmp_path):
    scene, frames = sim
    out = tmp_path / "poses"
    empty = tmp_path / "empty"
    empty.mkdir()
    _refused(scene, empty, out, "frames.json missing")
    _refused(scene, tmp_path / "nope", out, "does not exist")
    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(frames / "frame_00000.png", one)
    (one / "frames.json").write_text(json.dumps({"frames": [{"file": "frame_00000.png", "t_us": 5}]}))
    _refused(scene, one, out, "at least 2 event frames")
    small = tmp_path / "small"
    small.mkdir()
    for k in range(3):
        Image.new("L", (80, 48)).save(small / f"f{k}.png")
    (small / "frames.json").write_text(json.dumps({"frames": [{"file": f"f{k}.png", "t_us": k} for k in range(3)]}))
    _refused(scene, small, out, "80x48 but the event camera is 160x96")
    (empty / "frames.json").write_text(json.dumps({"frames": []}))
    _refused(scene, empty, out, "holds no frames")
    _refused(scene, frames, scene / "inside", "outside the scene folder")


def test_rig_without_rgb_times_refuses(sim, tmp_path):
    scene, frames = sim
    bare = tmp_path / "scene"
    shutil.copytree(scene, bare)
    meta = json.loads((bare / "scene.json").read_text())
    for f in meta["rgb_camera"]["frames"]:
        del f["t_s"]
    del meta["rgb_camera"]["fps"]
    (bare / "scene.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="needs RGB frame times"):
        rgb_times_us(load_scene(bare))


def test_rig_with_too_few_rgb_registrations_exits_without_output(sim, tmp_path):
    """RGB frames that match nothing (noise images) cannot register: rig refuses, auto falls back."""
    scene, frames = sim
    noisy = tmp_path / "scene"
    shutil.copytree(scene, noisy)
    rng = np.random.default_rng(0)
    for p in sorted((noisy / "rgb").glob("*.png")):
        Image.fromarray(rng.integers(0, 256, (96, 160, 3), dtype=np.uint8)).save(p)
    _refused(noisy, frames, tmp_path / "poses", r"only 0 of \d+ RGB frames register .*need 3")
    # auto falls back to colmap, which cannot register noise either: its own one-line refusal
    _refused(noisy, frames, tmp_path / "poses", "colmap: the joint reconstruction registered no RGB frame", "auto")


def test_vggt_backend_without_package_or_checkpoint_says_how_to_get_them(sim, tmp_path, capsys, monkeypatch):
    from asyncevgs.cli import main

    scene, frames = sim
    monkeypatch.delenv("ASYNCEVGS_VGGT_CHECKPOINT", raising=False)
    args = ["poses", str(scene), "--frames", str(frames), "--out", str(tmp_path / "p"), "--backend", "vggt"]
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "checkpoint" in err
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"")
    assert main([*args, "--vggt-checkpoint", str(ckpt)]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "pip install" in err  # the official package is not installed here
    assert not (tmp_path / "p").exists()
