"""The asynchronous rig: RGB camera, event camera, rigid extrinsic and two unrelated clocks.

World time ``s`` (seconds) drives the trajectory. The RGB clock reads ``s + rgb_offset_s``; the event
clock reads ``t_us = round(1e6 * ((1 + drift) * s + event_offset_s))``. Neither offset nor the drift
appears in the scene's inputs; only ``gt/rig.json`` holds them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from asyncevgs.synth.textures import linear_to_srgb
from asyncevgs.synth.trajectory import rotvec_to_matrix


def intrinsics(width: int, height: int, hfov_deg: float, cx_off: float = 0.0, cy_off: float = 0.0) -> np.ndarray:
    """Pinhole K [3, 3] with square pixels and the principal point near the centre (pixel centres at +0.5)."""
    f = width / 2.0 / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0 + cx_off], [0.0, f, height / 2.0 + cy_off], [0.0, 0.0, 1.0]])


@dataclass
class RgbCameraConfig:
    """The phone camera."""

    width: int = 320  # pixels (before --rgb-scale)
    height: int = 180
    hfov_deg: float = 62.0  # horizontal field of view
    fps: float = 15.0  # frame rate of the training sweep
    gamma: float = 2.2  # response curve: display = (gain * linear) ** (1 / gamma) with a soft shoulder
    gain: float = 1.6  # exposure-normalised gain (auto exposure): linear radiance -> sensor [0, 1]
    read_noise: float = 0.004  # std of additive noise on the linear sensor value
    shot_noise: float = 0.0015  # variance per unit linear signal (photon noise: var = shot * I)


@dataclass
class EventCameraConfig:
    """The event camera and its mounting."""

    width: int = 320  # pixels
    height: int = 180
    hfov_deg: float = 70.0  # its own lens: a wider field than the phone's
    rotation_deg: tuple[float, float, float] = (1.5, -3.0, 0.8)  # extrinsic rotation vector (degrees), rgb -> event
    baseline_m: tuple[float, float, float] = (0.045, -0.01, 0.005)  # event camera centre in the rgb frame (metres)
    intensity_gain: float = 1.6  # linear radiance -> event-pixel intensity in [0, 1]


@dataclass
class ClockConfig:
    """The two clocks (the true values are drawn from the seed within these ranges)."""

    rgb_offset_range_s: tuple[float, float] = (5.0, 50.0)  # RGB clock reads s + offset
    event_offset_range_s: tuple[float, float] = (0.5, 3.0)  # event clock offset (keeps timestamps positive)
    drift_ppm_range: tuple[float, float] = (-80.0, 80.0)  # event clock rate error, parts per million


@dataclass
class Rig:
    """A drawn rig: intrinsics, extrinsic and clocks (all ground truth)."""

    K_rgb: np.ndarray
    rgb_size: tuple[int, int]  # (width, height)
    K_event: np.ndarray
    event_size: tuple[int, int]
    event_from_rgb: np.ndarray  # [4, 4]: X_event = event_from_rgb @ X_rgb
    rgb_offset_s: float
    event_offset_s: float
    drift: float  # dimensionless rate error of the event clock
    rgb: RgbCameraConfig
    event: EventCameraConfig

    @staticmethod
    def draw(rgb: RgbCameraConfig, ev: EventCameraConfig, clocks: ClockConfig, rgb_scale: float, rng: np.random.Generator) -> Rig:
        w, h = max(8, round(rgb.width * rgb_scale)), max(8, round(rgb.height * rgb_scale))
        K_rgb = intrinsics(w, h, rgb.hfov_deg, *rng.uniform(-0.01, 0.01, 2) * w)
        K_ev = intrinsics(ev.width, ev.height, ev.hfov_deg, *rng.uniform(-0.01, 0.01, 2) * ev.width)
        E = np.eye(4)
        R = rotvec_to_matrix(np.radians(np.asarray(ev.rotation_deg, np.float64)))
        c = np.asarray(ev.baseline_m, np.float64)  # centre of the event camera in rgb coordinates
        E[:3, :3] = R
        E[:3, 3] = -R @ c
        return Rig(
            K_rgb, (w, h), K_ev, (ev.width, ev.height), E,
            float(rng.uniform(*clocks.rgb_offset_range_s)), float(rng.uniform(*clocks.event_offset_range_s)),
            float(rng.uniform(*clocks.drift_ppm_range)) * 1e-6, rgb, ev,
        )  # fmt: skip

    # --- clocks ---------------------------------------------------------------------------------
    def event_us(self, s: float | np.ndarray) -> np.ndarray:
        """World time (s) -> event clock (int64 us)."""
        return np.rint(1e6 * ((1.0 + self.drift) * np.asarray(s, np.float64) + self.event_offset_s)).astype(np.int64)

    def world_from_event_us(self, t_us: float | np.ndarray) -> np.ndarray:
        """Event clock (us) -> world time (s)."""
        return (np.asarray(t_us, np.float64) * 1e-6 - self.event_offset_s) / (1.0 + self.drift)

    def rgb_clock(self, s: float | np.ndarray) -> np.ndarray:
        return np.asarray(s, np.float64) + self.rgb_offset_s

    def event_pose(self, rgb_camera_from_world: np.ndarray) -> np.ndarray:
        return self.event_from_rgb @ rgb_camera_from_world

    def to_json(self) -> dict:
        """Ground-truth rig description (gt/rig.json)."""
        return {
            "event_from_rgb": self.event_from_rgb,
            "K_rgb": self.K_rgb,
            "K_event": self.K_event,
            "rgb_size": list(self.rgb_size),
            "event_size": list(self.event_size),
            "clock": {
                "rgb_clock_s": "world_s + rgb_offset_s",
                "event_clock_us": "round(1e6 * ((1 + drift) * world_s + event_offset_s))",
                "event_us_from_rgb_s": "round(1e6 * ((1 + drift) * (rgb_s - rgb_offset_s) + event_offset_s))",
                "rgb_offset_s": self.rgb_offset_s,
                "event_offset_s": self.event_offset_s,
                "drift": self.drift,
            },
            "rgb_camera": asdict(self.rgb),
            "event_camera": asdict(self.event),
        }

    # --- sensors --------------------------------------------------------------------------------
    def rgb_response(self, linear: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Linear radiance [H, W, 3] -> 8-bit display image: gain, photon + read noise (if rng), response
        curve with a soft shoulder, quantisation."""
        x = np.asarray(linear, np.float64) * self.rgb.gain
        if rng is not None:
            std = np.sqrt(self.rgb.shot_noise * np.maximum(x, 0.0) + self.rgb.read_noise**2)
            x = x + std * rng.standard_normal(x.shape)
        x = np.clip(x, 0.0, None)
        x = x / (1.0 + 0.15 * x) * 1.15  # soft shoulder: highlights compress instead of clipping hard
        y = np.clip(x, 0.0, 1.0) ** (1.0 / self.rgb.gamma)
        return np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)

    def event_intensity(self, linear_rgb: np.ndarray) -> np.ndarray:
        """Linear radiance [H, W, 3] -> event-pixel linear intensity [H, W] in [0, 1] (luminance)."""
        y = linear_rgb @ np.array([0.2989, 0.5870, 0.1140], np.float32)
        return np.clip(y * self.event.intensity_gain, 0.0, 1.0).astype(np.float32)


__all__ = ["Rig", "RgbCameraConfig", "EventCameraConfig", "ClockConfig", "intrinsics", "linear_to_srgb"]
