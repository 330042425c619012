"""The estimated pose backends: ``rig`` (the CPU default), ``colmap`` (the paper's foil), ``auto``.

``rig`` (see :mod:`asyncevgs.poses.rig` for the model and its assumptions):

1. SfM on the event frames alone (sequential matching; COLMAP's global mapper, the incremental
   one where that registers fewer than 80 %): they are sharp and dense in time. Registered frames give a continuous event-camera trajectory over ``t_us``; event
   frames the mapper left out are placed on it by interpolation (``placed_by``: "trajectory").
2. Each RGB frame is matched with ``rgb_candidates`` event frames spread over the sequence and
   registered by PnP against the map where it has ``min_inliers`` inliers.
3. The extrinsic and clock map are fitted to those frames (robust; RGB exposure start and
   mid-time both tried where the exposure is known). Fewer than 3 registered: exit 1, no output.
4. Every RGB frame is placed by the model ("rig"), then matched with its ``rgb_neighbours``
   nearest event frames in predicted time, plainly and by guided matching near the epipolar lines
   the prediction gives (blurred frames' weak descriptors still match there), and registered by
   PnP again; the rig is refitted on all these registrations (on room 19 of 30 frames, against 8
   before) and every frame placed anew. With ``keep_pnp`` a frame's PnP pose replaces the model's
   where the two agree; off by default: on room the PnP poses of blurred frames had the better
   rotations only without the cubic trajectory, and worse centres always (README, Poses).
   With ``link_rgb_sfm`` (off by default), where no RGB frame matches an event frame at all, SfM
   on the RGB frames alone is linked to the event trajectory instead (rig.align_sequence: the
   clock from rotation speeds, the worlds by a similarity); on desk and street it found the
   clock to 3 ms, but the event-frame maps themselves were wrong there (25-29 % centre error), so
   the output would be wrong too, and failing loudly is the better default.
5. Points: all matches made so far triangulated with every pose fixed (COLMAP, two-view tracks
   kept: the densification that costs nothing more), coloured from the RGB keypoints of their
   tracks, or, for points only event frames saw, from the RGB frames they project into.

``colmap``: pycolmap on the joint set of both cameras (SIFT, sequential matching over the two
sequences interleaved by relative position, plus the quadratic overlaps; incremental mapping, one
camera model per sensor). Unregistered frames are left out of cameras.json and reported: this is
the failure pattern of the paper's Table 4a. ``auto``: ``rig``, falling back to ``colmap`` when
rig cannot register enough frames; report.json records which ran and why.

Intrinsics (scene contract): ``scene.json`` may give ``rgb_camera.K`` and ``event_camera.K`` (3x3,
pixels, as after a checkerboard calibration of each camera); they are then held fixed. Where the
event K is absent the mapper estimates and refines it; where the RGB K is absent it is found by a
focal-length search over the PnP registrations (principal point at the image centre).

RGB times (scene contract): ``rgb_camera.frames[]`` entries ``{"file", "t_s", "exposure_s"}`` in
the RGB camera's own clock; ``rgb_camera.t_s_at`` says what ``t_s`` marks, "exposure_mid" (the
default, as ``simulate`` writes) or "exposure_start" (as phone video usually stamps). Without
``t_s`` the frame rate (``rgb_camera.fps``) spaces the frames evenly; without either, rig refuses.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.events.size import scene_sensor_size
from asyncevgs.fileio import staged_folder, write_json
from asyncevgs.poses.folder import camera_entry, check_out, read_e2v_frames
from asyncevgs.poses.rig import RigFit, Trajectory, align_sequence, fit_rig
from asyncevgs.poses.sfm import Map, SfmImage, Workspace, sequential_pairs
from asyncevgs.scene import Scene, load_scene

log = logging.getLogger(__name__)


@dataclass
class EstimateConfig:
    """Options of the estimated backends (the defaults are the measured ones; see bench/poses.py)."""

    overlap: int = 10  # sequential matching: each event frame with its next `overlap` (+ 2^k) frames
    rgb_candidates: int = 20  # stage 2: event frames (evenly spaced) each RGB frame is matched with
    rgb_neighbours: int = 6  # stage 4: event frames nearest an RGB frame's predicted time
    min_inliers: int = 15  # PnP inliers that register an RGB frame
    max_extrapolate_frames: float = 1.0  # trajectory extrapolation past its ends, in event-frame intervals
    refine_rgb: bool = True  # stage 4: PnP refinement of the rig-placed RGB frames
    cubic_trajectory: bool = True  # the event trajectory between frames: cubic splines (else slerp + linear)
    link_rgb_sfm: bool = False  # no RGB frame matches an event frame: RGB-only SfM linked by the rig (off: see README)
    keep_pnp: bool = False
    """stage 4: keep an RGB frame's PnP pose where it agrees with the rig model (measured worse: see README)"""
    guided_max_error_px: float = 6.0  # stage 4: guided matching around the predicted epipolar lines (0: off)
    max_features: int = 4096  # SIFT features per image
    n_sampled: int = 20_000  # points sampled in the common view when triangulation finds too few


def _known_K(scene: Scene, cam: str) -> np.ndarray | None:
    c = scene.meta.get(f"{cam}_camera") or {}
    if "K" not in c:
        return None
    K = np.asarray(c["K"], np.float64) if isinstance(c["K"], list) else None
    if (
        K is None
        or K.shape != (3, 3)
        or not np.isfinite(K).all()
        or K[0, 0] <= 0
        or K[1, 1] <= 0
        or not np.allclose(K[2], [0, 0, 1])
    ):
        raise InputError(f"scene.json: '{cam}_camera.K' must be a 3x3 pinhole matrix, got {c['K']!r}", scene.root / "scene.json")
    return K


def rgb_times_us(scene: Scene) -> tuple[np.ndarray, dict[str, np.ndarray], str]:
    """RGB-clock times (µs) of the scene's RGB frames, other candidate times (see fit_rig) and
    where they came from ("t_s" | "fps"). InputError where scene.json gives neither."""
    rc = scene.meta.get("rgb_camera") or {}
    by_file = {f.get("file"): f for f in rc.get("frames", []) if isinstance(f, dict)}
    rels = [p.relative_to(scene.root).as_posix() for p in scene.rgb]
    if rels and all(isinstance(by_file.get(r, {}).get("t_s"), (int, float)) for r in rels):
        t = np.array([by_file[r]["t_s"] for r in rels], np.float64) * 1e6
        exp = [by_file[r].get("exposure_s") for r in rels]
        alt: dict[str, np.ndarray] = {}
        if all(isinstance(e, (int, float)) and e > 0 for e in exp):
            at = rc.get("t_s_at", "exposure_mid")
            if at not in ("exposure_mid", "exposure_start"):
                raise InputError(
                    f"scene.json: 'rgb_camera.t_s_at' must be exposure_mid or exposure_start, got {at!r}",
                    scene.root / "scene.json",
                )
            half = 0.5e6 * np.array(exp, np.float64)
            alt = {"exposure_start": t - half} if at == "exposure_mid" else {"exposure_mid": t + half}
        if np.any(np.diff(t) <= 0):
            raise InputError("scene.json: rgb_camera.frames[].t_s must increase in file-name order", scene.root / "scene.json")
        return t, alt, "t_s"
    fps = rc.get("fps")
    if isinstance(fps, (int, float)) and fps > 0:
        return np.arange(len(rels)) * 1e6 / fps, {}, "fps"
    raise InputError(
        "the rig backend needs RGB frame times: scene.json rgb_camera.frames[].t_s (or at least rgb_camera.fps)",
        scene.root / "scene.json",
    )


def _image_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return im.size
    except Exception as e:  # PIL raises many types for bad files
        raise InputError(f"unreadable image ({type(e).__name__}: {e})", path) from None


class _Inputs:
    """The scene's RGB frames and the E2V frames as SfM images, with sizes checked."""

    def __init__(self, scene: Scene, frames_dir: str | Path):
        self.scene = scene
        self.frames_dir, self.entries = read_e2v_frames(frames_dir)
        if len(self.entries) < 2:
            raise InputError(f"needs at least 2 event frames, got {len(self.entries)}", self.frames_dir / "frames.json")
        ew, eh = _image_size(self.frames_dir / self.entries[0]["file"])
        size = scene_sensor_size(scene, required=False) if scene.events is not None else None
        if size is not None and (size.width, size.height) != (ew, eh):
            raise InputError(f"E2V frames are {ew}x{eh} but the event camera is {size} ({size.source})", self.frames_dir)
        for e in self.entries[1:]:
            if _image_size(self.frames_dir / e["file"]) != (ew, eh):
                raise InputError(f"E2V frames differ in size (first is {ew}x{eh})", self.frames_dir / e["file"])
        rw, rh = _image_size(scene.rgb[0])
        self.rgb = [SfmImage(f"rgb/{p.stem}", p, "rgb", rw, rh) for p in scene.rgb]
        self.rgb_files = [p.relative_to(scene.root).as_posix() for p in scene.rgb]
        self.event = [
            SfmImage(f"event/{Path(e['file']).stem}", self.frames_dir / e["file"], "event", ew, eh) for e in self.entries
        ]
        if len({e.name for e in self.event}) != len(self.event):
            raise InputError("E2V frame file names must be unique", self.frames_dir / "frames.json")
        self.t_event = np.array([e["t_us"] for e in self.entries], np.float64)
        self.K = {"rgb": _known_K(scene, "rgb"), "event": _known_K(scene, "event")}


def _focal_search(ws: Workspace, m: Map, names: list[str], w: int, h: int, min_inliers: int) -> np.ndarray:
    """RGB intrinsics where scene.json gives none: the focal length (principal point at the
    centre) under which PnP registers the most inliers over the frames, coarse then fine."""

    def score(f: float) -> float:
        K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
        return float(sum(r[1]["n_inliers"] for n in names if (r := ws.localize(n, m, K, min_inliers)) is not None))

    grid = max(w, h) * np.geomspace(0.4, 3.0, 15)
    best = max(grid, key=score)
    fine = best * np.geomspace(0.9, 1.1, 9)
    f = max(fine, key=score)
    return np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])


def _rig(inp: _Inputs, ws: Workspace, cfg: EstimateConfig, report: dict[str, Any]) -> tuple[dict, dict, dict, RigFit]:
    """Poses (name -> camera_from_world), intrinsics per camera, placed_by and the rig; fills report."""
    ev_names = [e.name for e in inp.event]
    ws.match(sequential_pairs(ev_names, cfg.overlap))
    m = ws.map_global(ev_names)
    if m is None or len(m.poses) < 0.8 * len(ev_names):  # global SfM left frames out: try incremental too
        m2 = ws.map(ev_names)
        if m2 is not None and (m is None or len(m2.poses) > len(m.poses)):
            m = m2
    if m is None or len(m.poses) < 3:
        raise InputError(
            f"rig: SfM on the event frames registered {0 if m is None else len(m.poses)} of "
            f"{len(ev_names)} frames; need at least 3",
            inp.frames_dir,
        )
    reg = [i for i, n in enumerate(ev_names) if n in m.poses]
    dt = float(np.median(np.diff(inp.t_event)))
    traj = Trajectory(
        inp.t_event[reg],
        np.array([m.poses[ev_names[i]] for i in reg]),
        max_extrapolate_us=cfg.max_extrapolate_frames * dt,
        cubic=cfg.cubic_trajectory,
    )
    poses: dict[str, np.ndarray] = {}
    placed: dict[str, str] = {}
    for i, n in enumerate(ev_names):
        if n in m.poses:
            poses[n], placed[n] = m.poses[n], "sfm"
        elif traj.inside(inp.t_event[i : i + 1])[0]:
            poses[n], placed[n] = traj.at(inp.t_event[i : i + 1])[0], "trajectory"
    K = {"event": m.K["event"]}

    rgb_names = [r.name for r in inp.rgb]
    pick = np.unique(np.round(np.linspace(0, len(reg) - 1, min(cfg.rgb_candidates, len(reg)))).astype(int))
    cands = [ev_names[reg[i]] for i in pick]
    ws.match([(r, c) for r in rgb_names for c in cands])
    w, h = inp.rgb[0].width, inp.rgb[0].height
    K["rgb"] = inp.K["rgb"] if inp.K["rgb"] is not None else _focal_search(ws, m, rgb_names, w, h, cfg.min_inliers)
    t_rgb, alt, t_source = rgb_times_us(inp.scene)
    loc = {n: r for n in rgb_names if (r := ws.localize(n, m, K["rgb"], cfg.min_inliers)) is not None}
    report["rgb_pnp_stage1"] = len(loc)
    if len(loc) < 3 and cfg.link_rgb_sfm:
        loc = _link_rgb_sfm(inp, ws, traj, t_rgb, cfg, report)
    if len(loc) < 3:
        raise InputError(
            f"rig: only {len(loc)} of {len(rgb_names)} RGB frames register against the event-frame map "
            "(need 3 to fit the rig); no poses written",
            inp.scene.root,
        )
    idx = [rgb_names.index(n) for n in loc]
    fit = fit_rig(t_rgb[idx], np.array([loc[n][0] for n in loc]), traj, {k: v[idx] for k, v in alt.items()})
    t_used = t_rgb if fit.times == "as_given" else alt[fit.times]
    placed_T, inside = fit.place(traj, t_used)
    n_pnp = 0
    for j, n in enumerate(rgb_names):
        if not inside[j]:
            continue
        poses[n], placed[n] = placed_T[j], "rig"
    if cfg.refine_rgb:
        # match every placed RGB frame with the event frames nearest its predicted time, register
        # again by PnP, refit the rig on all registrations, and keep a PnP pose where it agrees
        te = fit.a * t_used + fit.b
        reg_t = inp.t_event[reg]
        pairs = []
        for j, n in enumerate(rgb_names):
            if n in poses:
                near = np.argsort(np.abs(reg_t - te[j]), kind="stable")[: cfg.rgb_neighbours]
                pairs += [(n, ev_names[reg[k]]) for k in near]
        ws.match(pairs)
        if cfg.guided_max_error_px > 0:  # and again near the epipolar lines the prediction gives
            t0 = time.perf_counter()
            for n, e in pairs:
                ws.match_guided(n, e, poses[n], m.poses[e], K["rgb"], K["event"], cfg.guided_max_error_px)
            ws.timing["guided_match_s"] = round(time.perf_counter() - t0, 3)
        loc2 = {n: r for n in rgb_names if n in poses and (r := ws.localize(n, m, K["rgb"], cfg.min_inliers)) is not None}
        report["rgb_pnp_stage2"] = len(loc2)
        if len(loc2) > len(loc):
            idx2 = [rgb_names.index(n) for n in loc2]
            fit2 = fit_rig(t_rgb[idx2], np.array([loc2[n][0] for n in loc2]), traj, {k: v[idx2] for k, v in alt.items()})
            if fit2.inliers.sum() >= fit.inliers.sum():
                fit = fit2
                t_used = t_rgb if fit.times == "as_given" else alt[fit.times]
                placed_T, inside = fit.place(traj, t_used)
                for j, n in enumerate(rgb_names):
                    if inside[j]:
                        poses[n], placed[n] = placed_T[j], "rig"
        rot_tol = max(3.0 * float(np.median(fit.rotation_residual_deg[fit.inliers])), 0.3)
        cen_tol = max(3.0 * float(np.median(fit.centre_residual[fit.inliers])), 0.005 * fit.extent)
        for n, r in (loc2 if cfg.keep_pnp else {}).items():
            d_rot, d_cen = _pose_difference(r[0], poses[n])
            if d_rot <= rot_tol and d_cen <= cen_tol:
                poses[n], placed[n] = r[0], "pnp"
                n_pnp += 1
    report["rig"] = dict(fit.to_json(), rgb_time_source=t_source)
    report["event_map"] = {"registered_by_sfm": len(reg), "points": len(m.xyz), **m.info}
    report["rgb_pnp_final"] = n_pnp
    return poses, K, placed, fit


def _link_rgb_sfm(
    inp: _Inputs, ws: Workspace, traj: Trajectory, t_rgb: np.ndarray, cfg: EstimateConfig, report: dict[str, Any]
) -> dict:
    """Where no RGB frame matches an event frame: SfM on the RGB frames alone, linked to the event
    trajectory by the rig (rig.align_sequence: rotation speeds give the clock, hand-eye the rest).
    Returns name -> (camera_from_world in the event map's world, info) for the linked frames."""
    rgb_names = [r.name for r in inp.rgb]
    ws.match(sequential_pairs(rgb_names, cfg.overlap))
    m = ws.map_global(rgb_names)
    if m is None or len(m.poses) < 3:
        report["rgb_sfm"] = {"registered": 0 if m is None else len(m.poses)}
        return {}
    names = [n for n in rgb_names if n in m.poses]
    idx = [rgb_names.index(n) for n in names]
    try:
        aligned, info = align_sequence(t_rgb[idx], np.array([m.poses[n] for n in names]), traj)
    except InputError as e:
        report["rgb_sfm"] = {"registered": len(names), "link_error": str(e)}
        return {}
    report["rgb_sfm"] = {"registered": len(names), **info}
    return {n: (T, {}) for n, T in zip(names, aligned)}


def _pose_difference(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(rotation angle in degrees, centre distance) between two camera_from_world."""
    from asyncevgs.evaluate.align import rotation_angle_deg

    ca, cb = -A[:3, :3].T @ A[:3, 3], -B[:3, :3].T @ B[:3, 3]
    return float(rotation_angle_deg(A[:3, :3], B[:3, :3])), float(np.linalg.norm(ca - cb))


def _colmap(inp: _Inputs, ws: Workspace, cfg: EstimateConfig, report: dict[str, Any]) -> tuple[dict, dict, dict]:
    """The joint-set COLMAP baseline: registered frames only."""
    nr, ne = len(inp.rgb), len(inp.event)
    order = sorted(
        [(i / max(nr - 1, 1), 0, r.name) for i, r in enumerate(inp.rgb)]
        + [(i / max(ne - 1, 1), 1, e.name) for i, e in enumerate(inp.event)]
    )
    names = [o[2] for o in order]
    ws.match(sequential_pairs(names, cfg.overlap))
    m = ws.map(names)
    if m is None or not any(n.startswith("rgb/") for n in m.poses):
        raise InputError("colmap: the joint reconstruction registered no RGB frame; no poses written", inp.scene.root)
    report["joint_map"] = {"points": len(m.xyz), **m.info}
    return dict(m.poses), dict(m.K), {n: "sfm" for n in m.poses}


def estimate_poses(
    scene_dir: str | Path,
    frames_dir: str | Path,
    out: str | Path,
    backend: str = "auto",
    seed: int = 0,
    overwrite: bool = False,
    cfg: EstimateConfig | None = None,
) -> dict[str, Any]:
    """Write a poses folder with the ``rig``, ``colmap`` or ``auto`` backend; returns report.json.

    Nothing is written when the backend fails (InputError, one line); an existing ``out`` is
    refused unless ``overwrite`` and replaced only when the new folder is complete."""
    from asyncevgs.poses.ply import write_points_ply
    from asyncevgs.poses.points import (
        PointView,
        colour_by_projection,
        sample_common_view,
    )

    cfg = cfg or EstimateConfig()
    if backend not in ("auto", "rig", "colmap"):
        raise InputError(f"unknown backend {backend!r} (auto, rig, colmap)")
    t_start = time.perf_counter()
    scene = load_scene(scene_dir)
    out = check_out(out, scene.root, overwrite)
    inp = _Inputs(scene, frames_dir)
    report: dict[str, Any] = {
        "backend": backend,
        "scene": str(scene.root),
        "frames": str(inp.frames_dir),
        "seed": seed,
        "config": asdict(cfg),
        "intrinsics": {c: ("scene.json" if k is not None else "estimated") for c, k in inp.K.items()},
    }
    with tempfile.TemporaryDirectory(prefix="asyncevgs-poses-") as work:
        ws = Workspace(inp.event + inp.rgb, work, inp.K, seed=seed, max_features=cfg.max_features)
        ran, fit = backend, None
        if backend in ("auto", "rig"):
            try:
                poses, K, placed, fit = _rig(inp, ws, cfg, report)
                ran = "rig"
            except InputError as e:
                if backend == "rig":
                    raise
                log.warning("rig failed (%s); falling back to colmap", e)
                report["auto"] = {"tried": ["rig"], "rig_error": str(e)}
        if ran != "rig":
            poses, K, placed = _colmap(inp, ws, cfg, report)
            ran = "colmap"
        pts_rep: dict[str, Any] = {}
        pc = ws.triangulate(poses, K, report=pts_rep)
        report["backend"] = ran

        frames = []
        for r, rel in zip(inp.rgb, inp.rgb_files):
            if r.name in poses:
                frames.append(camera_entry(r.name, "rgb", K["rgb"], poses[r.name], r.width, r.height, rel))
        ev_out = []
        for e, ent in zip(inp.event, inp.entries):
            if e.name in poses:
                rel = f"event_frames/{Path(ent['file']).name}"
                frames.append(camera_entry(e.name, "event", K["event"], poses[e.name], e.width, e.height, rel, ent["t_us"]))
                ev_out.append((e.path, rel))
        views = [
            PointView(
                f["name"],
                inp.scene.root / f["file"] if f["camera"] == "rgb" else inp.frames_dir / Path(f["file"]).name,
                np.asarray(f["K"]),
                np.asarray(f["camera_from_world"]),
                f["width"],
                f["height"],
            )
            for f in frames
        ]
        if pc is None or len(pc) < 50:
            pc = sample_common_view(views, cfg.n_sampled, seed)
            pts_rep["method"] = "sampled"
        else:
            pts_rep["method"] = "triangulated"
            # points only event frames saw are gray: colour them from the RGB frames they project into
            gray = ~ws.seen_in_colour
            rgb, seen = colour_by_projection(pc.xyz[gray], [v for v, f in zip(views, frames) if f["camera"] == "rgb"])
            idx = np.flatnonzero(gray)[seen]
            pc.rgb[idx] = rgb[seen]
            pts_rep.update(
                n_coloured_by_rgb_track=int((~gray).sum()), n_coloured_by_projection=len(idx), n_gray=int(gray.sum() - len(idx))
            )
        pts_rep["n_points"] = len(pc)
        n_rgb_reg = sum(1 for r in inp.rgb if r.name in poses)
        n_ev_reg = sum(1 for e in inp.event if e.name in poses)
        report.update(
            registered={"rgb": [n_rgb_reg, len(inp.rgb)], "event": [n_ev_reg, len(inp.event)]},
            placed_by=placed,
            reprojection_px=pts_rep.get("median_reproj_px"),
            points=pts_rep,
            timing=dict(ws.timing),
            rgb_frames=len(inp.rgb),
            rgb_registered=n_rgb_reg,
            event_frames=len(inp.event),
            event_registered=n_ev_reg,
        )
        if n_rgb_reg < len(inp.rgb):
            log.warning("%s: %d of %d RGB frames have no pose and are left out", ran, len(inp.rgb) - n_rgb_reg, len(inp.rgb))
        with staged_folder(out) as tmp:
            (tmp / "event_frames").mkdir()
            for src, rel in ev_out:
                shutil.copyfile(src, tmp / rel)
            write_json(tmp / "cameras.json", frames)
            write_points_ply(tmp / "points.ply", pc)
            if fit is not None:
                write_json(
                    tmp / "rig.json",
                    {
                        "event_from_rgb": fit.event_from_rgb.tolist(),
                        "clock": {"a": fit.a, "b": fit.b},
                        "rgb_times": fit.times,
                        "units": "output world (the event-frame SfM's scale)",
                    },
                )
            report["seconds"] = round(time.perf_counter() - t_start, 2)
            write_json(tmp / "report.json", report)
    return report


def vggt_poses(
    scene_dir: str | Path,
    frames_dir: str | Path,
    out: str | Path,
    checkpoint: str | Path | None = None,
    device: str = "cpu",
    seed: int = 0,
    overwrite: bool = False,
    max_frames: int | None = None,
) -> dict[str, Any]:
    """Write a poses folder with the official VGGT on the joint set (:mod:`asyncevgs.poses.vggt`):
    one forward pass over every RGB and event frame, intrinsics from VGGT (scene.json's K is not
    imposed: VGGT predicts its own). Needs the ``vggt`` package and a local checkpoint."""
    from asyncevgs.poses.ply import write_points_ply
    from asyncevgs.poses.vggt import VggtInput, resolve_checkpoint, run_vggt

    t_start = time.perf_counter()
    scene = load_scene(scene_dir)
    out = check_out(out, scene.root, overwrite)
    inp = _Inputs(scene, frames_dir)
    resolve_checkpoint(checkpoint)  # fail before any work on a missing checkpoint
    items = [VggtInput(r.name, r.path, "rgb", r.width, r.height, file=rel) for r, rel in zip(inp.rgb, inp.rgb_files)]
    items += [
        VggtInput(e.name, e.path, "event", e.width, e.height, file=f"event_frames/{Path(ent['file']).name}", t_us=ent["t_us"])
        for e, ent in zip(inp.event, inp.entries)
    ]
    rep: dict[str, Any] = {}
    frames, pc = run_vggt(items, checkpoint, device=device, max_frames=max_frames, subsample=max_frames is not None, report=rep)
    names = {f["name"] for f in frames}
    report = {
        "backend": "vggt",
        "scene": str(scene.root),
        "frames": str(inp.frames_dir),
        "seed": seed,
        "vggt": rep,
        "registered": {
            "rgb": [sum(r.name in names for r in inp.rgb), len(inp.rgb)],
            "event": [sum(e.name in names for e in inp.event), len(inp.event)],
        },
        "placed_by": {n: "vggt" for n in names},
        "reprojection_px": None,
        "points": {"method": "vggt", "n_points": len(pc)},
    }
    with staged_folder(out) as tmp:
        (tmp / "event_frames").mkdir()
        for e, ent in zip(inp.event, inp.entries):
            if e.name in names:
                shutil.copyfile(e.path, tmp / "event_frames" / Path(ent["file"]).name)
        write_json(tmp / "cameras.json", frames)
        write_points_ply(tmp / "points.ply", pc)
        report["seconds"] = round(time.perf_counter() - t_start, 2)
        write_json(tmp / "report.json", report)
    return report
