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
    """Train a 3DGS scene from a poses folder; writes a run folder.

    Methods (same trainer, poses and initial points):
      3dgs      vanilla 3DGS: L1 + D-SSIM on the blurred RGB frames
      bags      BAGS (Peng et al. 2024), an RGB-only baseline: a per-view CNN, the Blur Proposal Network, blurs
                the sharp render with a per-pixel kernel and mask before L1 + D-SSIM; trained coarse to fine
                (1/4, 1/2, then full size, larger kernels each time); dropped at test time
      deblurgs  Deblurring-3DGS, the paper's Stage 1: a deblur MLP renders 5 sub-frames averaged
                into each blurred frame (L_blur)
      lsenerf   the paper's LSENeRF*: deblurgs + L_evs on the event views (no pose refinement)
      ours      AsyncEvGS: Stage 1 (deblurgs, frozen as the colour reference G_ref), then a fresh 3DGS
                on RGB + event views with L_blur, L_struct, L_evs, L_reg-r, L_reg-e and every view's
                pose refined; ours-no-pose-opt / -no-reg-r / -no-struct / -no-reg-e are its ablations.

    The event methods need event views in the poses folder ('asyncevgs poses --frames E2V_DIR') and
    read the scene's event file for the event counts (cached in RUN/cache/).
    Presets: cpu (up to 320 px wide, at most 20k Gaussians; 3dgs / bags / deblurgs 1500 steps, 3dgs and
    deblurgs about 40 s / 2.5 min on a 320x180, 30-frame scene on 2 cores (AVX-512); lsenerf / ours: see README) and paper (Stage 1 10k,
    Stage 2 30k steps, full resolution, CUDA). Kill-safe: checkpoints every 250 steps (cpu) and on
    Ctrl-C / SIGTERM; --resume goes on.
    """

    scene: tyro.conf.Positional[Path]
    """The scene folder (its rgb/ frames are read; gt/ and rgb_test/ never are)."""
    poses: Path
    """A poses folder written by 'asyncevgs poses'."""
    out: Path
    """The run folder to write."""
    method: Literal[
        "3dgs", "bags", "deblurgs", "lsenerf", "ours", "ours-no-pose-opt", "ours-no-reg-r", "ours-no-struct", "ours-no-reg-e"
    ] = "3dgs"
    """The method (see above)."""
    preset: Literal["cpu", "demo", "paper"] = "cpu"
    """Schedule, resolution and Gaussian cap: cpu (2 cores, up to 320 px wide), demo (cpu at 160 px, shorter
    schedules: the demo's) or paper (the paper's schedules at full resolution, needs --device cuda)."""
    seed: int = 0
    """Seed of every random choice (initial quaternions, view order, densification)."""
    resume: bool = False
    """Continue the run in --out from its last checkpoint (same options required)."""
    overwrite: bool = False
    """Replace an existing run folder."""
    max_steps: int | None = None
    """Stop after this many steps of the preset's schedule (the schedule is not rescaled); for ours the cap
    is on Stage 1 + Stage 2, split in their schedules' proportion."""
    stage1: Path | None = None
    """ours: reuse this run folder's stage1.ckpt (a deblurgs or ours run) as G_ref instead of training Stage 1."""
    no_pose_opt: bool = False
    """ours: do not refine the views' poses (the ablation ours-no-pose-opt)."""
    no_reg_r: bool = False
    """ours: drop L_reg-r (ours-no-reg-r)."""
    no_struct: bool = False
    """ours: drop L_struct (ours-no-struct)."""
    no_reg_e: bool = False
    """ours: drop L_reg-e (ours-no-reg-e)."""
    contrast: float | None = None
    """lsenerf / ours: the contrast threshold c of L_evs (default: scene.json's event_camera.contrast_threshold,
    0.2 when unknown)."""
    learn_contrast: bool = False
    """lsenerf / ours: learn c (starting from the value above)."""
    evs_gamma: float | None = None
    """lsenerf / ours: L_evs takes the log of render ** gamma (event pixels see linear light, the renders are fit
    to display-encoded frames). Default 2.2, a phone's sRGB-like curve; 1 is the paper's formula."""
    evs_eps: float | None = None
    """lsenerf / ours: the offset of L_evs's log(I + eps) (default 1e-6)."""
    reg_e_blur_sigma: float | None = None
    """ours: blur L_reg-e's render and G_ref's render by a Gaussian of this sigma (training pixels) first, so that
    the term holds the colours and not G_ref's fine structure (default 0: as they are, the paper's)."""
    densify_from_events: bool = False
    """lsenerf / ours: the event renders' gradients also drive densification, each as a camera of its own
    (default: the RGB views' only; with them, the event renders' small gradients dilute gsplat's per-camera average
    and lsenerf grew a third fewer Gaussians)."""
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
        from asyncevgs.train.config import is_event_method, preset

        cfg = preset(self.preset, self.method)
        s2 = cfg.stage2
        flags = {
            "no_pose_opt": self.no_pose_opt,
            "no_reg_r": self.no_reg_r,
            "no_struct": self.no_struct,
            "no_reg_e": self.no_reg_e,
        }
        used = [k for k, v in flags.items() if v]
        if used and not self.method.startswith("ours"):
            raise InputError(f"--{used[0].replace('_', '-')} is an ablation of ours, not of {self.method}")
        # Stage 2 fields given on the command line (None: the preset's)
        given = {
            k: getattr(self, k) for k in ("contrast", "evs_gamma", "evs_eps", "reg_e_blur_sigma") if getattr(self, k) is not None
        }
        event_opts = [k for k in given if k != "reg_e_blur_sigma"]
        event_opts += [k for k in ("learn_contrast", "densify_from_events") if getattr(self, k)]
        if event_opts and not is_event_method(self.method):
            raise InputError(f"--{event_opts[0].replace('_', '-')} needs an event method (lsenerf, ours), not {self.method}")
        zero = {k: 0.0 for k, on in (("reg_r", self.no_reg_r), ("struct", self.no_struct), ("reg_e", self.no_reg_e)) if on}
        weights = dataclasses.replace(s2.weights, **zero)
        if "reg_e_blur_sigma" in given and (not self.method.startswith("ours") or weights.reg_e == 0):
            raise InputError(
                f"--reg-e-blur-sigma is an option of L_reg-e in ours, which {self.method}{' --no-reg-e' if self.no_reg_e else ''} does not use"
            )
        s2 = dataclasses.replace(
            s2,
            **given,
            weights=weights,
            pose_opt=s2.pose_opt and not self.no_pose_opt,
            learn_contrast=self.learn_contrast,
            densify_from_events=self.densify_from_events or s2.densify_from_events,
        )
        cfg = dataclasses.replace(
            cfg, seed=self.seed, threads=self.threads, stage2=s2, deblur=dataclasses.replace(cfg.deblur, motion=self.motion)
        )
        if self.device is not None:
            cfg = dataclasses.replace(cfg, device=self.device)
        return cfg

    def run(self) -> int:
        from asyncevgs.train.run import train_run

        s = train_run(
            self.scene,
            self.poses,
            self.out,
            self.config(),
            resume=self.resume,
            overwrite=self.overwrite,
            stop_at=self.max_steps,
            progress=not self.no_progress,
            stage1=self.stage1,
        )
        state = "done" if s["complete"] else f"stopped at step {s['steps']} of {s['max_steps']}"
        print(
            f"{self.method}: {state}, {s['num_gaussians']:,} Gaussians, {s['train_seconds']:.1f} s "
            f"({s['ms_per_step']:.1f} ms/step), skipped {s['skipped_steps']} steps; wrote {self.out}"
        )
        return 0


COMMAND = Train
