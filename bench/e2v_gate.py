"""Noise gate calibration: spread ratios of training and held-out streams, and the threshold.

    .venv/bin/python bench/e2v_gate.py [--train-scenes 48] [--scene-cache DIR]

The threshold of ``asyncevgs.e2v.gate`` is set on the *training* scenes of the shipped weights only
(``clutter`` seeds 0.., even clean, odd v2e-noisy; the scene cache of ``asyncevgs e2v train
--scene-cache`` is reused, missing scenes are simulated): the geometric mean of the largest clean and
the smallest noisy ratio. The held-out sets of ``bench/e2v.py`` (3D presets, ``tiny``, the planar
generator) and the real recordings are then only checked against it. Writes
bench/results/e2v_gate.json and prints a table.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from asyncevgs.e2v.gate import GateConfig, gate_events, gate_stream  # noqa: E402
from asyncevgs.e2v.training.data3d import SceneSetConfig, cached_scene, load_scene_stream, scene_noise  # noqa: E402
from asyncevgs.events.base import Events  # noqa: E402

RESULTS = REPO / "bench" / "results"


@dataclass
class Args:
    train_scenes: int = 48  # clutter training scenes (seeds 0..N-1) of the shipped weights
    scene_cache: Path = RESULTS / "e2v_clutter_cache"  # where the training scenes are kept
    held_out: bool = True  # also score the held-out sets and real recordings
    seed: int = 0  # unused (no randomness); the uniform interface
    name: str = "e2v_gate"  # results file: bench/results/NAME.json


def _ratio_rows(streams: list[tuple[str, str, Events, int, int]], cfg: GateConfig) -> list[dict]:
    """(name, noise preset, events, width, height) per stream -> its gate row."""
    rows = []
    for name, noise, ev, w, h in streams:
        g = gate_events(ev, w, h, cfg)
        rows.append({"name": name, "noise": noise, "ratio": g.spread_ratio, "samples": g.samples, "choice": g.choice})
    return rows


def _summary(rows: list[dict]) -> dict:
    out = {}
    for noise in ("clean", "realistic"):
        r = [x["ratio"] for x in rows if x["noise"] == noise and x["ratio"] is not None]
        ch = [x["choice"] for x in rows if x["noise"] == noise]
        out[noise] = {
            "n": len(ch),
            "min": min(r) if r else None,
            "max": max(r) if r else None,
            "chose_clean": ch.count("clean"),
            "undecided": sum(x["ratio"] is None for x in rows if x["noise"] == noise),
        }
    return out


def main(args: Args) -> int:
    t0 = time.time()
    base = GateConfig()
    sc = SceneSetConfig()  # the shipped round-4 scene settings (noise mixed: even seeds clean)
    train = []
    for sd in range(args.train_scenes):
        s = load_scene_stream(cached_scene(sd, sc, args.scene_cache))
        train.append((f"clutter_{sd}", scene_noise(sd, sc), s.events, s.width, s.height))
    rows = _ratio_rows(train, base)
    clean = max(r["ratio"] for r in rows if r["noise"] == "clean")
    noisy = min(r["ratio"] for r in rows if r["noise"] == "realistic")
    threshold = float(np.sqrt(clean * noisy)) if noisy > clean else None
    report: dict = {"gate": vars(base), "train": {"rows": rows, "summary": _summary(rows), "max_clean": clean, "min_noisy": noisy,
                                                   "threshold_geomean": threshold}}  # fmt: skip
    print(
        f"training clutter scenes: clean max {clean:.3f}, noisy min {noisy:.3f} -> threshold {threshold} (GateConfig.threshold {base.threshold})"
    )
    if args.held_out:
        import e2v as B

        sets: dict[str, list] = {}
        for noise in ("clean", "realistic"):
            for p in B.PRESETS_3D:
                for sd in (7000, 7001, 7002):
                    root = RESULTS / "e2v_scenes3d" / f"{p}_{noise}_{sd}"
                    if (root / "gt" / "cameras.json").exists():
                        s = B._load_scene(root)
                        sets.setdefault("scenes3d", []).append((f"{p}_{sd}", noise, s["events"], s["width"], s["height"]))
            for s in B.scene_streams(noise, 4, 500, RESULTS / "e2v_scenes"):
                sets.setdefault("tiny", []).append((s["name"], noise, s["events"], s["width"], s["height"]))
            for i, s in enumerate(B.synth_streams(noise, 12, 1000)):
                sets.setdefault("generator", []).append((f"gen_{1000 + i}", noise, s["events"], s["width"], s["height"]))
        for key, streams in sets.items():
            rows = _ratio_rows(streams, base)
            report[key] = {"rows": rows, "summary": _summary(rows)}
        from asyncevgs.events import open_events

        real = []
        for f in sorted((REPO.parent / "shared" / "data" / "real-events").glob("*.raw")):
            with open_events(f) as rd:
                g = gate_stream(rd.chunks(), int(rd.width), int(rd.height), base)
            real.append({"name": f.name, "ratio": g.spread_ratio, "samples": g.samples, "choice": g.choice})
        report["real"] = real
    report["seconds"] = round(time.time() - t0, 1)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(report, indent=2) + "\n")

    def fmt(x: float | None) -> str:
        return f"{x:.3f}" if x is not None else "-"

    print(f"\n{'set':<12} {'noise':<10} {'n':>3} {'ratio min':>9} {'max':>7} {'-> clean':>8} {'undecided':>9}")
    for key in ("train", "scenes3d", "tiny", "generator"):
        for noise, v in report.get(key, {}).get("summary", {}).items():
            print(
                f"{key:<12} {noise:<10} {v['n']:>3} {fmt(v['min']):>9} {fmt(v['max']):>7} {v['chose_clean']:>8} {v['undecided']:>9}"
            )
    for r in report.get("real", []):
        print(f"real {r['name']:<40} ratio {r['ratio']} ({r['samples']} samples) -> {r['choice']}")
    print(f"\nwrote {RESULTS / (args.name + '.json')} ({report['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args)))
