"""``asyncevgs demo``: run every stage that exists, on the embedded default synthetic scene.

Stages (data flows one way): simulate a capture -> validate the scene folder -> events to frames ->
poses (ground truth; the estimated backends are not built yet) -> train 3dgs (cpu preset) -> evaluate
on the sharp test views. Stages not built yet are named as such, not faked.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from asyncevgs.errors import InputError

NOT_YET = ("poses estimated from the capture (rig / colmap / vggt)", "Stage 2 (event-supervised training, 'ours')")


@dataclass
class Demo:
    """Run the pipeline that exists so far on the default synthetic scene and report each stage.

    Writes under --out: scene/ (simulated capture with ground truth), e2v/ (event frames),
    poses/ (GT poses + points), train_3dgs/ (a run folder with metrics.json), demo.json (what ran,
    timings, key numbers).
    """

    out: Path = Path("outputs/demo")
    """Output folder (replaced stage by stage)."""
    preset: str = "room"
    """Synthetic scene preset (see 'asyncevgs simulate --list'); 'tiny' runs in seconds."""
    seed: int = 0
    """Seed of the simulated scene (same seed, same result)."""
    max_steps: int | None = None
    """Stop training after this many steps of the cpu preset's 1500 (a quicker, weaker demo)."""
    quiet: bool = False
    """No progress bars."""

    def run(self) -> int:
        if self.max_steps is not None and self.max_steps <= 0:
            raise InputError(f"--max-steps must be positive, got {self.max_steps}")
        summary = run_demo(self.out, self.preset, self.seed, progress=not self.quiet, max_steps=self.max_steps)
        print(f"\ndemo summary written to {self.out / 'demo.json'}")
        for s in summary["stages"]:
            took = f" ({s['seconds']:.0f} s)" if "seconds" in s else ""
            print(f"  [{s['status']:>7}] {s['stage']}{took}: {s.get('result', '')}")
        return 0


def run_demo(out: Path, preset: str = "room", seed: int = 0, progress: bool = True, max_steps: int | None = None) -> dict:
    """Run the available stages into ``out``; returns the summary also written to demo.json."""
    from asyncevgs.fileio import write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stages: list[dict] = []

    def stage(name: str, fn) -> object:
        t0 = time.perf_counter()
        print(f"== {name}", flush=True)
        result = fn()
        stages.append({"stage": name, "status": "ran", "seconds": round(time.perf_counter() - t0, 2), "result": result})
        return result

    from asyncevgs.synth.simulate import SimConfig, simulate

    cfg = SimConfig.tiny(seed=seed) if preset == "tiny" else SimConfig(preset=preset, seed=seed)
    scene = out / "scene"
    def sim_stage() -> str:
        r = simulate(cfg, scene, overwrite=True, progress=progress)
        st = r["stats"]
        return (f"{scene}: {st['rgb_frames']} blurred RGB frames (mean blur {st['blur_px_mean']:.1f} px), "
                f"{r['events']:,} events, {st['gt_event_frames']} GT event frames")

    stage("simulate", sim_stage)

    from asyncevgs.scene import check_scene

    def check() -> str:
        rep = check_scene(scene)
        if not rep.ok:
            raise InputError("simulated scene fails validation: " + "; ".join(rep.problems), scene)
        s = rep.summary  # what check_scene found, by field (a valid scene has rgb/ and a scanned event file)
        ev, gt = s["events"], s.get("gt_cameras")
        parts = [f"{s['rgb']['frames']} RGB + {s.get('rgb_test', {}).get('frames', 0)} sharp test frames",
                 f"{Path(ev['path']).name} with {ev['count']:,} events ({ev['width']}x{ev['height']})"]
        parts += [f"gt/cameras.json with {gt['rgb']} RGB + {gt['event']} event cameras"] if gt else []
        return "valid: " + ", ".join(parts)

    stage("scene check", check)

    from asyncevgs.e2v.run import E2VRunConfig, run_e2v

    def e2v_stage() -> str:
        r = run_e2v(scene, out / "e2v", E2VRunConfig(progress=progress))
        return f"{out / 'e2v'}: {r['num_frames']} frames from {r['windows']} windows, {r['frames_per_second']:.1f} windows/s"

    stage("events to frames (learned E2V)", e2v_stage)

    from asyncevgs.poses.gt import gt_poses

    def poses_stage() -> str:
        r = gt_poses(scene, out / "poses", out / "e2v", seed=seed, overwrite=True)
        return (f"{out / 'poses'}: {r['rgb_frames']} RGB + {r['event_frames']} event views (ground truth), "
                f"{r['points']['n_points']:,} initial points ({r['points']['method']})")

    stage("poses (gt backend)", poses_stage)

    import dataclasses

    from asyncevgs.train.config import preset as train_preset
    from asyncevgs.train.run import train_run

    run = out / "train_3dgs"

    def train_stage() -> str:
        cfg = dataclasses.replace(train_preset("cpu", "3dgs"), seed=seed)
        r = train_run(scene, out / "poses", run, cfg, overwrite=True, stop_at=max_steps, progress=progress)
        return f"{run}: {r['steps']} steps, {r['num_gaussians']:,} Gaussians, {r['ms_per_step']:.0f} ms/step"

    stage("train 3dgs (cpu preset)", train_stage)

    from asyncevgs.evaluate.run import evaluate_run

    def eval_stage() -> str:
        m = evaluate_run(run, scene, progress=progress)
        return (f"PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.4f} on {len(m['views'])} sharp test views "
                f"(before test-pose refinement {m['psnr_aligned']:.2f} dB); {run / 'metrics.json'}")

    stage("evaluate (novel views)", eval_stage)
    for name in NOT_YET:
        stages.append({"stage": name, "status": "not yet", "result": "not implemented in this build"})
    summary = {"preset": preset, "seed": seed, "stages": stages}
    write_json(out / "demo.json", summary)
    return summary


COMMAND = Demo
