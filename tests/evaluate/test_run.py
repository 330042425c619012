"""``asyncevgs eval`` on a toy run: metrics.json, renders, and the Sim(3) protocol end to end."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from asyncevgs.cli import main
from asyncevgs.errors import InputError
from asyncevgs.evaluate.align import Sim3
from asyncevgs.evaluate.run import EvalConfig, evaluate_run, se3_exp
from asyncevgs.fileio import write_json
from asyncevgs.train import checkpoint as ckpt
from asyncevgs.train.config import StrategyConfig, TrainConfig
from asyncevgs.train.run import train_run


@pytest.fixture(scope="module")
def toy_run(toy_scene: Path, toy_poses: Path, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("eval") / "run"
    cfg = TrainConfig(
        max_steps=150,
        sh_degree=0,
        checkpoint_every=10**6,
        num_train_renders=0,
        strategy=StrategyConfig(refine_start_iter=20, refine_stop_iter=120, refine_every=20, reset_every=10**6),
    )
    train_run(toy_scene, toy_poses, run, cfg, progress=False, tensorboard=False)
    return run


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b.T
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def _transformed_copy(run: Path, out: Path, S: Sim3) -> None:
    """The same run expressed in another world frame: splats and cameras mapped by S."""
    from scipy.spatial.transform import Rotation

    shutil.copytree(run, out)
    d = ckpt.load(run / "splats.ckpt")
    p = {k: v.clone() for k, v in d["params"].items()}
    p["means"] = torch.from_numpy(S.apply_points(p["means"].double().numpy())).float()
    p["scales"] = p["scales"] + float(np.log(S.scale))
    xyzw = Rotation.from_matrix(S.R).as_quat()
    qn = p["quats"].double().numpy()
    qn = qn / np.linalg.norm(qn, axis=1, keepdims=True)
    p["quats"] = torch.from_numpy(_quat_mul(np.r_[xyzw[3], xyzw[:3]], qn)).float()
    ckpt.save(out / "splats.ckpt", {**d, "params": p})
    cams = json.loads((run / "cameras.json").read_text())
    for f in cams:
        f["camera_from_world"] = S.apply_camera_from_world(np.array(f["camera_from_world"])).tolist()
    write_json(out / "cameras.json", cams)


def test_eval_writes_metrics_and_renders(toy_run: Path, toy_scene: Path) -> None:
    m = evaluate_run(toy_run, toy_scene, EvalConfig(refine_steps=20), progress=False)
    for k in (
        "psnr",
        "ssim",
        "lpips",
        "lpips_reason",
        "psnr_aligned",
        "ssim_aligned",
        "views",
        "method",
        "protocol",
        "train_seconds",
        "num_gaussians",
    ):
        assert k in m, k
    assert json.loads((toy_run / "metrics.json").read_text())["psnr"] == m["psnr"]
    assert [v["name"] for v in m["views"]] == ["rgb_test/000000", "rgb_test/000001"]
    assert m["method"] == "3dgs" and 18 < m["psnr_aligned"] < 60 and 0 < m["ssim"] <= 1
    assert m["psnr"] >= m["psnr_aligned"] - 1e-6  # refinement keeps the pose of the lowest loss
    assert m["lpips"] is None and m["lpips_reason"]  # no weights on these machines
    assert len(list((toy_run / "eval").glob("*.png"))) == 4
    np.testing.assert_allclose(Sim3.from_json(m["protocol"]["sim3"]).matrix(), np.eye(4), atol=1e-9)


def test_eval_recovers_a_known_similarity(toy_run: Path, toy_scene: Path, tmp_path: Path) -> None:
    """A run whose world frame differs from GT by a Sim(3) scores the same: the fit recovers it."""
    from scipy.spatial.transform import Rotation

    S = Sim3(2.5, Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix(), np.array([1.0, -2.0, 0.5]))
    _transformed_copy(toy_run, tmp_path / "moved", S)
    a = evaluate_run(toy_run, toy_scene, EvalConfig(refine_steps=0), progress=False)
    b = evaluate_run(tmp_path / "moved", toy_scene, EvalConfig(refine_steps=0), progress=False)
    fitted = Sim3.from_json(b["protocol"]["sim3"])  # maps the run's cameras onto GT: S^-1
    np.testing.assert_allclose(fitted.matrix(), S.inverse().matrix(), atol=1e-5)
    assert abs(a["psnr_aligned"] - b["psnr_aligned"]) < 0.05


def test_pose_refinement_recovers_a_perturbed_test_pose(toy_run: Path, toy_scene: Path) -> None:
    from asyncevgs.evaluate.run import load_splats, refine_pose, render

    params, deg = load_splats(toy_run)
    gt = [f for f in json.loads((toy_scene / "gt" / "cameras.json").read_text()) if f["name"] == "rgb_test/000000"][0]
    T = torch.tensor(gt["camera_from_world"], dtype=torch.float32)
    K = torch.tensor(gt["K"], dtype=torch.float32)
    with torch.no_grad():
        target = render(params, deg, T, K, 48, 32).clamp(0, 1)
    T0 = se3_exp(torch.tensor([0.01, -0.015, 0.0, 0.02, 0.0, -0.02])) @ T
    Tr, _ = refine_pose(params, deg, T0, K, target, 0.5, EvalConfig(refine_steps=100))
    assert float((Tr - T).abs().max()) < 0.4 * float((T0 - T).abs().max())


def test_eval_errors(toy_run: Path, toy_scene: Path, tmp_path: Path, capsys) -> None:
    bare = tmp_path / "bare"
    shutil.copytree(toy_scene, bare)
    shutil.rmtree(bare / "rgb_test")
    with pytest.raises(InputError, match="rgb_test"):
        evaluate_run(toy_run, bare, progress=False)
    assert main(["eval", str(tmp_path), "--scene", str(toy_scene)]) == 1
    assert "not a finished run folder" in capsys.readouterr().err
