"""The ``gt`` pose backend: cameras from a simulated scene's ``gt/cameras.json``.

RGB training frames take their GT camera (matched by ``file``). Event views (with ``frames``, an
``e2v run`` folder) get the GT event-camera pose interpolated on SE(3) at each frame's ``t_us``
(rotation slerp, centre linear, between the two bracketing GT event cameras). The initial points are
triangulated from image matches with these cameras held fixed (:mod:`asyncevgs.poses.points`), or
sampled in the cameras' common view when triangulation finds too few.

This is the only stage that reads ``gt/``; training reads the poses folder alone.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.fileio import write_json
from asyncevgs.poses.folder import (
    camera_entry,
    check_out,
    read_e2v_frames,
    staged_folder,
)
from asyncevgs.scene import Scene, load_scene


def interpolate_pose(ts: np.ndarray, poses: np.ndarray, t: float) -> np.ndarray:
    """camera_from_world [4,4] at time ``t`` from poses [M,4,4] at sorted times ``ts`` [M].

    Interpolates the camera-to-world motion on SE(3) piecewise: slerp of the rotation, linear
    centre. Times outside [ts[0], ts[-1]] are refused (no extrapolation).
    """
    from scipy.spatial.transform import Rotation, Slerp

    if not ts[0] <= t <= ts[-1]:
        raise InputError(f"time {t} outside the ground-truth range [{ts[0]}, {ts[-1]}]")
    j = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2))
    t0, t1 = float(ts[j]), float(ts[j + 1])
    a = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
    wc = np.linalg.inv(poses[j : j + 2])  # world_from_camera
    rot = Slerp([0.0, 1.0], Rotation.from_matrix(wc[:, :3, :3]))([a]).as_matrix()[0]
    c = (1 - a) * wc[0, :3, 3] + a * wc[1, :3, 3]
    out = np.eye(4)
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ c
    return out


def gt_cameras(scene: Scene) -> list[dict[str, Any]]:
    """The scene's ground-truth cameras (``load_scene`` reads gt/cameras.json); InputError without them."""
    if scene.gt_cameras is None:
        raise InputError("needs gt/cameras.json (a simulated scene)", scene.root)
    return scene.gt_cameras


def gt_poses(scene_dir: str | Path, out: str | Path, frames_dir: str | Path | None = None, seed: int = 0,
             overwrite: bool = False) -> dict[str, Any]:
    """Write a poses folder from ground truth; returns report.json's content.

    The folder is assembled in a temporary sibling and renamed into place, so a failure leaves any
    earlier ``out`` untouched; an existing ``out`` is refused unless ``overwrite``.
    """
    from PIL import Image

    from asyncevgs.poses.ply import write_points_ply
    from asyncevgs.poses.points import PointView, initial_points

    t_start = time.perf_counter()
    scene = load_scene(scene_dir)
    out = check_out(out, scene.root, overwrite)
    gt = gt_cameras(scene)
    by_file = {f.get("file"): f for f in gt if f.get("camera") == "rgb"}
    frames: list[dict[str, Any]] = []
    for p in scene.rgb:
        rel = p.relative_to(scene.root).as_posix()
        g = by_file.get(rel)
        if g is None:
            raise InputError(f"gt/cameras.json has no camera for {rel}", scene.root)
        frames.append(camera_entry(g["name"], "rgb", g["K"], g["camera_from_world"], g["width"], g["height"], rel))
    entries = None if frames_dir is None else read_e2v_frames(frames_dir)

    with staged_folder(out) as tmp:
        n_event = 0
        if entries is not None:
            frames_dir, items = entries
            gte = sorted((f for f in gt if f.get("camera") == "event"), key=lambda f: f["t_us"])
            if len(gte) < 2:
                raise InputError("gt/cameras.json has fewer than two event cameras to interpolate", scene.root)
            ts = np.array([f["t_us"] for f in gte], np.float64)
            mats = np.array([f["camera_from_world"] for f in gte], np.float64)
            K, W, H = np.asarray(gte[0]["K"], np.float64), gte[0]["width"], gte[0]["height"]
            (tmp / "event_frames").mkdir()
            for e in items:
                src = frames_dir / e["file"]
                with Image.open(src) as im:
                    if im.size != (W, H):
                        raise InputError(f"frame is {im.size[0]}x{im.size[1]} but the event camera is {W}x{H}", src)
                if not ts[0] <= e["t_us"] <= ts[-1]:
                    continue  # outside the ground truth's time range: no pose to give it
                name = f"event/{Path(e['file']).stem}"
                rel = f"event_frames/{Path(e['file']).name}"
                shutil.copyfile(src, tmp / rel)
                frames.append(camera_entry(name, "event", K, interpolate_pose(ts, mats, e["t_us"]), W, H, rel, e["t_us"]))
                n_event += 1
            if n_event == 0:
                raise InputError("no E2V frame lies inside the ground truth's time range", frames_dir)
        write_json(tmp / "cameras.json", frames)

        views = [
            PointView(f["name"], (tmp if f["camera"] == "event" else scene.root) / f["file"], np.asarray(f["K"]),
                      np.asarray(f["camera_from_world"]), f["width"], f["height"])
            for f in frames
        ]
        with tempfile.TemporaryDirectory(prefix="asyncevgs-points-") as work:
            pc, points_report = initial_points(views, Path(work), seed=seed)
        write_points_ply(tmp / "points.ply", pc)
        n_rgb = len(scene.rgb)
        report = {
            "backend": "gt", "scene": str(scene.root), "frames": None if frames_dir is None else str(frames_dir),
            "seed": seed, "registered": {"rgb": [n_rgb, n_rgb], "event": [n_event, n_event]},
            "placed_by": {f["name"]: "gt" for f in frames}, "reprojection_px": points_report.get("median_reproj_px"),
            "rgb_frames": n_rgb, "rgb_registered": n_rgb,
            "event_frames": n_event, "event_registered": n_event, "points": points_report,
            "seconds": round(time.perf_counter() - t_start, 2),
        }
        write_json(tmp / "report.json", report)
    return report
