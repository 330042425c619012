"""The ``gt`` pose backend and the poses folder it writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from asyncevgs.cli import main
from asyncevgs.errors import InputError
from asyncevgs.fileio import write_image, write_json
from asyncevgs.poses.folder import load_poses
from asyncevgs.poses.gt import gt_poses, interpolate_pose
from asyncevgs.poses.ply import read_points_ply


def _cam(angle: float, centre: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ centre
    return T


def test_interpolate_pose_is_se3_midpoint_and_exact_at_knots() -> None:
    ts = np.array([0.0, 10.0])
    P = np.stack([_cam(0.0, np.zeros(3)), _cam(0.4, np.array([1.0, 0, 0]))])
    np.testing.assert_allclose(interpolate_pose(ts, P, 0.0), P[0], atol=1e-12)
    np.testing.assert_allclose(interpolate_pose(ts, P, 10.0), P[1], atol=1e-12)
    np.testing.assert_allclose(interpolate_pose(ts, P, 5.0), _cam(0.2, np.array([0.5, 0, 0])), atol=1e-12)
    with pytest.raises(InputError, match="outside"):
        interpolate_pose(ts, P, 11.0)


def _scene(root: Path, n: int = 4, size=(40, 30)) -> Path:
    rng = np.random.default_rng(0)
    K = [[30.0, 0, 20], [0, 30.0, 15], [0, 0, 1]]
    frames = []
    for i in range(n):
        rel = f"rgb/{i:06d}.png"
        write_image(root / rel, rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
        frames.append(
            {
                "name": f"rgb/{i:06d}",
                "camera": "rgb",
                "width": size[0],
                "height": size[1],
                "K": K,
                "camera_from_world": _cam(0.02 * i, np.array([0.1 * i, 0, 0])).tolist(),
                "file": rel,
            }
        )
    for j in range(3):  # GT event cameras at 0, 1000, 2000 us
        frames.append(
            {
                "name": f"event/{j:06d}",
                "camera": "event",
                "width": 32,
                "height": 24,
                "K": K,
                "camera_from_world": _cam(0.0, np.array([0.1 * j, 0.01, 0])).tolist(),
                "t_us": 1000 * j,
            }
        )
    write_json(root / "gt" / "cameras.json", frames)
    write_json(root / "scene.json", {"format_version": 1})
    return root


def test_gt_backend_writes_the_contract(tmp_path: Path) -> None:
    scene = _scene(tmp_path / "scene")
    e2v = tmp_path / "e2v"
    rng = np.random.default_rng(1)
    entries = []
    for k, t in enumerate([500, 1500, 2500]):  # 2500 lies past the GT range and is left out
        write_image(e2v / f"frame_{k:05d}.png", rng.integers(0, 255, (24, 32), dtype=np.uint8))
        entries.append({"file": f"frame_{k:05d}.png", "t_us": t})
    write_json(e2v / "frames.json", {"frames": entries})
    rep = gt_poses(scene, tmp_path / "poses", e2v, seed=0)
    assert rep["rgb_registered"] == 4 and rep["event_frames"] == 2
    poses = load_poses(tmp_path / "poses", scene)
    rgb, ev = poses.rgb_frames(), poses.event_frames()
    assert [f["file"] for f in rgb] == [f"rgb/{i:06d}.png" for i in range(4)]
    assert [f["file"] for f in ev] == ["event_frames/frame_00000.png", "event_frames/frame_00001.png"]
    assert [f["t_us"] for f in ev] == [500, 1500]
    assert all((tmp_path / "poses" / f["file"]).is_file() for f in ev)
    np.testing.assert_allclose(np.array(ev[0]["camera_from_world"]), _cam(0.0, np.array([0.05, 0.01, 0])), atol=1e-12)
    pc = read_points_ply(poses.points_path)
    assert len(pc) > 0 and rep["points"]["method"] in ("triangulated", "sampled")
    # an existing folder is refused and left as it was
    with pytest.raises(InputError, match="overwrite"):
        gt_poses(scene, tmp_path / "poses")
    assert load_poses(tmp_path / "poses").event_frames()


def test_gt_backend_errors(tmp_path: Path, capsys) -> None:
    scene = _scene(tmp_path / "scene")
    (scene / "gt" / "cameras.json").unlink()
    assert main(["poses", str(scene), "--out", str(tmp_path / "p"), "--backend", "gt"]) == 1
    assert "gt/cameras.json" in capsys.readouterr().err
    assert main(["poses", str(scene), "--out", str(tmp_path / "p")]) == 1  # auto needs E2V frames
    assert "--frames E2V_DIR is required" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()
    rep = gt_poses(_scene(tmp_path / "s3"), tmp_path / "new" / "nested" / "poses")  # parents are created
    assert rep["rgb_registered"] == 4 and (tmp_path / "new" / "nested" / "poses" / "points.ply").is_file()
    with pytest.raises(InputError, match="outside the scene"):
        gt_poses(_scene(tmp_path / "s2"), tmp_path / "s2" / "poses")


def test_load_poses_names_the_problem(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cameras.json missing"):
        load_poses(tmp_path)
    (tmp_path / "cameras.json").write_text(json.dumps([{"name": "a", "camera": "rgb"}]))
    with pytest.raises(InputError, match="'K'"):
        load_poses(tmp_path)
