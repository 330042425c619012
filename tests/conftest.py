"""Shared fixtures: paths of the real recordings in ../shared/data (read-only; a test that needs them
skips where ../shared is missing, and fails under CI=true), and a toy scene made
of Gaussians (a scene folder with rgb/, rgb_test/, scene.json, gt/cameras.json, and its ``gt`` poses
folder) small enough that training steps take milliseconds."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

if TYPE_CHECKING:
    import torch

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL_EVENTS = SHARED / "data" / "real-events"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    try:
        import torch

        has_cuda = torch.cuda.is_available()
    except Exception:
        has_cuda = False
    if not has_cuda:
        skip = pytest.mark.skip(reason="needs a CUDA GPU")
        for item in items:
            if "gpu" in item.keywords:
                item.add_marker(skip)


def need_shared(path: Path, what: str) -> Path:
    """``path`` (under ../shared) where it exists; else skip the test, or fail it under ``CI=true``:
    CI has ../shared, so a missing one there is a broken checkout, not a reason to pass."""
    if path.is_dir():
        return path
    msg = f"{what} not found at {path}"
    if os.environ.get("CI") == "true":
        pytest.fail(f"{msg} (CI=true: tests that need ../shared fail instead of skipping)", pytrace=False)
    pytest.skip(msg)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (read-only), for every test that needs it."""
    return need_shared(SHARED / "data", "shared data")


@pytest.fixture(scope="session")
def real_events_dir(shared_data: Path) -> Path:
    return need_shared(REAL_EVENTS, "real recordings")


# ---- the toy Gaussian scene -------------------------------------------------------------------
W, H = 48, 32


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """camera_from_world (OpenCV) of a camera at ``centre`` looking at ``target``, y down."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ centre
    return T


def toy_gaussians(n: int = 60, seed: int = 0) -> dict[str, torch.Tensor]:
    import torch

    g = np.random.default_rng(seed)
    means = np.c_[g.uniform(-1.2, 1.2, n), g.uniform(-0.8, 0.8, n), g.uniform(2.5, 3.5, n)]
    return {
        "means": torch.tensor(means, dtype=torch.float32),
        "quats": torch.tensor(g.normal(size=(n, 4)), dtype=torch.float32),
        "scales": torch.tensor(g.uniform(0.08, 0.2, (n, 3)), dtype=torch.float32),
        "opacities": torch.tensor(g.uniform(0.6, 0.95, n), dtype=torch.float32),
        "colors": torch.tensor(g.uniform(0.05, 0.95, (n, 3)), dtype=torch.float32),
    }


def toy_cameras(n: int, x0: float, x1: float, y: float = 0.0) -> list[np.ndarray]:
    return [look_at(np.array([x, y, 0.0]), np.array([0.0, 0.0, 3.0])) for x in np.linspace(x0, x1, n)]


K_TOY = np.array([[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]])


def render_toy(g: dict[str, torch.Tensor], T: np.ndarray) -> np.ndarray:
    import torch

    from asyncevgs.render import rasterization

    img, _, _ = rasterization(
        g["means"],
        g["quats"],
        g["scales"],
        g["opacities"],
        g["colors"],
        torch.tensor(T, dtype=torch.float32)[None],
        torch.tensor(K_TOY, dtype=torch.float32)[None],
        W,
        H,
    )
    return img[0].clamp(0, 1).numpy()


def make_toy_scene(root: Path, n_train: int = 6, n_test: int = 2) -> Path:
    from asyncevgs.fileio import write_image, write_json

    g = toy_gaussians()
    frames = []
    for sub, cams in (("rgb", toy_cameras(n_train, -0.4, 0.4)), ("rgb_test", toy_cameras(n_test, -0.3, 0.3, 0.05))):
        for i, T in enumerate(cams):
            rel = f"{sub}/{i:06d}.png"
            write_image(root / rel, (render_toy(g, T) * 255 + 0.5).astype(np.uint8))
            frames.append(
                {
                    "name": f"{sub}/{i:06d}",
                    "camera": "rgb",
                    "width": W,
                    "height": H,
                    "K": K_TOY.tolist(),
                    "camera_from_world": T.tolist(),
                    "file": rel,
                }
            )
    write_json(root / "gt" / "cameras.json", frames)
    write_json(
        root / "scene.json",
        {
            "format_version": 1,
            "rgb_camera": {"width": W, "height": H},
            "event_camera": {"width": W, "height": H, "contrast_threshold": 0.2},
        },
    )
    return root


@pytest.fixture(scope="session")
def toy_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_toy_scene(tmp_path_factory.mktemp("toy") / "scene")


@pytest.fixture(scope="session")
def toy_poses(toy_scene: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from asyncevgs.poses.gt import gt_poses

    out = tmp_path_factory.mktemp("toy") / "poses"
    gt_poses(toy_scene, out, seed=0)
    assert json.loads((out / "report.json").read_text())["rgb_registered"] == 6
    return out


@pytest.fixture(scope="session")
def trained_toy_run(toy_scene: Path, toy_poses: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 3dgs run folder on the toy scene (SH degree 1, 60 steps), for the exporters and the viewer."""
    from asyncevgs.train.config import StrategyConfig, TrainConfig
    from asyncevgs.train.run import train_run

    run = tmp_path_factory.mktemp("toy") / "run"
    cfg = TrainConfig(
        max_steps=60,
        sh_degree=1,
        sh_degree_interval=20,
        checkpoint_every=10**6,
        num_train_renders=0,
        strategy=StrategyConfig(refine_start_iter=10, refine_stop_iter=50, refine_every=10, reset_every=10**6),
    )
    train_run(toy_scene, toy_poses, run, cfg, progress=False, tensorboard=False)
    return run


@pytest.fixture(scope="session")
def toy():
    """The toy scene's helpers (tests cannot import conftest under --import-mode=importlib)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        K=K_TOY, W=W, H=H, render=render_toy, cameras=toy_cameras, gaussians=toy_gaussians, make_scene=make_toy_scene
    )


@pytest.fixture(scope="session")
def event_scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(scene, poses): the simulator's tiny scene (96x64, 0.4 s, 6 RGB frames, events) and its ``gt``
    poses folder with 8 GT event frames as event views, for Stage 2's tests."""
    from asyncevgs.poses.gt import gt_event_frames, gt_poses
    from asyncevgs.scene import load_scene
    from asyncevgs.synth.simulate import SimConfig, simulate

    root = tmp_path_factory.mktemp("event_scene")
    simulate(SimConfig.tiny(), root / "scene", progress=False)
    gt_event_frames(load_scene(root / "scene"), root / "frames", 8)
    gt_poses(root / "scene", root / "poses", frames_dir=root / "frames")
    return root / "scene", root / "poses"
