"""The E2V stage's wall time end to end (``e2v run`` as the pipeline calls it), per precision.

    .venv/bin/python bench/e2v_stage.py                      # demo + large scene, fp32 and bf16 (where native)
    .venv/bin/python bench/e2v_stage.py --scenes demo --every-window

Scenes (simulated once, cached under bench/results/scenes/):

- ``demo``: the demo's scene (room, realistic noise, seed 0, 320x180, 2 s; ~21 M events): the general
  network;
- ``large``: shelf, clean events at half the threshold (C = 0.1; seed 7000, 320x180, 2 s; ~80 M
  events): the noise gate picks the clean network, which runs as a 4-way mirror ensemble with the
  filter fused in, the stage's costliest path. It stands in for issue 20's held-out 68 M-event scene,
  which is not in the repository.

Each run is ``run_e2v`` with the defaults of ``e2v run`` and ``--num-frames`` 2x the RGB frames (as
``asyncevgs run`` and the demo call it): reading, the noise gate, the scan, the network, fusion,
preprocessing and PNG writing. The frames' quality is what ``bench/e2v.py`` scores (held-out 3D set,
same code path, per precision: the model card); here the fp32 and bf16 frames of one scene are
compared with each other (SSIM of the written PNGs). One run per row; compare rows of one run only
(the machine's speed varies by the hour). JSON: bench/results/<name>.json.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from asyncevgs.e2v.metrics import ssim  # noqa: E402
from asyncevgs.e2v.run import E2VRunConfig, run_e2v  # noqa: E402
from asyncevgs.fileio import write_json  # noqa: E402
from asyncevgs.sysinfo import cpu_isa, has_native_bf16  # noqa: E402

RESULTS = REPO / "bench" / "results"
SCENES = {  # name -> SimConfig fields
    "demo": dict(preset="room", seed=0, noise="realistic"),
    "large": dict(preset="shelf", seed=7000, noise="clean", contrast_threshold=0.1),
}


@dataclass
class Args:
    scenes: tuple[str, ...] = ("demo", "large")  # from: demo, large
    precisions: tuple[str, ...] = ("fp32", "bf16")  # bf16 is skipped where the CPU has no native bf16
    every_window: bool = False  # also the old schedule (--fine-windows None: the network sees every window; slow)
    threads: int = 2  # torch threads
    name: str = "e2v_stage"  # results file: bench/results/NAME.json


def ensure_scene(name: str) -> Path:
    from asyncevgs.synth.simulate import SimConfig, ensure_simulated

    f = SCENES[name]
    tag = f"e2v_stage_{name}"
    print(f"scene {name}: {f} (simulated once, cached)", file=sys.stderr, flush=True)
    return ensure_simulated(SimConfig(**f), RESULTS / "scenes" / tag)


def _frames(folder: Path) -> list[np.ndarray]:
    from PIL import Image

    meta = json.loads((folder / "frames.json").read_text())
    return [np.asarray(Image.open(folder / e["file"]), np.float32) / 255.0 for e in meta["frames"]]


def main(a: Args) -> int:
    unknown = set(a.scenes) - set(SCENES)
    if unknown:
        print(f"unknown scene(s) {sorted(unknown)}; choose from {sorted(SCENES)}", file=sys.stderr)
        return 2
    isa, bf16 = cpu_isa(), has_native_bf16()
    print(f"CPU vector ISA: {isa}, native bf16: {bf16}, {a.threads} torch threads")
    rows = []
    for name in a.scenes:
        scene = ensure_scene(name)
        n_rgb = len(list((scene / "rgb").glob("*.png")))
        variants = [(p, "default") for p in a.precisions if p != "bf16" or bf16]
        if a.every_window:
            variants.append(("fp32", "every-window"))
        outs = {}
        for prec, sched in variants:
            out = RESULTS / "e2v_stage" / f"{name}_{prec}_{sched}"
            cfg = E2VRunConfig(num_frames=2 * n_rgb, precision=prec, threads=a.threads, progress=False)  # type: ignore[arg-type]
            if sched == "every-window":
                cfg = dataclasses.replace(cfg, fine_windows=None)
            t = time.perf_counter()
            s = run_e2v(scene, out, cfg)
            wall = time.perf_counter() - t
            meta = json.loads((out / "frames.json").read_text())
            n_ev = sum(e["num_events"] for e in meta["frames"])
            outs[(prec, sched)] = out
            rows.append(dict(scene=name, precision=prec, schedule=sched, seconds=wall, windows=s["windows"],
                             network=s["network"], frames=s["num_frames"], events_in_frames=n_ev, isa=isa))  # fmt: skip
            print(f"{name:<6} {prec:<5} {sched:<13} {wall:7.1f} s  {s['windows']:5d} windows  network {s['network']}", flush=True)
        ref = outs.get(("fp32", "default"))
        for key, out in outs.items():
            if ref is None or out == ref:
                continue
            x, y = (torch.from_numpy(np.stack(_frames(f)))[:, None] for f in (ref, out))
            sims = ssim(x, y).numpy()
            for r in rows:
                if r["scene"] == name and (r["precision"], r["schedule"]) == key:
                    r["ssim_vs_fp32_default"] = float(np.mean(sims))
    print("\n| scene | precision | schedule | network | windows | seconds | SSIM vs fp32 default |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        sv = r.get("ssim_vs_fp32_default")
        print(f"| {r['scene']} | {r['precision']} | {r['schedule']} | {r['network']} | {r['windows']} | {r['seconds']:.1f} | "
              f"{'-' if sv is None else f'{sv:.4f}'} |")  # fmt: skip
    path = RESULTS / f"{a.name}.json"
    write_json(path, {"isa": isa, "native_bf16": bf16, "threads": a.threads, "rows": rows})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args)))
