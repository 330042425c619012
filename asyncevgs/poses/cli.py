"""``asyncevgs poses``: cameras for every RGB and event frame, and initial points."""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro

from asyncevgs.errors import InputError
from asyncevgs.poses.estimate import EstimateConfig


@dataclass
class Poses:
    """Estimate (or, for simulated scenes, read) the camera of every frame, and initial points.

    Writes a poses folder: cameras.json (every RGB frame with its scene 'file', every event frame
    with 't_us' and its PNG copied to event_frames/), points.ply, report.json and, for rig,
    rig.json (event_from_rgb and the clock map t_event_us = a * t_rgb_us + b). Nothing is written
    when a backend fails. Backends: rig (CPU default: SfM on the event frames, RGB frames placed by
    a fitted rigid mount and clock map), colmap (the joint set, the paper's foil: leaves out the
    frames it cannot register), vggt (the official package and a local checkpoint), gt (a
    simulated scene's ground truth, the only stage that reads gt/), auto (rig, else colmap).
    On 2 cores a 30 + 60 frame, 320x180 scene takes about 35 s with rig.
    """

    scene: tyro.conf.Positional[Path]
    """The scene folder."""
    out: Path
    """The poses folder to write (refused if it exists and is not empty, unless --overwrite)."""
    frames: Path | None = None
    """An 'e2v run' output folder (frames.json with t_us): its frames become event views. Required
    except for --backend gt. 'e2v run --num-frames N' gives more event frames than RGB frames (2x
    is a good start)."""
    backend: Literal["auto", "rig", "colmap", "vggt", "gt"] = "auto"
    """auto: rig, falling back to colmap (report.json says which ran)."""
    seed: int = 0
    """Seed of COLMAP's RANSAC and of the points' sampling fallback (rig, colmap, gt); unused by vggt
    (its inference draws nothing at random)."""
    overwrite: bool = False
    """Replace an existing poses folder (only once the new one is complete)."""
    vggt_checkpoint: Path | None = None
    """vggt: the checkpoint model.pt (or a folder holding it); default $ASYNCEVGS_VGGT_CHECKPOINT."""
    device: str = "cpu"
    """vggt: torch device (cpu or cuda)."""
    estimate: EstimateConfig = field(default_factory=EstimateConfig)
    """rig / colmap options."""

    def run(self) -> int:
        if self.backend != "gt" and self.frames is None:
            raise InputError(f"--frames E2V_DIR is required for --backend {self.backend} (write one with 'asyncevgs e2v run')")
        if not logging.getLogger().handlers:
            logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s", stream=sys.stderr)
        if self.backend == "gt":
            from asyncevgs.poses.gt import gt_poses

            rep = gt_poses(self.scene, self.out, self.frames, seed=self.seed, overwrite=self.overwrite)
        elif self.backend == "vggt":
            from asyncevgs.poses.estimate import vggt_poses

            rep = vggt_poses(self.scene, self.frames, self.out, self.vggt_checkpoint, self.device, self.seed, self.overwrite)
        else:
            from asyncevgs.poses.estimate import estimate_poses

            rep = estimate_poses(self.scene, self.frames, self.out, self.backend, self.seed, self.overwrite, self.estimate)
        reg, pts = rep["registered"], rep["points"]
        extra = ""
        if rep.get("rig"):
            r = rep["rig"]
            extra = (
                f"; rig: {r['n_inliers']}/{r['n_frames']} RGB frames fit, residual {r['residual_rotation_deg_median']:.2f} deg"
                f" / {r['residual_centre_pct_median']:.2f} % of the trajectory"
            )
        print(
            f"wrote {self.out} ({rep['backend']}): RGB {reg['rgb'][0]}/{reg['rgb'][1]}, event {reg['event'][0]}/{reg['event'][1]}, "
            f"{pts.get('n_points', '?')} points ({pts.get('method', '?')}), {rep['seconds']:.1f} s{extra}"
        )
        return 0


COMMAND = Poses
