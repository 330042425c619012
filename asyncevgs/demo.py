"""``asyncevgs demo``: run every stage that exists, on the embedded default synthetic scene.

Stages (data flows one way): simulate a capture -> validate the scene folder -> events to frames.
Stages not built yet (poses, Gaussian training, evaluation) are named as such, not faked.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from asyncevgs.errors import InputError

NOT_YET = ("joint poses (VGGT-style)", "Stage 1/2 Gaussian training", "novel-view evaluation")


@dataclass
class Demo:
    """Run the pipeline that exists so far on the default synthetic scene and report each stage.

    Writes under --out: scene/ (simulated capture with ground truth), e2v/ (event frames),
    demo.json (what ran, timings, key numbers).
    """

    out: Path = Path("outputs/demo")
    """Output folder (replaced stage by stage)."""
    preset: str = "room"
    """Synthetic scene preset (see 'asyncevgs simulate --list'); 'tiny' runs in seconds."""
    seed: int = 0
    """Seed of the simulated scene (same seed, same result)."""
    quiet: bool = False
    """No progress bars."""

    def run(self) -> int:
        summary = run_demo(self.out, self.preset, self.seed, progress=not self.quiet)
        print(f"\ndemo summary written to {self.out / 'demo.json'}")
        for s in summary["stages"]:
            took = f" ({s['seconds']:.0f} s)" if "seconds" in s else ""
            print(f"  [{s['status']:>7}] {s['stage']}{took}: {s.get('result', '')}")
        return 0


def run_demo(out: Path, preset: str = "room", seed: int = 0, progress: bool = True) -> dict:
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
        return f"valid ({len(rep.listing)} parts: scene.json, rgb/, rgb_test/, events, gt/cameras.json)"

    stage("scene check", check)

    from asyncevgs.e2v.run import E2VRunConfig, run_e2v

    def e2v_stage() -> str:
        r = run_e2v(scene, out / "e2v", E2VRunConfig(progress=progress))
        return f"{out / 'e2v'}: {r['num_frames']} frames from {r['windows']} windows, {r['frames_per_second']:.1f} windows/s"

    stage("events to frames (learned E2V)", e2v_stage)
    for name in NOT_YET:
        stages.append({"stage": name, "status": "not yet", "result": "not implemented in this build"})
    summary = {"preset": preset, "seed": seed, "stages": stages}
    write_json(out / "demo.json", summary)
    return summary


COMMAND = Demo
