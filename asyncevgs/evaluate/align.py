"""Similarity (Sim3) alignment of estimated cameras to ground truth, and the pose errors after it.

The one alignment both the reconstruction evaluation and the poses benchmark use. Cameras are
``camera_from_world`` 4x4 (CONVENTIONS.md). A Sim3 maps estimated world points into the GT world,
``X_gt = s R X_est + t``; a camera with world-from-camera rotation ``R_c`` and centre ``c`` becomes
rotation ``R R_c`` and centre ``s R c + t`` (the camera itself stays rigid: scale only moves centres).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from asyncevgs.errors import InputError, ShapeError, check_shape

_ROT_TOL = 1e-5  # Sim3.R orthonormality
_POSE_TOL = 1e-3  # rotation blocks of input cameras (float32 poses on disk are fine)


def _check_rotation(name: str, R: np.ndarray, tol: float) -> None:
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(initial=0.0)
    if not err <= tol or not (np.linalg.det(R) > 0).all():
        raise InputError(f"{name}: not a rotation (|R^T R - I| = {err:.2e}, or det <= 0)")


@dataclass(frozen=True, eq=False)
class Sim3:
    """``X -> scale * R @ X + t``: scale > 0, R a 3x3 rotation, t [3]; stored float64, read-only."""

    scale: float
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        s = float(self.scale)
        R = np.array(self.R, dtype=np.float64)
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        if not (np.isfinite(s) and s > 0):
            raise InputError(f"Sim3: scale must be finite and > 0, got {self.scale!r}")
        check_shape("Sim3.R", R, (3, 3))
        check_shape("Sim3.t", t, (3,))
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise InputError("Sim3: R and t must be finite")
        _check_rotation("Sim3.R", R, _ROT_TOL)
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "scale", s)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @classmethod
    def identity(cls) -> Sim3:
        return cls(1.0, np.eye(3), np.zeros(3))

    def matrix(self) -> np.ndarray:
        """4x4 float64 ``[[s R, t], [0, 1]]``."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t
        return M

    def inverse(self) -> Sim3:
        """The Sim3 with ``inverse().apply_points(apply_points(X)) == X``."""
        Rt = self.R.T
        return Sim3(1.0 / self.scale, Rt, -(Rt @ self.t) / self.scale)

    def apply_points(self, X: Any) -> np.ndarray:
        """Points X [..., 3] -> ``s R X + t`` [..., 3] float64."""
        X = np.asarray(X, dtype=np.float64)
        check_shape("X", X, ("...", 3))
        return self.scale * X @ self.R.T + self.t

    def apply_camera_from_world(self, T: Any) -> np.ndarray:
        """Estimated camera_from_world T [..., 4, 4] -> the same cameras in the target frame [..., 4, 4].

        World-from-camera rotation ``R_c -> R R_c``, centre ``c -> s R c + t``; the result is a rigid
        float64 4x4 (rotation ``R_cw R^T``, translation ``-R_cw' c'``, last row ``[0, 0, 0, 1]``)."""
        T = np.asarray(T, dtype=np.float64)
        check_shape("T", T, ("...", 4, 4))
        R_cw = T[..., :3, :3]
        c = _centres(T)
        R_new = R_cw @ self.R.T
        c_new = self.apply_points(c)
        out = np.zeros(T.shape, dtype=np.float64)
        out[..., :3, :3] = R_new
        out[..., :3, 3] = -(R_new @ c_new[..., None])[..., 0]
        out[..., 3, 3] = 1.0
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-serialisable dict ``{"scale": float, "R": 3x3 list, "t": 3 list}``."""
        return {"scale": self.scale, "R": self.R.tolist(), "t": self.t.tolist()}

    @classmethod
    def from_json(cls, d: Any) -> Sim3:
        """Inverse of :meth:`to_json`; InputError for a malformed dict."""
        if not isinstance(d, dict) or not {"scale", "R", "t"} <= set(d):
            raise InputError(f"Sim3.from_json: expected a dict with keys scale, R, t, got {d!r:.200}")
        try:
            return cls(float(d["scale"]), np.asarray(d["R"], dtype=np.float64), np.asarray(d["t"], dtype=np.float64))
        except (TypeError, ValueError) as e:
            if isinstance(e, InputError):
                raise
            raise InputError(f"Sim3.from_json: {e}") from e


def _centres(T: np.ndarray) -> np.ndarray:
    """Camera centres [..., 3] of camera_from_world T [..., 4, 4]: ``-R^T t``."""
    R = T[..., :3, :3]
    return -(np.swapaxes(R, -1, -2) @ T[..., :3, 3:4])[..., 0]


def _check_cameras(name: str, T: Any) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    check_shape(name, T, ("N", 4, 4))
    if T.shape[0] == 0:
        raise InputError(f"{name}: no cameras (N = 0)")
    if not np.isfinite(T).all():
        raise InputError(f"{name}: holds non-finite values")
    _check_rotation(f"{name} rotation blocks", T[:, :3, :3], _POSE_TOL)
    return T


def fit_sim3(est_camera_from_world: Any, gt_camera_from_world: Any, rotation_weight: float = 1.0) -> Sim3:
    """The Sim3 that maps estimated cameras [N, 4, 4] onto GT cameras [N, 4, 4] (same order).

    Uses camera centres and rotations. With E_i, G_i the centred estimated / GT camera centres,
    sigma_e^2, sigma_g^2 their mean squared norms, and Q_i = R_gt_wc_i R_est_wc_i^T (world-from-camera
    rotations), the rotation is the Kabsch solution (one SVD, det fixed to +1) maximising
    ``tr(R^T H)`` for ``H = sum_i G_i E_i^T / (sigma_e sigma_g) + rotation_weight * sum_i Q_i``: the
    Umeyama centre term made unit-free plus the rotation residual ``sum_i ||R_gt_i - R R_est_i||_F^2``.
    The scale is then the least-squares one for the centres, ``sum_i G_i . R E_i / sum_i |E_i|^2``, and
    ``t = mean(c_gt) - s R mean(c_est)``. Noise-free cameras are recovered exactly.

    Degenerate cases: if either set of centres has (nearly) zero spread -- N = 1, or all cameras at
    one place, relative spread below 1e-9 -- the scale is undeterminable and set to 1.0 (R comes from
    the rotations alone, t matches the mean centres). Collinear centres are fine when
    rotation_weight > 0 (the rotations fix the roll about the line). If the centres disagree with the
    rotations so badly that the least-squares scale is <= 0, the scale falls back to the ratio of
    spreads ``sigma_g / sigma_e``. Raises InputError for N = 0, mismatched shapes, non-finite values,
    non-rotation blocks, a negative rotation_weight, or when R is undetermined (rotation_weight = 0
    with collinear or coincident centres).
    """
    est = _check_cameras("est_camera_from_world", est_camera_from_world)
    gt = _check_cameras("gt_camera_from_world", gt_camera_from_world)
    if est.shape != gt.shape:
        raise ShapeError(f"fit_sim3: est and gt must both be [N, 4, 4], got {est.shape} and {gt.shape}")
    w = float(rotation_weight)
    if not (np.isfinite(w) and w >= 0):
        raise InputError(f"fit_sim3: rotation_weight must be finite and >= 0, got {rotation_weight!r}")

    c_est, c_gt = _centres(est), _centres(gt)
    mu_e, mu_g = c_est.mean(0), c_gt.mean(0)
    E, G = c_est - mu_e, c_gt - mu_g
    var_e, var_g = float((E * E).sum(1).mean()), float((G * G).sum(1).mean())
    ref_e = max(float(np.abs(c_est).max()), 1e-300) ** 2
    ref_g = max(float(np.abs(c_gt).max()), 1e-300) ** 2
    spread = var_e > 1e-18 * ref_e and var_g > 1e-18 * ref_g and var_e > 0 and var_g > 0

    H = np.zeros((3, 3))
    if spread:
        H += G.T @ E / np.sqrt(var_e * var_g)
    if w > 0:
        # sum_i R_gt_wc_i R_est_wc_i^T with R_wc = R_cw^T
        H += w * np.einsum("nji,njk->ik", gt[:, :3, :3], est[:, :3, :3])
    U, d, Vt = np.linalg.svd(H)
    if not d[1] > 1e-9 * max(d[0], 1e-300):
        raise InputError(
            "fit_sim3: the rotation is undetermined (centres collinear or coincident and no usable "
            f"rotation term; rotation_weight = {w}); singular values {d.tolist()}"
        )
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ S @ Vt

    scale = 1.0
    if spread:
        scale = float(np.einsum("ni,ni->", G, E @ R.T)) / (var_e * len(E))
        if not scale > 0:
            scale = float(np.sqrt(var_g / var_e))
    t = mu_g - scale * R @ mu_e
    return Sim3(scale, R, t)


def rotation_angle_deg(Ra: Any, Rb: Any) -> np.ndarray:
    """Angle in degrees of ``Ra Rb^T`` for rotations Ra, Rb [..., 3, 3] -> [...] (stable near 0 and 180)."""
    D = np.asarray(Ra, dtype=np.float64) @ np.swapaxes(np.asarray(Rb, dtype=np.float64), -1, -2)
    cos = (np.trace(D, axis1=-2, axis2=-1) - 1.0) / 2.0
    v = np.stack([D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]], -1)
    sin = np.linalg.norm(v, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, cos))


def pose_errors(est_aligned: Any, gt: Any) -> dict[str, np.ndarray]:
    """Per-camera errors of aligned estimated cameras vs GT, both camera_from_world [N, 4, 4].

    Returns ``{"centre_error": [N] (distance between camera centres, GT units),
    "rotation_error_deg": [N] (angle of R_est R_gt^T)}``; align first with :func:`fit_sim3` and
    :meth:`Sim3.apply_camera_from_world`."""
    est = _check_cameras("est_aligned", est_aligned)
    ref = _check_cameras("gt", gt)
    if est.shape != ref.shape:
        raise ShapeError(f"pose_errors: est_aligned and gt must both be [N, 4, 4], got {est.shape} and {ref.shape}")
    return {
        "centre_error": np.linalg.norm(_centres(est) - _centres(ref), axis=-1),
        "rotation_error_deg": rotation_angle_deg(est[:, :3, :3], ref[:, :3, :3]),
    }
