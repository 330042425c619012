"""A finished run folder, as the exporters and the viewer read it (``asyncevgs.train.run`` writes it).

The run's cameras (``RUN/cameras.json``: RGB frames with ``file`` relative to the scene, event views
with ``file`` relative to the poses folder) and its splats (``RUN/splats.ckpt``). Where the images
and the initial points live is found from ``summary.json``'s ``poses_dir`` and the poses folder's
``report.json`` (``scene``), or given.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

from asyncevgs.errors import InputError
from asyncevgs.scene import frames_of, read_json, validate_cameras


@dataclass
class RunFolder:
    root: Path
    frames: list[dict[str, Any]]  # cameras.json entries
    params: dict[str, Tensor]  # trained parameters: means, log scales, wxyz quats, logit opacities, sh0, shN
    sh_degree: int
    summary: dict[str, Any]
    poses_dir: Path | None  # where event-view images and points.ply live, when known and present
    scene_dir: Path | None  # where RGB images live, when known and present

    def rgb_frames(self) -> list[dict[str, Any]]:
        return [f for f in self.frames if f["camera"] == "rgb"]

    def event_frames(self) -> list[dict[str, Any]]:
        return [f for f in self.frames if f["camera"] == "event"]

    def image_path(self, frame: dict[str, Any]) -> Path | None:
        """Absolute path of a frame's image (RGB: in the scene, event view: in the poses folder), None
        where its folder is unknown or the frame names no file."""
        base = self.scene_dir if frame["camera"] == "rgb" else self.poses_dir
        return None if base is None or "file" not in frame else (base / frame["file"]).resolve()

    def points_path(self) -> Path | None:
        """The poses folder's initial points (points.ply), None where not found."""
        p = None if self.poses_dir is None else self.poses_dir / "points.ply"
        return p if p is not None and p.is_file() else None


def load_run(run: str | Path, scene: str | Path | None = None) -> RunFolder:
    """Read a finished run folder; InputError naming the file when one is missing or malformed.
    ``scene`` overrides the scene folder recorded by the poses folder."""
    from asyncevgs.evaluate.run import load_splats

    root = Path(run).resolve()
    if not root.is_dir():
        raise InputError("run folder does not exist", root)
    cam_path = root / "cameras.json"
    if not cam_path.is_file():
        raise InputError("not a finished run folder: cameras.json missing", root)
    frames = frames_of(read_json(cam_path), cam_path)
    problems = validate_cameras(frames, root, "cameras.json")
    problems = [p for p in problems if "'file'" not in p]  # files live in the scene / poses folder, not here
    if problems:
        raise InputError("; ".join(problems[:3]), cam_path)
    if not any(f["camera"] == "rgb" for f in frames):
        raise InputError("holds no RGB camera", cam_path)
    params, sh_degree = load_splats(root)
    summary = read_json(root / "summary.json") if (root / "summary.json").is_file() else {}
    poses = Path(summary["poses_dir"]) if isinstance(summary.get("poses_dir"), str) else None
    poses = poses if poses is not None and poses.is_dir() else None
    if scene is None and poses is not None and (poses / "report.json").is_file():
        scene = read_json(poses / "report.json").get("scene")
    scene_dir = Path(scene).resolve() if isinstance(scene, (str, Path)) else None
    if scene_dir is not None and not scene_dir.is_dir():
        raise InputError("scene folder does not exist", scene_dir)
    return RunFolder(root, frames, params, sh_degree, summary, poses, scene_dir)


def matrices(frames: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """([N, 4, 4] camera_from_world, [N, 3, 3] K) of cameras.json frames, float64."""
    return (
        np.array([f["camera_from_world"] for f in frames], np.float64).reshape(-1, 4, 4),
        np.array([f["K"] for f in frames], np.float64).reshape(-1, 3, 3),
    )
