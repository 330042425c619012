"""A scene folder (SPEC "Contracts") from a phone video and an event file: ``asyncevgs capture``.

::

    SCENE/
      rgb/000000.png ...  the kept video frames, in presentation order
      events.<ext>        the event file: a symlink (default) or hard link to it, or a conversion
      scene.json          rgb_camera (size, frames[].t_s = presentation times in the RGB clock,
                          exposure_s where stated, K from metadata or K_estimate), event_camera
                          (size and where it came from), the video's facts

The event file is never copied: linked, or converted when asked (``h5``, ``evt3``). The two
cameras' clocks are unrelated, so ``--start/--end`` cut the video only; the event stream stays
whole (the pose stage finds the clock map). ``rgb_camera.K`` is written only when the video's
metadata gives a focal length; otherwise ``K_estimate`` (with ``K_source`` saying so) leaves K to
the pose stage, which holds a given K fixed. The folder appears only when complete.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from asyncevgs.capture.video import Frame, decode_frames, describe, intrinsics
from asyncevgs.errors import InputError
from asyncevgs.fileio import staged_folder, write_image, write_json
from asyncevgs.scene import SCENE_FORMAT_VERSION

EventFile = Literal["symlink", "hardlink", "h5", "evt3"]


@dataclass
class CaptureConfig:
    """What ``capture`` keeps of the video and how it brings the event file in."""

    fps_max: float | None = None  # keep frames at least 1/fps_max apart (to the nearest frame); None: all
    start_s: float | None = None  # seconds after the first frame (half-open [start, end))
    end_s: float | None = None
    fps: float | None = None  # frame rate of a video whose frames carry no timestamps
    exposure_s: float | None = None  # the RGB exposure time where known (a video does not say)
    event_file: EventFile = "symlink"
    width: int | None = None  # event sensor size where the event file does not state it
    height: int | None = None
    overwrite: bool = False


def select_frames(
    frames: Iterable[Frame], fps_max: float | None = None, start_s: float | None = None, end_s: float | None = None
) -> Iterator[Frame]:
    """The frames in ``[start_s, end_s)`` (seconds after the first frame), thinned greedily so that kept
    frames lie at least ``1/fps_max`` apart, less half the last source interval (so that a 30 fps video
    at ``fps_max=15`` keeps every second frame despite timestamp jitter). Stops reading past ``end_s``."""
    t0 = last = prev = None
    for f in frames:
        if t0 is None:
            t0 = f.t_s
        rel = f.t_s - t0
        if end_s is not None and rel >= end_s - 1e-9:
            return
        step = 0.0 if prev is None else f.t_s - prev
        prev = f.t_s
        if start_s is not None and rel < start_s - 1e-9:
            continue
        if fps_max is not None and last is not None and f.t_s - last < 1.0 / fps_max - 0.5 * step:
            continue
        last = f.t_s
        yield f


def check_config(cfg: CaptureConfig) -> None:
    """InputError for options that contradict each other (their ranges are checked by the CLI)."""
    if cfg.start_s is not None and cfg.end_s is not None and cfg.end_s <= cfg.start_s:
        raise InputError(f"--end ({cfg.end_s:g} s) must lie after --start ({cfg.start_s:g} s)")
    if (cfg.width is None) != (cfg.height is None):
        raise InputError("--width and --height go together")


def bring_events(src: Path, folder: Path, mode: EventFile, width: int, height: int) -> tuple[str, str]:
    """Put the event file ``src`` into ``folder`` as ``events.<ext>``; returns (its name, how). Links
    keep the source's suffix (it must be one a reader knows); conversions write ``events.h5`` /
    ``events.raw`` through the event writers."""
    from asyncevgs.events.open import EVENT_SUFFIXES

    if mode in ("h5", "evt3"):
        from asyncevgs.events.writers import convert_events

        name = "events.h5" if mode == "h5" else "events.raw"
        convert_events(src, folder / name, mode, width, height)
        return name, f"converted to {mode}"
    suffix = src.suffix.lower()
    if suffix not in EVENT_SUFFIXES:
        raise InputError(
            f"the suffix {src.suffix!r} is not one a scene's event file may have "
            f"({', '.join(EVENT_SUFFIXES)}); convert it with --event-file h5",
            src,
        )
    dst = folder / f"events{suffix}"
    target = src.resolve()
    if mode == "symlink":
        os.symlink(target, dst)
        return dst.name, f"symlink to {target}"
    try:
        os.link(target, dst)
    except OSError as e:
        raise InputError(f"cannot hard-link it into {folder.parent} ({e.strerror}); use --event-file symlink", src) from None
    return dst.name, f"hard link of {target}"


def capture(
    video: str | Path, events: str | Path, out: str | Path, cfg: CaptureConfig | None = None, progress: bool = False
) -> dict[str, Any]:
    """Build the scene folder ``out`` (layout above) from ``video`` and ``events``; returns scene.json's
    content. Every input is checked (event sensor size, video rotation and timestamps) before ``out`` is
    touched; a failure part-way leaves no folder (and an earlier one untouched)."""
    from tqdm import tqdm

    from asyncevgs.events.open import open_events
    from asyncevgs.events.size import HOW_TO_STATE, resolve_sensor_size
    from asyncevgs.scene import check_scene

    cfg = cfg or CaptureConfig()
    check_config(cfg)
    video, events, out = Path(video), Path(events), Path(out).resolve()
    if not events.is_file():
        raise InputError("event file does not exist", events)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not cfg.overwrite:
        raise InputError("exists (use --overwrite to replace it)", out)
    size = resolve_sensor_size(events, None, cfg.width, cfg.height, required=False)
    if size is None:
        raise InputError(f"unknown event sensor size: the file does not state it; {HOW_TO_STATE.split(' or ')[0]}", events)
    with open_events(events, size.width, size.height) as r:
        event_format = r.format
    info, frames = decode_frames(video, fps=cfg.fps)
    K, K_source, estimated = intrinsics(info)
    kept: list[dict[str, Any]] = []
    with staged_folder(out) as tmp:
        bar = tqdm(desc="capture frames", unit="frame", disable=not progress, dynamic_ncols=True)
        for f in select_frames(frames, cfg.fps_max, cfg.start_s, cfg.end_s):
            rel = f"rgb/{len(kept):06d}.png"
            write_image(tmp / rel, f.rgb())
            entry: dict[str, Any] = {"file": rel, "t_s": f.t_s, "video_frame": f.index}
            if cfg.exposure_s is not None:
                entry["exposure_s"] = cfg.exposure_s
            kept.append(entry)
            bar.update()
        bar.close()
        if not kept:
            raise InputError("no frame of the video lies between --start and --end", video)
        name, how = bring_events(events, tmp, cfg.event_file, size.width, size.height)
        meta = scene_json(info, kept, K, K_source, estimated, cfg, name, how, event_format, size)
        write_json(tmp / "scene.json", meta)
        rep = check_scene(tmp, scan_events=False)
        if not rep.ok:
            raise InputError("the scene folder written is not valid: " + "; ".join(rep.problems), out)
    return meta


def scene_json(
    info,
    kept: list[dict[str, Any]],
    K: np.ndarray,
    K_source: str,
    estimated: bool,
    cfg: CaptureConfig,
    event_name: str,
    how: str,
    event_format: str,
    size,
) -> dict[str, Any]:
    """scene.json's object for a capture (layout in the module docstring and ``asyncevgs.scene``)."""
    t = np.array([k["t_s"] for k in kept])
    fps = round(float(1.0 / np.median(np.diff(t))), 6) if len(t) > 1 else None
    rgb: dict[str, Any] = {
        "width": info.width,
        "height": info.height,
        "fps": fps,
        "clock": "video presentation time, seconds",
        "t_s_at": "exposure_start",
        ("K_estimate" if estimated else "K"): K.tolist(),
        "K_source": K_source,
        "frames": kept,
        "video": describe(info),
        "selection": {"start_s": cfg.start_s, "end_s": cfg.end_s, "fps_max": cfg.fps_max},
    }
    if cfg.exposure_s is not None:
        rgb["exposure_source"] = "--exposure-s"
    return {
        "format_version": SCENE_FORMAT_VERSION,
        "generator": "asyncevgs capture",
        "rgb_camera": rgb,
        "event_camera": {
            "width": size.width,
            "height": size.height,
            "size_source": size.source,
            "contrast_threshold": None,
            "file": event_name,
            "source": how,
            "format": event_format,
            "clock": "own, microseconds",
        },
        "notes": "real capture; the two cameras share no clock (the pose stage fits the map)",
    }
