"""``asyncevgs capture``."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from asyncevgs.capture.folder import EventFile


@dataclass
class Capture:
    """Build a scene folder from a phone video (.mov / .mp4 / .mkv) and an event file.

    Writes SCENE/rgb/NNNNNN.png (the kept frames), SCENE/events.<ext> (a link to the event file, or a
    conversion with --event-file h5|evt3) and SCENE/scene.json: every frame's presentation time in the
    RGB clock (rgb_camera.frames[].t_s), the intrinsics from the video's metadata where it has a focal
    length (else an estimate, K_estimate, that the pose stage replaces), the event sensor's size. Rotated
    videos, variable frame rates without timestamps and event files of unknown size are refused.
    """

    video: tyro.conf.Positional[Path]
    """The RGB video (any container and codec FFmpeg decodes)."""
    events: tyro.conf.Positional[Path]
    """The event file (.raw EVT 2/2.1/3, .dat, .h5, .txt/.zip, .npz, .aedat4)."""
    out: Path
    """The scene folder to write."""
    fps_max: float | None = None
    """Keep frames at least 1/F seconds apart (to the nearest frame); default: every frame."""
    start: float | None = None
    """First second to keep, counted from the video's first frame."""
    end: float | None = None
    """Keep frames before this second (from the first frame)."""
    fps: float | None = None
    """The frame rate of a video whose frames carry no timestamps (constant-rate only)."""
    exposure_s: float | None = None
    """The RGB exposure time in seconds, where known (videos do not record it)."""
    event_file: EventFile = "symlink"
    """How the event file enters the scene: symlink, hardlink, or converted (h5, evt3)."""
    width: int | None = None
    """Event sensor width, where the event file does not state it (must agree where it does)."""
    height: int | None = None
    """Event sensor height (with --width)."""
    overwrite: bool = False
    """Replace SCENE if it exists."""

    def run(self) -> int:
        from asyncevgs.capture.folder import CaptureConfig, capture

        cfg = CaptureConfig(
            fps_max=self.fps_max,
            start_s=self.start,
            end_s=self.end,
            fps=self.fps,
            exposure_s=self.exposure_s,
            event_file=self.event_file,
            width=self.width,
            height=self.height,
            overwrite=self.overwrite,
        )
        meta = capture(self.video, self.events, self.out, cfg, progress=sys.stderr.isatty())
        rc, ec = meta["rgb_camera"], meta["event_camera"]
        t = [f["t_s"] for f in rc["frames"]]
        print(
            f"wrote {self.out}: {len(t)} frames {rc['width']}x{rc['height']} ({t[0]:.3f}..{t[-1]:.3f} s), "
            f"K {'estimated' if 'K_estimate' in rc else 'from metadata'}; {ec['file']} ({ec['source']}), "
            f"{ec['width']}x{ec['height']} ({ec['size_source']})"
        )
        return 0


COMMAND = Capture
