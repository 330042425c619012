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
from asyncevgs.fileio import staged_folder, write_json
from asyncevgs.poses.folder import camera_entry, check_out, read_e2v_frames
from asyncevgs.poses.rig import Trajectory
from asyncevgs.scene import Scene, load_scene


def interpolate_pose(ts: np.ndarray, poses: np.ndarray, t: float) -> np.ndarray:
    """camera_from_world [4,4] at time ``t`` from poses [M,4,4] at sorted times ``ts`` [M]:
    :class:`asyncevgs.poses.rig.Trajectory`'s SE(3) interpolation (rotation slerp, linear centre).
    Times outside [ts[0], ts[-1]] are refused (no extrapolation)."""
    if not ts[0] <= t <= ts[-1]:
        raise InputError(f"time {t} outside the ground-truth range [{ts[0]}, {ts[-1]}]")
    return Trajectory(ts, poses).at([t])[0]


def gt_event_trajectory(scene: Scene) -> Trajectory:
    """The GT event camera's path (slerp + linear between its GT frames); InputError without two."""
    gte = sorted((f for f in gt_cameras(scene) if f.get("camera") == "event"), key=lambda f: f["t_us"])
    if len(gte) < 2:
        raise InputError("gt/cameras.json has fewer than two event cameras to interpolate", scene.root)
    return Trajectory(np.array([f["t_us"] for f in gte], np.float64), np.array([f["camera_from_world"] for f in gte], np.float64))


def gt_pose_errors(scene: Scene, frames: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Errors of estimated cameras (cameras.json entries) against the scene's GT, per camera
    after that camera's own similarity fit (evaluate.align.fit_sim3, centres and rotations):
    ``({"rgb" | "event": {n, centre_pct_median, centre_pct_max, rot_deg_median, rot_deg_max} or
    None}, {camera: its Sim3})``, centres in % of the GT trajectory's extent. Event frames
    outside the GT time range are left out. For benchmarks and tests only: it reads gt/."""
    from asyncevgs.evaluate.align import fit_sim3, pose_errors

    traj = gt_event_trajectory(scene)
    lo, hi = traj.t_us[0], traj.t_us[-1]
    by_file = {c["file"]: np.asarray(c["camera_from_world"]) for c in gt_cameras(scene) if c["camera"] == "rgb"}
    out: dict[str, Any] = {}
    sims: dict[str, Any] = {}
    for cam in ("rgb", "event"):
        fr = [f for f in frames if f["camera"] == cam and (cam == "rgb" or lo <= f["t_us"] <= hi)]
        if len(fr) < 3:
            out[cam] = None
            continue
        E = np.array([f["camera_from_world"] for f in fr])
        G = traj.at([f["t_us"] for f in fr]) if cam == "event" else np.array([by_file[f["file"]] for f in fr])
        sims[cam] = fit_sim3(E, G)
        e = pose_errors(sims[cam].apply_camera_from_world(E), G)
        ext = float(np.ptp(np.linalg.inv(G)[:, :3, 3], axis=0).max())
        ce = 100 * e["centre_error"] / ext
        out[cam] = {
            "n": len(fr),
            "centre_pct_median": float(np.median(ce)),
            "centre_pct_max": float(ce.max()),
            "rot_deg_median": float(np.median(e["rotation_error_deg"])),
            "rot_deg_max": float(e["rotation_error_deg"].max()),
        }
    return out, sims


def gt_event_frames(scene: Scene, out: str | Path, n: int) -> Path:
    """An 'e2v run'-like folder of n evenly spaced GT event frames (8-bit, percentile-stretched,
    gamma 1/2.2): a perfect E2V, for benchmarks and tests only (it reads gt/)."""
    from PIL import Image

    ev = sorted((c for c in gt_cameras(scene) if c["camera"] == "event"), key=lambda c: c["t_us"])
    out = Path(out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    frames = []
    for k, i in enumerate(np.unique(np.round(np.linspace(0, len(ev) - 1, n)).astype(int))):
        a = np.asarray(Image.open(scene.root / ev[i]["file"]), np.float64) / 65535.0
        lo, hi = np.percentile(a, [1, 99])
        g = np.clip((a - lo) / max(hi - lo, 1e-9), 0, 1) ** (1 / 2.2)
        Image.fromarray(np.round(g * 255).astype(np.uint8)).save(out / f"frame_{k:05d}.png")
        frames.append({"file": f"frame_{k:05d}.png", "t_us": int(ev[i]["t_us"])})
    write_json(out / "frames.json", {"method": "gt (benchmarks and tests only: reads gt/)", "frames": frames})
    return out


def gt_cameras(scene: Scene) -> list[dict[str, Any]]:
    """The scene's ground-truth cameras (``load_scene`` reads gt/cameras.json); InputError without them."""
    if scene.gt_cameras is None:
        raise InputError("needs gt/cameras.json (a simulated scene)", scene.root)
    return scene.gt_cameras


def gt_poses(
    scene_dir: str | Path, out: str | Path, frames_dir: str | Path | None = None, seed: int = 0, overwrite: bool = False
) -> dict[str, Any]:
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
            traj = gt_event_trajectory(scene)
            ts = traj.t_us
            ev0 = next(f for f in gt if f.get("camera") == "event")
            K, W, H = np.asarray(ev0["K"], np.float64), ev0["width"], ev0["height"]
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
                frames.append(camera_entry(name, "event", K, traj.at([e["t_us"]])[0], W, H, rel, e["t_us"]))
                n_event += 1
            if n_event == 0:
                raise InputError("no E2V frame lies inside the ground truth's time range", frames_dir)
        write_json(tmp / "cameras.json", frames)

        views = [
            PointView(
                f["name"],
                (tmp if f["camera"] == "event" else scene.root) / f["file"],
                np.asarray(f["K"]),
                np.asarray(f["camera_from_world"]),
                f["width"],
                f["height"],
            )
            for f in frames
        ]
        with tempfile.TemporaryDirectory(prefix="asyncevgs-points-") as work:
            pc, points_report = initial_points(views, Path(work), seed=seed)
        write_points_ply(tmp / "points.ply", pc)
        n_rgb = len(scene.rgb)
        report = {
            "backend": "gt",
            "scene": str(scene.root),
            "frames": None if frames_dir is None else str(frames_dir),
            "seed": seed,
            "registered": {"rgb": [n_rgb, n_rgb], "event": [n_event, n_event]},
            "placed_by": {f["name"]: "gt" for f in frames},
            "reprojection_px": points_report.get("median_reproj_px"),
            "rgb_frames": n_rgb,
            "rgb_registered": n_rgb,
            "event_frames": n_event,
            "event_registered": n_event,
            "points": points_report,
            "seconds": round(time.perf_counter() - t_start, 2),
        }
        write_json(tmp / "report.json", report)
    return report
