"""The rig model: trajectory interpolation and the extrinsic + clock fit, on synthetic poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from asyncevgs.errors import InputError
from asyncevgs.evaluate.align import rotation_angle_deg
from asyncevgs.poses.rig import Trajectory, fit_rig


def _pose(rotvec, centre) -> np.ndarray:
    """camera_from_world from a world-from-camera rotation vector and a centre."""
    R = Rotation.from_rotvec(rotvec).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ np.asarray(centre, float)
    return T


def _event_path(t_us: np.ndarray) -> np.ndarray:
    """A handheld-like sweep: 1 m to the side over 2 s, with a wobble in all three rotations."""
    s = (t_us - 1e6) / 1e6
    return np.array(
        [
            _pose(
                [0.05 * np.sin(3 * si), 0.3 * si + 0.04 * np.sin(5 * si), 0.03 * np.cos(4 * si)],
                [si, 0.1 * np.sin(2 * si), 0.05 * si**2],
            )
            for si in s
        ]
    )


def _rig_case(noise_deg: float = 0.05, noise_m: float = 0.002, seed: int = 0):
    rng = np.random.default_rng(seed)
    t_ev = np.linspace(0, 2e6, 61)
    traj_true = Trajectory(np.linspace(0, 2e6, 401), _event_path(np.linspace(0, 2e6, 401)))
    E = _pose([0.02, -0.05, 0.01], [0.045, -0.01, 0.005])  # event_from_rgb
    b = -38.8e6  # t_event = t_rgb + b
    t_rgb = 38.85e6 + np.arange(28) * 66_667.0
    rgb_true = np.linalg.inv(E)[None] @ traj_true.at(t_rgb + b)
    noisy = []
    for T in rgb_true:
        d = _pose(rng.normal(0, np.radians(noise_deg), 3), rng.normal(0, noise_m, 3))
        noisy.append(d @ T)
    # the "SfM" trajectory: true poses at the event-frame times (slightly noisy as well)
    ev = np.array(
        [_pose(rng.normal(0, np.radians(noise_deg / 2), 3), rng.normal(0, noise_m / 2, 3)) @ T for T in traj_true.at(t_ev)]
    )
    return Trajectory(t_ev, ev, max_extrapolate_us=33_333), E, b, t_rgb, np.array(noisy), rgb_true


def test_trajectory_passes_through_its_poses_and_interpolates_on_se3():
    t = np.array([0.0, 1e6, 2e6])
    P = _event_path(np.array([1e6 - 1e6, 1e6, 2e6]))
    tr = Trajectory(t, P, max_extrapolate_us=1e5)
    np.testing.assert_allclose(tr.at(t), P, atol=1e-12)
    mid = tr.at([0.5e6])[0]  # halfway: centre halfway, rotation halfway
    c0, c1, cm = (-T[:3, :3].T @ T[:3, 3] for T in (P[0], P[1], mid))
    np.testing.assert_allclose(cm, (c0 + c1) / 2, atol=1e-12)
    a01 = rotation_angle_deg(P[0][:3, :3], P[1][:3, :3])
    assert rotation_angle_deg(mid[:3, :3], P[0][:3, :3]) == pytest.approx(a01 / 2, rel=1e-6)
    assert tr.inside(np.array([-1e5, -1e5 - 1, 2.1e6, 2.1e6 + 1])).tolist() == [True, False, True, False]
    with pytest.raises(InputError, match="increasing"):
        Trajectory(np.array([0.0, 0.0]), P[:2])


def test_rig_and_clock_recovered_from_noisy_registrations():
    traj, E, b, t_rgb, noisy, _ = _rig_case()
    fit = fit_rig(t_rgb, noisy, traj)
    assert fit.a == 1.0 and not fit.rate_fitted  # 2 s of frames: the rate is not fitted
    assert abs(fit.b - b) < 3000  # µs; a frame is 66,667 µs
    assert rotation_angle_deg(fit.event_from_rgb[:3, :3], E[:3, :3]) < 0.1
    assert np.linalg.norm(fit.event_from_rgb[:3, 3] - E[:3, 3]) < 0.01  # 1 cm on a 1 m sweep
    assert fit.inliers.all()


def test_outliers_are_rejected_and_unregistered_frames_placed():
    traj, E, b, t_rgb, noisy, truth = _rig_case(seed=1)
    bad = noisy.copy()
    bad[3] = _pose([0.3, 0.0, 0.0], [0.2, 0.0, 0.0]) @ bad[3]  # two wrong PnP solutions
    bad[17] = _pose([0.0, -0.2, 0.0], [0.0, 0.3, 0.0]) @ bad[17]
    used = np.array([0, 3, 5, 9, 12, 17, 20, 26])  # only 8 of 28 frames "registered"
    fit = fit_rig(t_rgb[used], bad[used], traj)
    assert not fit.inliers[1] and not fit.inliers[5] and fit.inliers[[0, 2, 3, 4, 6, 7]].all()
    placed, inside = fit.place(traj, t_rgb)  # every frame, registered or not
    assert inside.all()
    rest = np.setdiff1d(np.arange(len(t_rgb)), used)
    rot = rotation_angle_deg(placed[rest, :3, :3], truth[rest, :3, :3])
    cen = np.linalg.norm((np.linalg.inv(placed[rest]) - np.linalg.inv(truth[rest]))[:, :3, 3], axis=1)
    assert rot.max() < 0.2 and cen.max() < 0.01


def test_exposure_mid_times_are_chosen_when_they_fit_better():
    traj, E, b, t_rgb, noisy, _ = _rig_case(noise_deg=0.02, noise_m=0.0005, seed=2)
    exposure = np.linspace(10_000, 60_000, len(t_rgb))  # varying: a constant one is just an offset
    starts = t_rgb - exposure / 2  # the given stamps mark exposure starts; the poses are mid-exposure
    fit = fit_rig(starts, noisy, traj, {"exposure_mid": starts + exposure / 2})
    assert fit.times == "exposure_mid"
    assert abs(fit.b - b) < 3000


def test_rate_is_fitted_on_long_sequences_and_bounded():
    traj, E, b, t_rgb, noisy, _ = _rig_case(seed=3)
    fit = fit_rig(t_rgb, noisy, traj, fit_rate=True)
    assert fit.rate_fitted and abs(fit.a - 1) <= 500e-6 + 1e-12


def test_too_few_frames_refused():
    traj, E, b, t_rgb, noisy, _ = _rig_case()
    with pytest.raises(InputError, match="at least 3"):
        fit_rig(t_rgb[:2], noisy[:2], traj)


def test_cubic_trajectory_follows_a_shaking_path_better_than_slerp():
    knots = np.linspace(0, 2e6, 61)  # event frames 33 ms apart on a path that shakes at 1.5-2.5 Hz
    dense = np.linspace(0.1e6, 1.9e6, 400)

    def shaky(t):
        s = t / 1e6
        return np.array(
            [
                _pose(
                    [0.05 * np.sin(10 * si), 0.3 * si + 0.04 * np.sin(15 * si), 0.03 * np.cos(12 * si)],
                    [si, 0.1 * np.sin(9 * si), 0.05 * si**2],
                )
                for si in s
            ]
        )

    truth = shaky(dense)
    lin = Trajectory(knots, shaky(knots))
    cub = Trajectory(knots, shaky(knots), cubic=True)
    np.testing.assert_allclose(cub.at(knots), shaky(knots), atol=1e-9)
    e_lin = rotation_angle_deg(lin.at(dense)[:, :3, :3], truth[:, :3, :3])
    e_cub = rotation_angle_deg(cub.at(dense)[:, :3, :3], truth[:, :3, :3])
    assert e_cub.max() < 0.2 * e_lin.max()
    # past the ends: the end segments' constant velocity, continuous with the spline at the knots
    cub_x = Trajectory(knots, shaky(knots), max_extrapolate_us=1e4, cubic=True)
    lin_x = Trajectory(knots, shaky(knots), max_extrapolate_us=1e4)
    np.testing.assert_allclose(cub_x.at([-5e3, 2e6 + 5e3]), lin_x.at([-5e3, 2e6 + 5e3]), atol=1e-12)


def test_rgb_only_reconstruction_is_linked_to_the_event_trajectory_without_matches():
    from asyncevgs.poses.rig import align_sequence

    traj, E, b, t_rgb, noisy, truth = _rig_case(noise_deg=0.03, noise_m=0.001, seed=4)
    # the RGB-only SfM's own world: rotated, shifted and scaled by 0.3
    S = _pose([0.4, -1.0, 0.2], [2.0, -1.0, 0.5])
    own = noisy @ np.linalg.inv(S)  # camera_from_world2 = camera_from_world1 @ world1_from_world2
    own[:, :3, 3] *= 0.3  # world2 = 0.3 x world1 (centres scale, rotations do not)
    aligned, info = align_sequence(t_rgb, own, traj)
    assert abs(info["b"] - b) < 5000
    rot = rotation_angle_deg(aligned[:, :3, :3], truth[:, :3, :3])
    cen = np.linalg.norm((np.linalg.inv(aligned) - np.linalg.inv(truth))[:, :3, 3], axis=1)
    # a starting point for guided matching: the 3.1 deg extrinsic rotation is partly left in it
    assert np.median(rot) < 3.5 and np.median(cen) < 0.05
    assert info["scale"] == pytest.approx(1 / 0.3, rel=0.02)
