"""An mp4 fly-through of the splats along a smoothed path through the RGB training cameras.

The path: the cameras in capture order (cameras.json's order), their centres and rotations smoothed
over the sequence with a Gaussian of ``smooth`` frames (rotations by weighted quaternion averages),
then resampled to ``num_frames`` evenly in arc position: centres by a cubic spline, rotations by
slerp. Each view is rendered with ``asyncevgs.render.rasterization`` (through the evaluation's
``render``) at the first camera's intrinsics scaled to the video size, and encoded H.264 / yuv420p
by imageio-ffmpeg's ffmpeg (both sides even, which 4:2:0 needs).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.fileio import atomic_path


def smooth_path(camera_from_world: np.ndarray, num_frames: int, smooth: float = 2.0) -> np.ndarray:
    """[num_frames, 4, 4] camera_from_world along the smoothed path through ``camera_from_world``
    [N, 4, 4] (N >= 1; one camera gives a still path)."""
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, Slerp

    T = np.asarray(camera_from_world, np.float64)
    R_wc = np.transpose(T[:, :3, :3], (0, 2, 1))  # world_from_camera rotations
    centres = -np.einsum("nij,nj->ni", R_wc, T[:, :3, 3])
    n = len(T)
    if n == 1:
        return np.repeat(T[:1], num_frames, axis=0)
    idx = np.arange(n)
    if smooth > 0:
        w = np.exp(-0.5 * ((idx[:, None] - idx[None, :]) / smooth) ** 2)
        w /= w.sum(axis=1, keepdims=True)
        centres = w @ centres
        rots = Rotation.concatenate([Rotation.from_matrix(R_wc).mean(weights=wi) for wi in w])
    else:
        rots = Rotation.from_matrix(R_wc)
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(centres, axis=0), axis=1))]
    u = arc / arc[-1] if arc[-1] > 1e-12 and np.all(np.diff(arc) > 1e-12) else idx / (n - 1)
    s = np.linspace(0.0, 1.0, num_frames)
    c = CubicSpline(u, centres, bc_type="natural")(s)
    R = Slerp(u, rots)(s).as_matrix()
    out = np.tile(np.eye(4), (num_frames, 1, 1))
    out[:, :3, :3] = np.transpose(R, (0, 2, 1))
    out[:, :3, 3] = -np.einsum("nij,nj->ni", out[:, :3, :3], c)
    return out


def video_size(width: int, height: int, want_width: int | None) -> tuple[int, int]:
    """(W, H) of the video: ``want_width`` (default: the camera's) and the camera's aspect, both even."""
    W = int(want_width or width)
    H = int(round(height * W / width))
    W, H = W - W % 2, H - H % 2
    if W < 2 or H < 2:
        raise InputError(f"a {W}x{H} video is too small (--width)")
    return W, H


def render_path(
    params: dict[str, Any], sh_degree: int, path: np.ndarray, K: np.ndarray, width: int, height: int, W: int, H: int
) -> Iterator[np.ndarray]:
    """[H, W, 3] uint8 renders along ``path`` with ``K`` (of a ``width`` x ``height`` camera) scaled to W x H."""
    import torch

    from asyncevgs.evaluate.run import render

    Ks = np.asarray(K, np.float64).copy()
    Ks[0] *= W / width
    Ks[1] *= H / height
    Kt = torch.tensor(Ks, dtype=torch.float32)
    with torch.no_grad():
        for T in path:
            img = render(params, sh_degree, torch.tensor(T, dtype=torch.float32), Kt, W, H).clamp(0, 1)
            yield (img.numpy() * 255 + 0.5).astype(np.uint8)


def write_mp4(path: str | Path, frames: Iterator[np.ndarray], size: tuple[int, int], fps: float, crf: int = 18) -> int:
    """Encode ``frames`` ([H, W, 3] uint8, ``size`` = (W, H)) to an H.264 mp4 at ``path``, atomically;
    returns the frame count."""
    import imageio_ffmpeg

    n = 0
    with atomic_path(path, ".mp4") as tmp:
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            size,
            fps=fps,
            codec="libx264",
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",
            quality=None,
            macro_block_size=1,
            output_params=["-crf", str(crf), "-f", "mp4"],
            ffmpeg_log_level="error",
        )
        writer.send(None)
        try:
            for f in frames:
                writer.send(np.ascontiguousarray(f))
                n += 1
        finally:
            writer.close()
    return n
