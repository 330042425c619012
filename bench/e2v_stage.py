"""The E2V stage's wall time end to end (``e2v run`` as the pipeline calls it), per precision.

    .venv/bin/python bench/e2v_stage.py                      # demo + large scene, fp32, bf16 (where native), int8
    .venv/bin/python bench/e2v_stage.py --precisions fp32 int8 --avx2-code   # the code an AVX2-only CPU runs
    .venv/bin/python bench/e2v_stage.py --scenes demo --every-window
    .venv/bin/python bench/e2v_stage.py --scenes large --precisions fp32 --ensemble-variants   # fp32's time levers
    .venv/bin/python bench/e2v_stage.py --scenes large --precisions int8 --ensemble-variants --ensemble-precision int8 --avx2-code

Scenes (simulated once, cached under bench/results/scenes/):

- ``demo``: the demo's scene (room, realistic noise, seed 0, 320x180, 2 s; ~21 M events; the cache
  bench/train.py shares): the general network;
- ``large``: shelf, clean events at half the threshold (C = 0.1; seed 7000, 320x180, 2 s; ~80 M
  events): the noise gate picks the clean network, which runs as a 4-way mirror ensemble with the
  filter fused in, the stage's costliest path. It stands in for issue 20's held-out 68 M-event scene,
  which is not in the repository.

Each run is ``run_e2v`` with the defaults of ``e2v run`` and ``--num-frames`` 2x the RGB frames (as
``asyncevgs run`` and the demo call it): reading, the noise gate, the scan, the network, fusion,
preprocessing and PNG writing. The frames' quality is what ``bench/e2v.py`` scores (held-out 3D set,
same code path, per precision: the model card); here each variant's frames of a scene are compared
with its fp32 default frames (SSIM of the written PNGs; without an fp32 run, with the default frames of
``--ensemble-precision``). Each row is the fastest of ``--repeats`` runs;
variants run in turn, so the first does not alone pay for cold caches when repeats > 1. Compare rows
of one run only (the machine's speed varies by the hour). JSON: bench/results/<name>.json.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from asyncevgs.sysinfo import NUMBA_AVX2_FEATURES, cpu_isa, has_native_bf16  # noqa: E402

AVX2_CODE = "--avx2-code" in sys.argv
if AVX2_CODE:  # before oneDNN (torch) and numba load: they read these once
    os.environ.update(ONEDNN_MAX_CPU_ISA="AVX2", ATEN_CPU_CAPABILITY="avx2", NUMBA_CPU_NAME="haswell",
                      NUMBA_CPU_FEATURES=NUMBA_AVX2_FEATURES)  # fmt: skip

# asyncevgs before torch (imported in main): asyncevgs sets OMP_WAIT_POLICY=PASSIVE for torch's OpenMP, as in `e2v run`
from asyncevgs.e2v.metrics import ssim  # noqa: E402
from asyncevgs.e2v.run import E2VRunConfig, run_e2v  # noqa: E402
from asyncevgs.events import open_events  # noqa: E402
from asyncevgs.fileio import write_json  # noqa: E402
from asyncevgs.poses.folder import read_e2v_frames  # noqa: E402
from asyncevgs.scene import load_scene  # noqa: E402

RESULTS = REPO / "bench" / "results"
VARIANTS = {  # schedule name -> E2VRunConfig fields
    "default": {},
    "every-window": {"fine_windows": None},
    "ensemble-4": {"ensemble_windows": 4},
    "ensemble-2": {"ensemble_windows": 2},
    "no-flips": {"clean_flips": False},
}
SCENES = {  # name -> (cache folder under bench/results/scenes/, SimConfig fields)
    "demo": ("room_s0", dict(preset="room", seed=0, noise="realistic")),
    "large": ("e2v_stage_large", dict(preset="shelf", seed=7000, noise="clean", contrast_threshold=0.1)),
}


@dataclass
class Args:
    scenes: tuple[Literal["demo", "large"], ...] = ("demo", "large")
    # bf16 is skipped where the CPU has no native bf16 (and with --avx2-code); int8: FireNet's convolutions in oneDNN int8
    precisions: tuple[Literal["fp32", "bf16", "int8"], ...] = ("fp32", "bf16", "int8")
    every_window: bool = False  # also the old schedule (--fine-windows None: the network sees every window; slow)
    ensemble_variants: bool = False  # also the mirror ensemble on the last 4 / 2 fine windows and without it
    ensemble_precision: Literal["fp32", "bf16", "int8"] = "fp32"  # the precision of the --ensemble-variants runs
    repeats: int = 1  # runs per variant, in turn; each row keeps the fastest
    threads: int = 2  # torch threads
    # AVX2 code on an AVX-512 CPU: oneDNN capped at AVX2 (ONEDNN_MAX_CPU_ISA: the convolutions), torch's own kernels
    # at AVX2 (ATEN_CPU_CAPABILITY) and numba compiling for Haswell (bench/raster.py's --avx2-code): the code that
    # the CPUs without AVX-512, most users', run
    avx2_code: bool = False
    name: str = "e2v_stage"  # results file: bench/results/NAME.json


def ensure_scene(name: str) -> Path:
    """The scene folder of ``SCENES[name]``, simulated once into its cache folder."""
    from asyncevgs.synth.simulate import SimConfig, ensure_simulated

    folder, fields = SCENES[name]
    print(f"scene {name}: {fields} (simulated once, cached)", file=sys.stderr, flush=True)
    return ensure_simulated(SimConfig(**fields), RESULTS / "scenes" / folder)


def _frames(folder: Path) -> tuple[np.ndarray, list[int]]:
    """The written frames of an ``e2v run`` folder as float32 [K, H, W] in [0, 1], and their ``t_us``."""
    from PIL import Image

    root, entries = read_e2v_frames(folder)
    imgs = []
    for e in entries:
        with Image.open(root / e["file"]) as im:
            imgs.append(np.asarray(im, np.float32) / 255.0)
    return np.stack(imgs), [int(e["t_us"]) for e in entries]


def main(a: Args) -> int:
    import torch

    if a.repeats < 1:
        print("--repeats must be >= 1", file=sys.stderr)
        return 2
    isa, bf16 = cpu_isa(), has_native_bf16() and not a.avx2_code
    code = "AVX2 (oneDNN and torch capped, numba for Haswell)" if a.avx2_code else "host"
    if a.avx2_code:
        import torch

        print(f"torch CPU capability: {torch.backends.cpu.get_cpu_capability()}")
    print(f"CPU vector ISA: {isa}, native bf16: {has_native_bf16()}, code: {code}, {a.threads} torch threads")
    rows = []
    for name in a.scenes:
        scene = ensure_scene(name)
        sc = load_scene(scene)
        with open_events(sc.events) as r:
            n_events = r.count if r.count is not None else sum(len(c) for c in r.chunks())
        variants = [(p, "default") for p in a.precisions if p != "bf16" or bf16]
        if a.every_window:
            variants.append(("fp32", "every-window"))
        if a.ensemble_variants:
            variants += [(a.ensemble_precision, v) for v in ("ensemble-4", "ensemble-2", "no-flips")]
        best: dict[tuple[str, str], dict] = {}
        for _ in range(a.repeats):
            for prec, sched in variants:
                out = RESULTS / "e2v_stage" / a.name / f"{name}_{prec}_{sched}"
                cfg = E2VRunConfig(num_frames=2 * len(sc.rgb), precision=prec, threads=a.threads, progress=False)
                cfg = dataclasses.replace(cfg, **VARIANTS[sched])
                t = time.perf_counter()
                s = run_e2v(scene, out, cfg)
                wall = time.perf_counter() - t
                meta = json.loads((out / "frames.json").read_text())
                print(
                    f"{name:<6} {prec:<5} {sched:<13} {wall:7.1f} s  {s['windows']:5d} windows  network {s['network']}",
                    flush=True,
                )
                if (prec, sched) not in best or wall < best[(prec, sched)]["seconds"]:
                    best[(prec, sched)] = dict(scene=name, precision=prec, schedule=sched, seconds=wall, windows=s["windows"],
                                               events=n_events, network=s["network"], ensemble=meta["ensemble"],
                                               fusion=meta["fusion"], frames=s["num_frames"], out=str(out), isa=isa,
                                               code=code, int8=meta.get("int8"))  # fmt: skip
        # frames against fp32's default, else (no fp32 run) against the default of the variants' own precision
        ref = best.get(("fp32", "default")) or best.get((a.ensemble_precision, "default"))
        if ref is not None:
            x, tx = _frames(Path(ref["out"]))
            for r in best.values():
                if r is ref:
                    continue
                y, ty = _frames(Path(r["out"]))
                if ty != tx:
                    raise SystemExit(f"{r['out']}: frames at other times than {ref['out']}; cannot compare them")
                r["ssim_vs_ref"] = float(ssim(torch.from_numpy(x)[:, None], torch.from_numpy(y)[:, None]).mean())
                r["ssim_ref"] = f"{ref['precision']} default"
        rows += best.values()
    print("\n| scene | events | precision | schedule | network | windows | seconds | frames' SSIM vs (reference) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        sv = r.get("ssim_vs_ref")
        sv = "-" if sv is None else f"{sv:.4f} ({r['ssim_ref']})"
        print(f"| {r['scene']} | {r['events'] / 1e6:.1f} M | {r['precision']} | {r['schedule']} | {r['network']} | {r['windows']} | "
              f"{r['seconds']:.1f} | {sv} |")  # fmt: skip
    path = RESULTS / f"{a.name}.json"
    write_json(path, {"isa": isa, "native_bf16": has_native_bf16(), "code": code, "threads": a.threads, "repeats": a.repeats,
                      "rows": rows})  # fmt: skip
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, description=__doc__)))
