"""nerfstudio's ``transforms.json`` of a run's cameras, and its inverse.

nerfstudio (like instant-ngp and Blender) stores camera-to-world matrices in the OpenGL camera
convention: x right, y up, z backward. From ours (OpenCV ``camera_from_world``, y down, z forward):
``transform_matrix = inverse(camera_from_world) @ diag(1, -1, -1, 1)``. Its pixel centres are at +0.5
(its ray generator's ``pixel_offset``), as ours, so ``fl_x fl_y cx cy`` are K's entries unchanged.
Intrinsics are written per frame (nerfstudio's dataparser reads them there when the top level has
none); ``file_path`` is relative to the folder of transforms.json.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.export.run_folder import matrices

OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])  # flips y and z; its own inverse


def transform_matrix(camera_from_world: np.ndarray) -> np.ndarray:
    """nerfstudio's camera-to-world (OpenGL axes) of an OpenCV camera_from_world."""
    return np.linalg.inv(np.asarray(camera_from_world, np.float64)) @ OPENCV_FROM_OPENGL


def camera_from_world(transform: Any) -> np.ndarray:
    """The inverse of :func:`transform_matrix`."""
    return np.linalg.inv(np.asarray(transform, np.float64) @ OPENCV_FROM_OPENGL)


def transforms_json(frames: list[dict[str, Any]], paths: list[Path | str], base: Path) -> dict[str, Any]:
    """transforms.json's object for ``frames`` (cameras.json entries) whose images are at ``paths``
    (absolute paths are written relative to ``base``, the folder of transforms.json)."""
    T, Ks = matrices(frames)
    out = []
    for f, Tc, K, p in zip(frames, T, Ks, paths):
        rel = os.path.relpath(p, base) if Path(p).is_absolute() else str(p)
        out.append(
            {
                "file_path": Path(rel).as_posix(),
                "transform_matrix": transform_matrix(Tc).tolist(),
                "fl_x": float(K[0, 0]),
                "fl_y": float(K[1, 1]),
                "cx": float(K[0, 2]),
                "cy": float(K[1, 2]),
                "w": int(f["width"]),
                "h": int(f["height"]),
                "asyncevgs_camera": f["camera"],
                "asyncevgs_name": f["name"],
                **({"t_us": int(f["t_us"])} if "t_us" in f else {}),
            }
        )
    return {"camera_model": "OPENCV", "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "frames": out}


def frames_of_transforms(obj: dict[str, Any]) -> list[dict[str, Any]]:
    """cameras.json-like entries (name, camera, width, height, K, camera_from_world) read back from a
    transforms.json object (the round trip of :func:`transforms_json`)."""
    out = []
    for i, f in enumerate(obj["frames"]):
        K = [[f["fl_x"], 0.0, f["cx"]], [0.0, f["fl_y"], f["cy"]], [0.0, 0.0, 1.0]]
        out.append(
            {
                "name": f.get("asyncevgs_name", f"frame_{i:06d}"),
                "camera": f.get("asyncevgs_camera", "rgb"),
                "width": int(f["w"]),
                "height": int(f["h"]),
                "K": K,
                "camera_from_world": camera_from_world(f["transform_matrix"]).tolist(),
                "file": f["file_path"],
            }
        )
    return out
