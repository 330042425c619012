"""``asyncevgs export``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from asyncevgs.export.formats import Cameras, Format


@dataclass
class Export:
    """Write a trained run in a standard format.

    ply: the INRIA 3DGS PLY (normals, SH padded to degree 3: what the reference viewer and every other
    splat viewer load). colmap: a text model (cameras.txt, images.txt, points3D.txt) of the run's
    cameras into the folder OUT, the splat centres as points. nerfstudio: transforms.json (OUT, or
    OUT/transforms.json when OUT is a folder) with OpenGL camera-to-world matrices and image paths
    relative to it. mp4: a fly-through along a smoothed path through the RGB training cameras.
    """

    run_dir: tyro.conf.Positional[Path]
    """The run folder (asyncevgs train --out)."""
    format: Format
    """ply | colmap | nerfstudio | mp4."""
    out: Path
    """Output file (ply, mp4, nerfstudio .json) or folder (colmap, nerfstudio)."""
    cameras: Cameras = "all"
    """colmap / nerfstudio: all cameras, or only the rgb or event ones."""
    scene: Path | None = None
    """The scene folder, where the run's poses folder does not record it (nerfstudio's image paths)."""
    num_frames: int = 120
    """mp4: frames of the fly-through."""
    fps: float = 30.0
    """mp4: frames per second."""
    width: int | None = None
    """mp4: video width in pixels (default: the run's training width; the height keeps the aspect)."""
    smooth: float = 2.0
    """mp4: Gaussian smoothing of the camera path, in cameras (0: through every camera)."""
    overwrite: bool = False
    """Replace an existing output."""

    def run(self) -> int:
        from asyncevgs.export.formats import ExportConfig, export_run

        cfg = ExportConfig(
            cameras=self.cameras,
            scene=self.scene,
            num_frames=self.num_frames,
            fps=self.fps,
            width=self.width,
            smooth=self.smooth,
            overwrite=self.overwrite,
        )
        res = export_run(self.run_dir, self.format, self.out, cfg)
        print(f"wrote {self.format}: " + ", ".join(f"{k} {v}" for k, v in res.items()))
        return 0


COMMAND = Export
