"""``asyncevgs poses``: cameras for every RGB and event frame, and initial points."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro

from asyncevgs.errors import InputError


@dataclass
class Poses:
    """Estimate (or, for simulated scenes, read) the camera of every frame and initial points.

    Writes a poses folder: cameras.json, event_frames/, points.ply, report.json. Backend ``gt`` takes
    the simulated scene's ground truth (the only stage that reads gt/); --frames is optional for it.
    """

    scene: tyro.conf.Positional[Path]
    """The scene folder."""
    out: Path
    """The poses folder to write (refused if it exists and is not empty, unless --overwrite)."""
    backend: Literal["gt"] = "gt"
    """Where poses come from. gt: the scene's gt/cameras.json (simulated scenes). The estimated
    backends (rig, colmap, vggt) are not built yet."""
    frames: Path | None = None
    """An 'e2v run' output folder: its frames become event views (copied into OUT/event_frames/)."""
    seed: int = 0
    """Seed of the points' sampling fallback and of feature matching."""
    overwrite: bool = False
    """Replace an existing poses folder."""

    def run(self) -> int:
        if self.backend != "gt":
            raise InputError(f"backend {self.backend!r} is not available yet")
        from asyncevgs.poses.gt import gt_poses

        rep = gt_poses(self.scene, self.out, self.frames, seed=self.seed, overwrite=self.overwrite)
        pts = rep["points"]
        print(f"wrote {self.out}: {rep['rgb_frames']} RGB + {rep['event_frames']} event views, "
              f"{pts.get('n_points', '?')} points ({pts.get('method', '?')}), {rep['seconds']:.1f} s")
        return 0


COMMAND = Poses
