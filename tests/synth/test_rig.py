"""Rig (clocks, extrinsic, sensor response) and trajectory tests."""

from __future__ import annotations

import numpy as np

from asyncevgs.synth.rig import ClockConfig, EventCameraConfig, RgbCameraConfig, Rig
from asyncevgs.synth.trajectory import Shake, Sweep, blur_extent_px, look_at, rotvec_to_matrix


def _rig(seed: int = 0, scale: float = 1.0) -> Rig:
    return Rig.draw(RgbCameraConfig(), EventCameraConfig(), ClockConfig(), scale, np.random.default_rng(seed))


def test_clocks_round_trip_and_are_unrelated():
    rig = _rig()
    s = np.linspace(0, 2, 50)
    t = rig.event_us(s)
    assert t.dtype == np.int64 and np.all(np.diff(t) > 0) and t.min() > 0
    np.testing.assert_allclose(rig.world_from_event_us(t), s, atol=1e-6)
    # the RGB clock is not the event clock in any unit: offsets and drift differ
    assert abs(rig.rgb_clock(0.0) - t[0] * 1e-6) > 1.0
    assert rig.drift != 0.0
    other = _rig(seed=1)
    assert other.event_offset_s != rig.event_offset_s


def test_extrinsic_is_rigid_with_baseline_and_rotation():
    rig = _rig()
    E = rig.event_from_rgb
    np.testing.assert_allclose(E[:3, :3] @ E[:3, :3].T, np.eye(3), atol=1e-12)
    centre = -E[:3, :3].T @ E[:3, 3]  # event camera centre in rgb coordinates
    np.testing.assert_allclose(centre, EventCameraConfig().baseline_m, atol=1e-12)
    T = look_at(np.array([0.1, -0.2, 0.0]), np.array([0.0, 0.0, 3.0]))
    Te = rig.event_pose(T)
    np.testing.assert_allclose(Te @ np.linalg.inv(T), E, atol=1e-12)


def test_rgb_scale_changes_resolution_and_intrinsics():
    a, b = _rig(scale=1.0), _rig(scale=0.5)
    assert b.rgb_size == (160, 90) and a.rgb_size == (320, 180)
    assert abs(b.K_rgb[0, 0] * 2 - a.K_rgb[0, 0]) < 1e-9


def test_rgb_response_monotone_8bit_and_noisy_only_with_rng():
    rig = _rig()
    ramp = np.linspace(0, 1, 256)[None, :, None].repeat(3, 2)
    y = rig.rgb_response(ramp, None)
    assert y.dtype == np.uint8 and np.all(np.diff(y[0, :, 0].astype(int)) >= 0) and y.max() == 255
    flat = np.full((64, 64, 3), 0.3)
    clean = rig.rgb_response(flat, None)
    noisy = rig.rgb_response(flat, np.random.default_rng(0))
    assert np.unique(clean).size == 1 and noisy.std() > 0.5
    assert abs(float(noisy.mean()) - float(clean.mean())) < 1.0  # noise is zero-mean


def test_shake_unit_rms_and_sweep_blur_scales_with_amplitude():
    sh = Shake.random(np.random.default_rng(0))
    v = np.stack([sh(t) for t in np.linspace(0, 20, 4000)])
    np.testing.assert_allclose(np.sqrt((v**2).mean(0)), 1.0, atol=0.15)
    K = np.array([[300.0, 0, 160], [0, 300.0, 90], [0, 0, 1]])
    pts = np.random.default_rng(1).uniform([-1, -1, 3], [1, 1, 5], (200, 3))

    def blur(a: float) -> float:
        sw = Sweep(np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 4.0]), 2.0, sh, a, 0.0)
        return blur_extent_px([sw.pose(s) for s in np.linspace(0.5, 0.53, 9)], K, pts)

    assert blur(0.0) == 0.0  # no translation, no shake: sharp
    assert 1.8 < blur(2.0) / blur(1.0) < 2.2  # small-angle: blur proportional to the shake


def test_rotvec_is_a_rotation():
    R = rotvec_to_matrix(np.array([0.3, -0.2, 0.1]))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1) < 1e-12
    np.testing.assert_allclose(R @ np.array([0.3, -0.2, 0.1]), [0.3, -0.2, 0.1], atol=1e-12)
