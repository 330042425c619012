"""The poses folder (SPEC "Contracts"): what every pose backend writes and training reads.

::

    poses/
      cameras.json     RGB training frames (``file`` relative to the scene, e.g. ``rgb/000003.png``)
                       and event views (``t_us``, ``file`` relative to this folder)
      event_frames/    the E2V PNGs used as event views
      points.ply       initial points: x, y, z, red, green, blue, confidence (binary PLY)
      report.json      which backend ran, counts, timings, the points' provenance

Training reads nothing else about cameras. :func:`load_poses` validates the folder and names the
file and frame at fault.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.scene import frames_of, read_json, validate_cameras


@dataclass
class Poses:
    """A loaded poses folder (paths absolute)."""

    root: Path
    frames: list[dict[str, Any]]  # cameras.json entries, as on disk
    points_path: Path
    report: dict[str, Any]

    def rgb_frames(self) -> list[dict[str, Any]]:
        return [f for f in self.frames if f["camera"] == "rgb"]

    def event_frames(self) -> list[dict[str, Any]]:
        return [f for f in self.frames if f["camera"] == "event"]

    def image_path(self, frame: dict[str, Any], scene_root: Path) -> Path:
        """Absolute path of a frame's image: RGB files live in the scene, event frames here."""
        base = self.root if frame["camera"] == "event" else scene_root
        return (base / frame["file"]).resolve()


def camera_entry(
    name: str,
    camera: str,
    K: np.ndarray,
    camera_from_world: np.ndarray,
    width: int,
    height: int,
    file: str,
    t_us: int | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """One cameras.json frame in the contract's layout (float64 matrices as nested lists)."""
    e: dict[str, Any] = {
        "name": name,
        "camera": camera,
        "width": int(width),
        "height": int(height),
        "K": np.asarray(K, np.float64).tolist(),
        "camera_from_world": np.asarray(camera_from_world, np.float64).tolist(),
        "file": file,
    }
    if t_us is not None:
        e["t_us"] = int(t_us)
    e.update(extra)
    return e


def load_poses(root: str | Path, scene_root: str | Path | None = None) -> Poses:
    """Read and validate a poses folder; ``scene_root`` (when given) lets RGB ``file`` paths be checked."""
    root = Path(root).resolve()
    cam_path = root / "cameras.json"
    if not root.is_dir():
        raise InputError("poses folder does not exist", root)
    if not cam_path.is_file():
        raise InputError("not a poses folder: cameras.json missing (write one with 'asyncevgs poses')", root)
    frames = frames_of(read_json(cam_path), cam_path)
    problems = []
    # event files are relative to the poses folder, RGB files to the scene: check each against its base
    for cam, base in (("event", root), ("rgb", None if scene_root is None else Path(scene_root))):
        sub = [f for f in frames if isinstance(f, dict) and f.get("camera") == cam]
        if base is None:
            sub = [{k: v for k, v in f.items() if k != "file"} for f in sub]
            base = root
        problems += validate_cameras(sub, base, "cameras.json")
    problems += validate_cameras([f for f in frames if not isinstance(f, dict) or f.get("camera") not in ("rgb", "event")], root)
    names = [f.get("name") for f in frames if isinstance(f, dict)]
    if len(set(names)) != len(names):
        problems.append("cameras.json: duplicate frame names")
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise InputError("; ".join(problems[:3]) + more, cam_path)
    if not any(f["camera"] == "rgb" for f in frames):
        raise InputError("no RGB frames", cam_path)
    for f in frames:
        if "file" not in f:
            raise InputError(f"frame {f['name']!r} has no 'file'", cam_path)
    pts = root / "points.ply"
    if not pts.is_file():
        raise InputError("points.ply missing", root)
    rep_path = root / "report.json"
    report = read_json(rep_path) if rep_path.is_file() else {}
    return Poses(root, frames, pts, report)


def check_out(out: str | Path, scene_root: Path, overwrite: bool) -> Path:
    """The poses folder to write, resolved; refused inside the scene, or existing and not empty
    without ``overwrite`` (checked before any work starts)."""
    out = Path(out).resolve()
    if out == scene_root or out.is_relative_to(scene_root):
        raise InputError("the poses folder must lie outside the scene folder (inputs are never written)", out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise InputError("exists and is not empty (pass --overwrite to replace it)", out)
    return out


def read_e2v_frames(frames_dir: str | Path) -> tuple[Path, list[dict[str, Any]]]:
    """(folder, its frames.json entries) of an ``e2v run`` folder: each with an integer ``t_us``
    and an existing ``file``; InputError naming the file otherwise."""
    frames_dir = Path(frames_dir).resolve()
    meta_path = frames_dir / "frames.json"
    if not frames_dir.is_dir():
        raise InputError("E2V frames folder does not exist", frames_dir)
    if not meta_path.is_file():
        raise InputError("not an 'e2v run' folder: frames.json missing", frames_dir)
    meta = read_json(meta_path)
    entries = meta.get("frames") if isinstance(meta, dict) else None
    if not isinstance(entries, list) or not entries:
        raise InputError("holds no frames", meta_path)
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or not isinstance(e.get("t_us"), int) or not isinstance(e.get("file"), str):
            raise InputError(f"frames[{i}] needs an integer 't_us' and a 'file'", meta_path)
        if not (frames_dir / e["file"]).is_file():
            raise InputError(f"frames[{i}]: {e['file']} does not exist", meta_path)
    ts = [e["t_us"] for e in entries]
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise InputError("frames' t_us must be strictly increasing", meta_path)
    return frames_dir, entries
