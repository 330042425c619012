"""A phone video's frames with their presentation timestamps, and what its metadata says (PyAV).

Times are the stream's presentation timestamps (``pts * time_base``, seconds) in the RGB camera's own
clock, as the file holds them: variable frame rates (phones drop to 24 fps in low light) come
through as they are. A file whose frames carry no timestamps is read only when its frame rate is
stated (``fps``) or is one single rate by every measure the container gives; otherwise that is an
error (a variable frame rate cannot be recovered without timestamps). Rotation metadata (a portrait
phone video is stored landscape with a display matrix) is an error: the frames would not be what
the user saw, and the pose stages assume upright pixels.

Intrinsics: QuickTime's ``com.apple.quicktime.camera.focal_length.35mm_equivalent`` (iPhones write
it) gives ``fx = fy = f35 * diagonal_px / 43.27`` (the 35 mm equivalent is defined on the diagonal),
principal point at the image centre. Without it, :func:`estimate_K` assumes a 26 mm-equivalent lens
(the main camera of most phones), flagged as an estimate.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)  # 43.27 mm: what "35 mm equivalent" focal lengths refer to
PHONE_F35_MM = 26.0  # main camera of most phones (iPhone wide, Pixel, Galaxy)
FOCAL_KEYS = ("com.apple.quicktime.camera.focal_length.35mm_equivalent", "focal_length_35mm_equivalent")
DESCRIBE_KEYS = (
    "com.apple.quicktime.make",
    "com.apple.quicktime.model",
    "com.apple.quicktime.software",
    "com.apple.quicktime.camera.lens_model",
    "com.android.manufacturer",
    "com.android.model",
    "com.android.capture.fps",
    "make",
    "model",
    "creation_time",
    "encoder",
)


@dataclass
class VideoInfo:
    """What the container says of its first video stream."""

    path: Path
    width: int
    height: int
    codec: str
    container: str
    time_base: Fraction | None
    average_rate: Fraction | None  # frames / duration (the demuxer's measure)
    base_rate: Fraction | None  # the nominal (lowest common) rate
    rotation: int  # degrees of the display matrix, 0 when upright
    sample_aspect: Fraction | None
    metadata: dict[str, str] = field(default_factory=dict)  # container and stream tags, merged


@dataclass
class Frame:
    """A decoded frame; its pixels are converted only when asked for (skipped frames cost no conversion)."""

    index: int  # presentation order in the video
    t_s: float  # presentation time, seconds, RGB clock
    av_frame: Any

    def rgb(self) -> np.ndarray:
        """[H, W, 3] uint8 (the decoder's colour matrix and range applied by swscale)."""
        return self.av_frame.to_ndarray(format="rgb24")


def _fraction(x: Any) -> Fraction | None:
    return None if x is None or x == 0 else Fraction(x)


def open_video(path: str | Path):
    """PyAV container of ``path``; InputError naming the file when it is no video PyAV can read."""
    import av

    path = Path(path)
    if not path.is_file():
        raise InputError("video file does not exist", path)
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError, UnicodeDecodeError) as e:
        raise InputError(f"not a readable video ({e})", path) from None
    if not container.streams.video:
        container.close()
        raise InputError("holds no video stream", path)
    return container


def probe(container, first, path: Path) -> VideoInfo:
    """VideoInfo of the first video stream; ``first`` is its first decoded frame (for the display matrix)."""
    s = container.streams.video[0]
    meta = {str(k): str(v) for k, v in {**dict(container.metadata), **dict(s.metadata)}.items()}
    rotation = int(round(first.rotation or 0)) % 360 if first is not None else 0
    if not rotation and "rotate" in meta:  # files muxed by older tools keep it as a tag
        try:
            rotation = int(float(meta["rotate"])) % 360
        except ValueError:
            raise InputError(f"unreadable rotation tag {meta['rotate']!r}", path) from None
    return VideoInfo(
        path,
        s.codec_context.width,
        s.codec_context.height,
        s.codec_context.name,
        container.format.name,
        _fraction(s.time_base),
        _fraction(s.average_rate),
        _fraction(s.base_rate),
        rotation,
        _fraction(s.sample_aspect_ratio),
        meta,
    )


def check_upright(info: VideoInfo) -> None:
    """InputError for rotated videos and non-square pixels (neither is what the pose stages model)."""
    if info.rotation:
        raise InputError(
            f"rotated video: its rotation metadata turns it by {info.rotation} degrees; store it upright first, "
            "e.g. 'ffmpeg -i IN -fps_mode passthrough -c:v libx264 -crf 12 OUT.mp4' (ffmpeg applies the rotation "
            "when it re-encodes and keeps the timestamps)",
            info.path,
        )
    if info.sample_aspect is not None and info.sample_aspect != 1:
        raise InputError(
            f"non-square pixels (sample aspect ratio {info.sample_aspect}); rescale to square pixels first", info.path
        )


def rate_without_timestamps(rates: list[Fraction | None], fps: float | None, path: Path) -> float:
    """The frame rate that spaces frames that carry no timestamp: ``fps`` where stated, else the
    container's rate where all its measures (``rates``: average, nominal) agree; otherwise the frame
    rate may vary and nothing says how, an InputError."""
    if fps is not None:
        return float(fps)
    known = {r for r in rates if r is not None}
    if len(known) != 1:
        said = " / ".join(f"{float(r):g}" for r in sorted(known)) or "none"
        raise InputError(
            f"variable frame rate without timestamps: the frames carry no presentation times and the container "
            f"gives no single frame rate (it says {said} fps); remux it with timestamps (e.g. into .mp4 or .mkv) "
            "or, for a constant-rate video, state the rate with --fps",
            path,
        )
    return float(next(iter(known)))


def frame_times(
    pts: Iterable[int | None], time_base: Fraction | None, rates: list[Fraction | None], fps: float | None, path: Path
) -> Iterator[float]:
    """Presentation times (s) of decoded frames from their ``pts``, lazily (one per frame, in order).
    Frames without any timestamp are spaced by :func:`rate_without_timestamps`. InputError for a
    timestamp missing where others are present, and for times that do not increase.

    >>> list(frame_times([0, 512, 1024], Fraction(1, 15360), [], None, Path("v.mp4")))
    [0.0, 0.03333333333333333, 0.06666666666666667]
    """
    rate, prev = None, None
    for i, p in enumerate(pts):
        if i == 0 and p is None:
            rate = rate_without_timestamps(rates, fps, path)
        if rate is not None:
            if p is not None:
                raise InputError(f"frame {i} has a presentation timestamp but the first frame has none; remux the video", path)
            yield i / rate
            continue
        if p is None:
            raise InputError(f"frame {i} has no presentation timestamp while earlier frames have; remux the video", path)
        if time_base is None:
            raise InputError("the video stream has no time base for its timestamps", path)
        t = float(p * time_base)
        if prev is not None and t <= prev:
            raise InputError(f"frame {i}'s presentation time {t:.6f} s does not increase (previous {prev:.6f} s)", path)
        prev = t
        yield t


def decode_frames(path: str | Path, *, fps: float | None = None) -> tuple[VideoInfo, Iterator[Frame]]:
    """(VideoInfo, its frames in presentation order with their times, lazily). Rotation and pixel shape
    are checked on the first frame, before anything is written; the timestamps as the frames come."""
    import av

    path = Path(path)
    container = open_video(path)
    try:
        decoded = container.decode(video=0)
        first = next(decoded, None)
        info = probe(container, first, path)
        check_upright(info)
        if first is None:
            raise InputError("the video stream decodes to no frame", path)
    except av.FFmpegError as e:
        container.close()
        raise InputError(f"cannot decode the video ({e})", path) from None
    except BaseException:
        container.close()
        raise

    def frames() -> Iterator[Frame]:
        try:
            a, b = itertools.tee(itertools.chain([first], decoded))
            times = frame_times((f.pts for f in a), info.time_base, [info.average_rate, info.base_rate], fps, path)
            for i, (t, f) in enumerate(zip(times, b)):
                yield Frame(i, t, f)
        except av.FFmpegError as e:
            raise InputError(f"cannot decode the video ({e})", path) from None
        finally:
            container.close()

    return info, frames()


def estimate_K(width: int, height: int, f35_mm: float = PHONE_F35_MM) -> np.ndarray:
    """Pinhole K of a ``f35_mm`` 35 mm-equivalent lens (diagonal rule), principal point at the centre
    (pixel centres at +0.5: the image centre is (W/2, H/2))."""
    f = f35_mm * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def intrinsics(info: VideoInfo) -> tuple[np.ndarray, str, bool]:
    """(K, where it came from, whether it is an estimate): the metadata's 35 mm-equivalent focal length
    where the file has one, else the phone-lens estimate."""
    for key in FOCAL_KEYS:
        v = info.metadata.get(key)
        try:
            f35 = float(v) if v is not None else None
        except ValueError:
            f35 = None
        if f35 is not None and 1.0 < f35 < 1000.0:
            return estimate_K(info.width, info.height, f35), f"metadata: {key} = {f35:g} mm (35 mm equivalent)", False
    return (
        estimate_K(info.width, info.height),
        f"estimate: {PHONE_F35_MM:g} mm-equivalent phone lens, principal "
        "point at the centre (no focal length in the file's metadata); the pose stage estimates K",
        True,
    )


def describe(info: VideoInfo) -> dict[str, Any]:
    """The video's facts worth keeping in scene.json (size, codec, rates, known device tags)."""
    d: dict[str, Any] = {
        "file": str(info.path),
        "container": info.container,
        "codec": info.codec,
        "width": info.width,
        "height": info.height,
        "average_fps": None if info.average_rate is None else float(info.average_rate),
        "nominal_fps": None if info.base_rate is None else float(info.base_rate),
    }
    tags = {k: info.metadata[k] for k in DESCRIBE_KEYS if k in info.metadata}
    if tags:
        d["metadata"] = tags
    return d
