"""Handheld trajectories: a smooth sweep plus hand shake (training), a slow stable pass (test).

Poses are ``camera_from_world`` 4x4 float64 of the RGB camera, as functions of world time in seconds
(the RGB camera's clock minus its offset, see rig.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from asyncevgs.errors import InputError


def look_at(center: np.ndarray, target: np.ndarray) -> np.ndarray:
    """camera_from_world [4, 4] of a camera at ``center`` looking at ``target``; world y is down."""
    c = np.asarray(center, np.float64)
    z = np.asarray(target, np.float64) - c
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    if np.linalg.norm(x) < 1e-9:
        raise InputError("look_at: viewing direction is vertical")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ c
    return T


def rotvec_to_matrix(r: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector [3] (radians) -> 3x3."""
    th = float(np.linalg.norm(r))
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


@dataclass
class Shake:
    """Hand shake: sums of sinusoids (2-9 Hz) in camera-frame rotation and translation, unit amplitude."""

    freqs: np.ndarray  # [6, M] Hz
    phases: np.ndarray  # [6, M] radians
    weights: np.ndarray  # [6, M]

    @staticmethod
    def random(rng: np.random.Generator, m: int = 4) -> Shake:
        f = rng.uniform(2.0, 9.0, (6, m))
        w = rng.uniform(0.5, 1.0, (6, m)) / f  # physical shake: less amplitude at higher frequency
        w /= np.sqrt((w**2).sum(1, keepdims=True) / 2)  # unit RMS per axis
        return Shake(f, rng.uniform(0, 2 * np.pi, (6, m)), w)

    def __call__(self, t: float) -> np.ndarray:
        """[6] (rotation vector, translation) of unit RMS per axis at time t."""
        return (self.weights * np.sin(2 * np.pi * self.freqs * t + self.phases)).sum(1)


@dataclass
class Sweep:
    """Training sweep: centre moves start -> end (smooth ease in/out) over ``duration`` s looking at target,
    with shake of ``rot_deg`` RMS degrees and ``trans_m`` RMS metres on top."""

    start: np.ndarray
    end: np.ndarray
    target: np.ndarray
    duration: float
    shake: Shake
    rot_deg: float
    trans_m: float

    def pose(self, t: float) -> np.ndarray:
        u = np.clip(t / self.duration, -0.2, 1.2)
        s = u - np.sin(2 * np.pi * u) / (2 * np.pi) * 0.5  # eased, never stops (speed >= half the mean)
        c = self.start + (self.end - self.start) * s
        T = look_at(c, self.target)
        sh = self.shake(t)
        d = np.eye(4)
        d[:3, :3] = rotvec_to_matrix(np.radians(self.rot_deg) * sh[:3])
        d[:3, 3] = self.trans_m * sh[3:]
        return d @ T

    def poses(self, t: np.ndarray) -> np.ndarray:
        """:meth:`pose` at many times at once, [N, 4, 4] (equal to it up to float rounding)."""
        t = np.asarray(t, np.float64).ravel()
        u = np.clip(t / self.duration, -0.2, 1.2)
        s = u - np.sin(2 * np.pi * u) / (2 * np.pi) * 0.5
        c = self.start + (self.end - self.start) * s[:, None]  # [N, 3]
        z = self.target - c
        z /= np.linalg.norm(z, axis=1, keepdims=True)
        x = np.cross(np.array([0.0, 1.0, 0.0]), z)
        n = np.linalg.norm(x, axis=1, keepdims=True)
        if np.any(n < 1e-9):
            raise InputError("look_at: viewing direction is vertical")
        x /= n
        y = np.cross(z, x)
        T = np.zeros((len(t), 4, 4))
        T[:, :3, :3] = np.stack([x, y, z], 1)
        T[:, :3, 3] = -np.einsum("nij,nj->ni", T[:, :3, :3], c)
        T[:, 3, 3] = 1.0
        sh = (self.shake.weights * np.sin(2 * np.pi * self.shake.freqs * t[:, None, None] + self.shake.phases)).sum(2)  # [N, 6]
        r = np.radians(self.rot_deg) * sh[:, :3]
        th = np.linalg.norm(r, axis=1)
        k = r / np.maximum(th, 1e-300)[:, None]
        Kx = np.zeros((len(t), 3, 3))
        Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
        Kx[:, 1, 0], Kx[:, 2, 0], Kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
        Rs = np.eye(3) + np.sin(th)[:, None, None] * Kx + (1 - np.cos(th))[:, None, None] * (Kx @ Kx)
        Rs[th < 1e-12] = np.eye(3)
        d = np.zeros((len(t), 4, 4))
        d[:, :3, :3] = Rs
        d[:, :3, 3] = self.trans_m * sh[:, 3:]
        d[:, 3, 3] = 1.0
        return d @ T


@dataclass
class StablePass:
    """Slow stable pass of the RGB camera alone: evenly spaced views along the sweep path, offset
    ``offset`` (metres, world) so that they are novel views, no shake."""

    start: np.ndarray
    end: np.ndarray
    target: np.ndarray
    offset: np.ndarray

    def poses(self, n: int) -> list[np.ndarray]:
        out = []
        for k in range(n):
            u = (k + 0.5) / n
            out.append(look_at(self.start + (self.end - self.start) * u + self.offset, self.target))
        return out


def blur_extent_px(poses: list[np.ndarray], K: np.ndarray, points: np.ndarray) -> float:
    """Mean (over points) image path length in pixels along a sequence of poses (one exposure).

    points: [M, 3] world points (in front of the camera)."""
    prev = None
    length = np.zeros(len(points))
    for T in poses:
        pc = points @ T[:3, :3].T + T[:3, 3]
        z = np.maximum(pc[:, 2], 1e-3)
        uv = np.stack([K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]], 1)
        if prev is not None:
            length += np.linalg.norm(uv - prev, axis=1)
        prev = uv
    return float(length.mean())
