"""Sim3 alignment of estimated cameras to ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.evaluate.align import Sim3, fit_sim3, pose_errors, rotation_angle_deg


def _cameras(rng: np.random.Generator, n: int, centres: np.ndarray | None = None) -> np.ndarray:
    """Random camera_from_world [n, 4, 4] (float64)."""
    R_wc = Rotation.random(n, random_state=rng).as_matrix()
    c = rng.uniform(-2, 2, (n, 3)) if centres is None else centres
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = np.swapaxes(R_wc, 1, 2)
    T[:, :3, 3] = -np.einsum("nij,nj->ni", T[:, :3, :3], c)
    return T


def _random_sim3(rng: np.random.Generator) -> Sim3:
    return Sim3(float(np.exp(rng.uniform(np.log(0.3), np.log(3.0)))), Rotation.random(random_state=rng).as_matrix(),
                rng.uniform(-5, 5, 3))  # fmt: skip


def _centres(T: np.ndarray) -> np.ndarray:
    return -np.einsum("nji,nj->ni", T[:, :3, :3], T[:, :3, 3])


def _assert_close_sim3(a: Sim3, b: Sim3, tol: float) -> None:
    assert a.scale == pytest.approx(b.scale, rel=tol)
    np.testing.assert_allclose(a.R, b.R, atol=tol)
    np.testing.assert_allclose(a.t, b.t, atol=tol * max(1.0, np.abs(b.t).max()))


@pytest.mark.parametrize("seed", range(5))
def test_recovers_known_sim3_noise_free(seed: int) -> None:
    rng = np.random.default_rng(seed)
    gt = _cameras(rng, 12)
    true = _random_sim3(rng)
    est = true.inverse().apply_camera_from_world(gt)  # gt = true(est)
    fit = fit_sim3(est, gt)
    _assert_close_sim3(fit, true, 1e-9)
    err = pose_errors(fit.apply_camera_from_world(est), gt)
    assert err["centre_error"].shape == (12,) and err["rotation_error_deg"].shape == (12,)
    assert err["centre_error"].max() < 1e-9 and err["rotation_error_deg"].max() < 1e-6


@pytest.mark.parametrize("seed", range(3))
def test_recovers_known_sim3_noisy(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    gt = _cameras(rng, 30)
    true = _random_sim3(rng)
    est = true.inverse().apply_camera_from_world(gt)
    # perturb estimated centres (~1 % of the spread) and rotations (~0.5 deg)
    c = _centres(est)
    sigma_c = 0.01 * (c - c.mean(0)).std()
    c = c + sigma_c * rng.standard_normal(c.shape)
    R_wc = Rotation.from_rotvec(np.radians(0.5) * rng.standard_normal((30, 3))).as_matrix() @ np.swapaxes(est[:, :3, :3], 1, 2)
    noisy = _cameras(rng, 30, c)
    noisy[:, :3, :3] = np.swapaxes(R_wc, 1, 2)
    noisy[:, :3, 3] = -np.einsum("nij,nj->ni", noisy[:, :3, :3], c)
    fit = fit_sim3(noisy, gt)
    assert fit.scale == pytest.approx(true.scale, rel=0.01)
    assert rotation_angle_deg(fit.R, true.R) < 0.3
    err = pose_errors(fit.apply_camera_from_world(noisy), gt)
    assert np.median(err["rotation_error_deg"]) < 1.5  # the 0.5 deg-per-axis noise itself: ~0.8 deg
    # the centre noise is sigma_c per axis in the estimate's units: ~1.6 sigma_c * scale in 3D
    assert np.median(err["centre_error"]) < 3 * sigma_c * true.scale


def test_single_camera() -> None:
    rng = np.random.default_rng(3)
    gt = _cameras(rng, 1)
    est = _cameras(rng, 1)
    fit = fit_sim3(est, gt)
    assert fit.scale == 1.0
    err = pose_errors(fit.apply_camera_from_world(est), gt)
    assert err["centre_error"][0] < 1e-9 and err["rotation_error_deg"][0] < 1e-6


def test_coincident_centres_give_unit_scale() -> None:
    rng = np.random.default_rng(4)
    gt = _cameras(rng, 5, np.tile([1.0, 2.0, 3.0], (5, 1)))
    true = Sim3(2.0, Rotation.random(random_state=rng).as_matrix(), np.array([0.5, -1.0, 2.0]))
    est = true.inverse().apply_camera_from_world(gt)
    fit = fit_sim3(est, gt)
    assert fit.scale == 1.0
    np.testing.assert_allclose(fit.R, true.R, atol=1e-9)
    assert pose_errors(fit.apply_camera_from_world(est), gt)["centre_error"].max() < 1e-9


def test_collinear_centres() -> None:
    rng = np.random.default_rng(5)
    line = np.linspace(-1, 1, 8)[:, None] * np.array([[0.3, -0.8, 0.5]]) + np.array([1.0, 0.0, 2.0])
    gt = _cameras(rng, 8, line)
    true = _random_sim3(rng)
    est = true.inverse().apply_camera_from_world(gt)
    _assert_close_sim3(fit_sim3(est, gt), true, 1e-9)
    with pytest.raises(InputError, match="undetermined"):
        fit_sim3(est, gt, rotation_weight=0.0)
    # centres alone (non-degenerate) suffice without the rotation term
    gt2 = _cameras(rng, 6)
    est2 = true.inverse().apply_camera_from_world(gt2)
    _assert_close_sim3(fit_sim3(est2, gt2, rotation_weight=0.0), true, 1e-9)


def test_round_trip_and_matrix() -> None:
    rng = np.random.default_rng(6)
    s = _random_sim3(rng)
    T = _cameras(rng, 4)
    out = s.apply_camera_from_world(T)
    assert out.dtype == np.float64
    np.testing.assert_allclose(out[:, 3], np.tile([0, 0, 0, 1.0], (4, 1)))
    np.testing.assert_allclose(np.swapaxes(out[:, :3, :3], 1, 2) @ out[:, :3, :3], np.tile(np.eye(3), (4, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(_centres(out), s.apply_points(_centres(T)), atol=1e-12)
    np.testing.assert_allclose(s.inverse().apply_camera_from_world(out), T, atol=1e-12)
    np.testing.assert_allclose(s.apply_camera_from_world(T[0]), out[0])
    X = rng.standard_normal((7, 3))
    np.testing.assert_allclose(s.inverse().apply_points(s.apply_points(X)), X, atol=1e-12)
    Xh = np.concatenate([X, np.ones((7, 1))], 1)
    np.testing.assert_allclose((Xh @ s.matrix().T)[:, :3], s.apply_points(X), atol=1e-12)
    np.testing.assert_allclose(s.inverse().matrix(), np.linalg.inv(s.matrix()), atol=1e-12)
    back = Sim3.from_json(json.loads(json.dumps(s.to_json())))
    _assert_close_sim3(back, s, 1e-15)


def test_sim3_is_read_only_and_validated() -> None:
    s = Sim3.identity()
    with pytest.raises(ValueError):
        s.R[0, 0] = 2.0
    with pytest.raises(AttributeError):
        s.scale = 2.0  # type: ignore[misc]
    with pytest.raises(InputError, match="scale"):
        Sim3(0.0, np.eye(3), np.zeros(3))
    with pytest.raises(InputError, match="rotation"):
        Sim3(1.0, 2 * np.eye(3), np.zeros(3))
    with pytest.raises(InputError, match="rotation"):
        Sim3(1.0, -np.eye(3), np.zeros(3))
    with pytest.raises(ShapeError):
        Sim3(1.0, np.eye(3), np.zeros(4))
    with pytest.raises(InputError):
        Sim3.from_json({"scale": 1.0, "R": [[1, 0], [0, 1]], "t": [0, 0, 0]})
    with pytest.raises(InputError):
        Sim3.from_json({"scale": 1.0})


def test_invalid_inputs() -> None:
    rng = np.random.default_rng(8)
    T = _cameras(rng, 3)
    with pytest.raises(InputError, match="N = 0"):
        fit_sim3(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)))
    with pytest.raises(ShapeError):
        fit_sim3(T, T[:2])
    with pytest.raises(ShapeError):
        fit_sim3(T[:, :3], T[:, :3])
    bad = T.copy()
    bad[1, 0, 3] = np.inf
    with pytest.raises(InputError, match="non-finite"):
        fit_sim3(bad, T)
    bad = T.copy()
    bad[0, :3, :3] *= 2
    with pytest.raises(InputError, match="rotation"):
        fit_sim3(T, bad)
    with pytest.raises(InputError, match="rotation_weight"):
        fit_sim3(T, T, rotation_weight=-1.0)
    with pytest.raises(ShapeError):
        pose_errors(T, T[:2])
