"""``asyncevgs train``: Gaussian splats from a scene folder and a poses folder."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro

from asyncevgs.errors import InputError


@dataclass
class Train:
    """Train a 3DGS scene on the RGB views of a poses folder; writes a run folder.

    Methods: 3dgs (vanilla: L1 + D-SSIM on the blurred frames) and deblurgs (Deblurring-3DGS, the
    paper's Stage 1: a deblur MLP renders 5 sub-frames averaged into each blurred frame). Presets:
    cpu (1500 steps, up to 320 px wide, at most 20k Gaussians; a 320x180, 30-frame scene takes about
    2.5 min with 3dgs and 8.5 min with deblurgs on 2 cores) and paper (10k steps, full resolution,
    CUDA). Kill-safe: checkpoints every 250 steps (cpu) and on Ctrl-C / SIGTERM; --resume goes on.
    """

    scene: tyro.conf.Positional[Path]
    """The scene folder (its rgb/ frames are read; gt/ and rgb_test/ never are)."""
    poses: Path
    """A poses folder written by 'asyncevgs poses'."""
    out: Path
    """The run folder to write."""
    method: Literal["3dgs", "deblurgs"] = "3dgs"
    """3dgs or deblurgs (Stage 1 of the paper; also the Deblurring-3DGS baseline)."""
    preset: Literal["cpu", "paper"] = "cpu"
    """Schedule, resolution and Gaussian cap (cpu) or the paper's Stage 1 (paper, needs --device cuda)."""
    seed: int = 0
    """Seed of every random choice (initial quaternions, view order, densification)."""
    resume: bool = False
    """Continue the run in --out from its last checkpoint (same options required)."""
    overwrite: bool = False
    """Replace an existing run folder."""
    max_steps: int | None = None
    """Stop after this many steps of the preset's schedule (the schedule is not rescaled)."""
    device: Literal["cpu", "cuda"] | None = None
    """Override the preset's device."""
    motion: Literal["synthetic", "real"] = "real"
    """deblurgs: the deblur MLP's lambda_s / lambda_p (Deblurring-3DGS's presets): real (0.01 / 0.01, handheld
    motion, also right for the simulator's scenes) or synthetic (0.005 / 0.001, its Blender scenes)."""
    threads: int = 2
    """torch CPU threads."""
    no_progress: bool = False
    """No progress bar."""

    def config(self):
        from asyncevgs.train.config import preset

        cfg = preset(self.preset, self.method)
        cfg = dataclasses.replace(cfg, seed=self.seed, threads=self.threads,
                                  deblur=dataclasses.replace(cfg.deblur, motion=self.motion))
        if self.device is not None:
            cfg = dataclasses.replace(cfg, device=self.device)
        return cfg

    def run(self) -> int:
        from asyncevgs.train.run import train_run

        if self.max_steps is not None and self.max_steps <= 0:
            raise InputError(f"--max-steps must be positive, got {self.max_steps}")
        if self.threads <= 0:
            raise InputError(f"--threads must be positive, got {self.threads}")
        s = train_run(self.scene, self.poses, self.out, self.config(), resume=self.resume, overwrite=self.overwrite,
                      stop_at=self.max_steps, progress=not self.no_progress)
        state = "done" if s["complete"] else f"stopped at step {s['steps']} of {s['max_steps']}"
        print(f"{self.method}: {state}, {s['num_gaussians']:,} Gaussians, {s['train_seconds']:.1f} s "
              f"({s['ms_per_step']:.1f} ms/step), skipped {s['skipped_steps']} steps; wrote {self.out}")
        return 0


COMMAND = Train
