"""``asyncevgs eval``: PSNR / SSIM / LPIPS of a run on a scene's sharp test views."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro


@dataclass
class Eval:
    """Score a trained run on the scene's rgb_test/ views; writes RUN/metrics.json and RUN/eval/.

    The run's training cameras are aligned to ground truth by a similarity, each test pose is mapped
    through it and refined with the splats frozen (the same steps for every method); both the
    numbers before (psnr_aligned) and after (psnr) refinement are reported.
    """

    run_dir: tyro.conf.Positional[Path]
    """The run folder ('asyncevgs train --out')."""
    scene: Path
    """The scene folder with rgb_test/ and gt/cameras.json."""
    refine_steps: int | None = None
    """Test-pose refinement steps per view (0: none; default: the protocol's 100, the same for every method)."""
    threads: int = 2
    """torch CPU threads."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to render: cuda (gsplat) when a GPU is present, else cpu; or force one."""
    seed: int = 0
    """Unused (evaluation draws nothing at random); kept for the uniform interface."""
    no_progress: bool = False
    """No progress bar."""

    def run(self) -> int:
        from asyncevgs.evaluate.run import EvalConfig, evaluate_run

        cfg = EvalConfig(threads=self.threads, seed=self.seed, device=self.device)
        if self.refine_steps is not None:
            cfg.refine_steps = self.refine_steps
        m = evaluate_run(self.run_dir, self.scene, cfg, progress=not self.no_progress)
        lp = "n/a" if m["lpips"] is None else f"{m['lpips']:.4f}"
        print(
            f"{m['method']}: PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.4f}, LPIPS {lp} on {len(m['views'])} test views "
            f"(before pose refinement: {m['psnr_aligned']:.2f} dB / {m['ssim_aligned']:.4f}); wrote {self.run_dir / 'metrics.json'}"
        )
        if m["lpips"] is None:
            print(f"  LPIPS: {m['lpips_reason']}")
        return 0


COMMAND = Eval
