"""E2V stage time against SSIM for thinned schedules (``stream.sparse_steps``; issue 20 item 6).

The recurrent network sees every 0.35 W H window of a stream, although the pipeline keeps about 30
frames a second. A thinned schedule feeds the network as trained only the last ``fine_windows``
windows before each frame (the clean network's mirror ensemble runs on these only) and merges the
others (``merge``) or gives them to the network's input filters only (``filters``). This bench runs
``e2v run`` itself (``evaluate.reconstruct_as_run``: gate, network, ensemble, fusion) with each
schedule over the held-out 3D scenes of ``bench/e2v.py`` (160x90, 1 s, seeds 7000..; cached under
bench/results/e2v_scenes3d) and over any scene folders given, at two sets of frame times:

- ``every 1``: all GT frames (100 Hz), the model card's protocol (its held-out rows are ``dense``);
- ``every 3``: every third GT frame (33 Hz), about the pipeline's rate (``asyncevgs run`` asks for
  twice the RGB frames: 30 a second for a 15 fps camera).

SSIM as in bench/e2v.py (display gamma, per-frame affine fit, first 0.2 s left out). Seconds are the
whole stage's (gate, counting pass, reconstruction), printed with the CPU's ISA. JSON:
bench/results/<name>.json.

    .venv/bin/python bench/e2v_schedule.py                                   # default vs dense, held-out set
    .venv/bin/python bench/e2v_schedule.py --configs dense f8-merge16 f2-merge16 --every 3
    .venv/bin/python bench/e2v_schedule.py --noise realistic --extra /tmp/demo/scene --every 3
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from asyncevgs.e2v.evaluate import score  # noqa: E402
from asyncevgs.e2v.run import E2VRunConfig  # noqa: E402
from asyncevgs.fileio import write_json  # noqa: E402
from asyncevgs.sysinfo import cpu_isa  # noqa: E402

CONFIGS: dict[str, dict] = {
    "default": {},  # the library's default (asyncevgs/e2v/schedule.py)
    "dense": {"fine_windows": None},  # every window as trained: the model card's rows
    "f8-filters": {"fine_windows": 8, "far_windows": "filters"},
    "f4-filters": {"fine_windows": 4, "far_windows": "filters"},
    "f8-merge16": {"fine_windows": 8, "far_windows": "merge", "merge_factor": 16},
    "f4-merge16": {"fine_windows": 4, "far_windows": "merge", "merge_factor": 16},
    "f4-merge4": {"fine_windows": 4, "far_windows": "merge", "merge_factor": 4},
    "f2-merge16": {"fine_windows": 2, "far_windows": "merge", "merge_factor": 16},
    "f8-merge16-e4": {"fine_windows": 8, "far_windows": "merge", "merge_factor": 16, "ensemble_windows": 4},
    "f8-merge16-e2": {"fine_windows": 8, "far_windows": "merge", "merge_factor": 16, "ensemble_windows": 2},
    "f8-merge16-e0": {"fine_windows": 8, "far_windows": "merge", "merge_factor": 16, "ensemble_windows": 0},
}


def run_scene(root: Path, configs: list[str], everys: list[int]) -> list[dict]:
    """Rows (config, every, ssim, seconds, ...) of one scene folder with GT event frames."""
    from e2v import _load_scene, learned_as_run  # bench/e2v.py: e2v run at a stream's GT times, from its file

    s = _load_scene(root)
    rows = []
    for every in everys:
        sel = np.arange(0, len(s["times"]), every)
        sub = {**s, "times": s["times"][sel], "gt": s["gt"][sel]}
        skip = int(np.searchsorted(sub["times"] - s["times"][0], 200_000))  # the first 0.2 s (bench/e2v.py's scene_skip_s)
        for name in configs:
            r = learned_as_run(sub, dataclasses.replace(E2VRunConfig(progress=False), **CONFIGS[name]))
            sc = score(r.images, sub["gt"], skip)
            w = r.meta["windows"]
            row = {"scene": root.name, "events": int(len(s["events"])), "size": f"{s['width']}x{s['height']}", "every": every,
                   "frames": int(len(sel)), "config": name, "fine_windows": w["fine_windows"], "far_windows": w["far_windows"],
                   "merge_factor": w["merge_factor"], "ensemble_windows": w["ensemble_windows"], "network": r.network,
                   "ssim": sc["ssim"], "mse": sc["mse"], "seconds": r.seconds, "windows": r.windows}  # fmt: skip
            rows.append(row)
            print(
                f"  {root.name:24s} every {every}  {name:11s} SSIM {sc['ssim']:.4f}  {r.seconds:7.1f} s  ({r.network})",
                flush=True,
            )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", nargs="+", default=["dense", "default"], choices=sorted(CONFIGS))
    ap.add_argument("--every", nargs="+", type=int, default=[1, 3], help="score every k-th GT frame (1: 100 Hz)")
    ap.add_argument("--noise", nargs="+", default=["clean", "realistic"], choices=["clean", "realistic"])
    ap.add_argument("--seeds", type=int, default=2, help="held-out scenes per preset and noise (0: none)")
    ap.add_argument("--extra", nargs="*", type=Path, default=[], help="more scene folders (with gt/ event frames)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--name", default="e2v_schedule")
    ap.add_argument("--seed", type=int, default=0, help="no randomness is used; kept for the uniform interface")
    a = ap.parse_args()
    if any(e < 1 for e in a.every):
        raise SystemExit("--every must be >= 1")
    torch.set_num_threads(a.threads)
    isa = cpu_isa()
    print(f"E2V schedules, ISA {isa}, {a.threads} torch threads", flush=True)
    from e2v import RESULTS, scene3d_streams  # bench/e2v.py: the held-out set (simulated once, cached)

    rows: list[dict] = []
    t0 = time.time()
    for noise in a.noise if a.seeds > 0 else []:
        streams, _ = scene3d_streams(noise, a.seeds, RESULTS / "e2v_scenes3d", False)
        roots = [Path(s["path"]).parent for s in streams]
        del streams
        for root in roots:
            rows += [{**r, "noise": noise, "set": "held-out"} for r in run_scene(root, a.configs, a.every)]
    for root in a.extra:
        rows += [{**r, "noise": None, "set": "extra"} for r in run_scene(root.resolve(), a.configs, a.every)]

    summary = []
    print(f"\n{'set':<9} {'noise':<10} {'every':>5} {'config':<11} {'SSIM':>7} {'vs dense':>8} {'s/scene':>8} {'speed-up':>8}")
    for key in sorted({(r["set"], r["noise"] or "", r["every"]) for r in rows}):
        sub = [r for r in rows if (r["set"], r["noise"] or "", r["every"]) == key]
        base = [r for r in sub if r["config"] == "dense"]
        for name in a.configs:
            rr = [r for r in sub if r["config"] == name]
            ssim, sec = float(np.mean([r["ssim"] for r in rr])), float(np.mean([r["seconds"] for r in rr]))
            d = ssim - float(np.mean([r["ssim"] for r in base])) if base else None
            sp = float(np.mean([r["seconds"] for r in base])) / sec if base else None
            summary.append({"set": key[0], "noise": key[1] or None, "every": key[2], "config": name, "ssim": ssim,
                            "ssim_vs_dense": d, "seconds_per_scene": sec, "speedup_vs_dense": sp, "scenes": len(rr)})  # fmt: skip
            ds = f"{d:+8.4f}" if d is not None else f"{'':>8}"
            ss = f"{sp:7.1f}x" if sp is not None else f"{'':>8}"
            print(f"{key[0]:<9} {key[1]:<10} {key[2]:>5} {name:<11} {ssim:7.4f} {ds} {sec:8.1f} {ss}")
    out = HERE / "results" / f"{a.name}.json"
    write_json(out, {"isa": isa, "threads": a.threads, "configs": {k: CONFIGS[k] for k in a.configs},
                     "default": {k: getattr(E2VRunConfig(), k) for k in ("fine_windows", "far_windows", "merge_factor", "ensemble_windows")},
                     "summary": summary, "rows": rows, "bench_seconds": round(time.time() - t0, 1)})  # fmt: skip
    print(f"wrote {out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
