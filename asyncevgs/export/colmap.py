"""A COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``) of a run's cameras.

COLMAP's conventions are ours: world-to-camera poses with x right, y down, z forward (``QW QX QY QZ``
is the Hamilton quaternion of ``camera_from_world``'s rotation, ``TX TY TZ`` its translation) and
pixel centres at +0.5, so ``K`` goes in as ``PINHOLE fx fy cx cy`` unchanged. One camera per
distinct (width, height, K); image names are the frames' ``file`` (RGB frames relative to the scene
folder, event views to the poses folder), or their name + .png where they have none. Points are the
splats' centres with their base colour, no tracks (COLMAP reads a model with empty tracks).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.export.run_folder import matrices
from asyncevgs.fileio import atomic_path

SH_C0 = 0.28209479177387814  # the degree-0 spherical harmonic: colour = 0.5 + SH_C0 * sh0


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def dc_colours(sh0: np.ndarray) -> np.ndarray:
    """[N, 3] uint8 base colours of the splats from their degree-0 SH [N, 1, 3] (or [N, 3])."""
    rgb = 0.5 + SH_C0 * np.asarray(sh0, np.float64).reshape(-1, 3)
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def colmap_text(frames: list[dict[str, Any]], points: np.ndarray, colours: np.ndarray) -> dict[str, str]:
    """The three files' contents for ``frames`` (cameras.json entries) and ``points`` [N,3] with
    ``colours`` [N,3] uint8."""
    T, Ks = matrices(frames)
    cams: dict[tuple, int] = {}
    cam_lines, img_lines = [], []
    for i, (f, Tc, K) in enumerate(zip(frames, T, Ks), start=1):
        key = (int(f["width"]), int(f["height"]), *(float(v) for v in np.round(K[[0, 1, 0, 1], [0, 1, 2, 2]], 9)))
        if key not in cams:
            cams[key] = len(cams) + 1
            w, h, fx, fy, cx, cy = key
            cam_lines.append(f"{cams[key]} PINHOLE {w} {h} {fx!r} {fy!r} {cx!r} {cy!r}")
        q, t = wxyz_of(Tc[:3, :3]), Tc[:3, 3]
        name = f.get("file") or f"{f['name']}.png"
        img_lines.append(" ".join([str(i), *(repr(float(v)) for v in (*q, *t)), str(cams[key]), name]))
        img_lines.append("")  # no 2D points
    pts = [
        f"{j} {x!r} {y!r} {z!r} {r} {g} {b} 0"
        for j, ((x, y, z), (r, g, b)) in enumerate(
            zip(np.asarray(points, np.float64).tolist(), np.asarray(colours).tolist()), start=1
        )
    ]
    return {
        "cameras.txt": "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"# Number of cameras: {len(cam_lines)}\n" + "".join(ln + "\n" for ln in cam_lines),
        "images.txt": "# Image list with two lines of data per image:\n"
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
        "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
        f"# Number of images: {len(frames)}, mean observations per image: 0\n" + "".join(ln + "\n" for ln in img_lines),
        "points3D.txt": "# 3D point list with one line of data per point:\n"
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        f"# Number of points: {len(pts)}, mean track length: 0\n" + "".join(ln + "\n" for ln in pts),
    }


def write_colmap(folder: str | Path, frames: list[dict[str, Any]], points: np.ndarray, colours: np.ndarray) -> None:
    """Write the text model into ``folder`` (created; each file atomically)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in colmap_text(frames, points, colours).items():
        with atomic_path(folder / name) as tmp:
            tmp.write_text(text)
