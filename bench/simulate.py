"""Simulator benchmark: wall time of ``asyncevgs simulate`` split into rendering and event generation.

    .venv/bin/python bench/simulate.py                         # default scene (room, 2 s, 320x180)
    .venv/bin/python bench/simulate.py --presets room desk street shelf --duration 0.5

Prints a table and writes bench/results/simulate.json. Columns: total wall time, RGB rendering
(exposure sub-frames + sharp GT + test views), event-camera rendering (adaptive sub-frames), ESIM
(event generation), writing; events, event sub-frames, events per second of ESIM time and of total
time, and the sampling statistics (99th percentile of |d log I| per step, in units of C).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from asyncevgs.synth.simulate import SimConfig, simulate  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["room"])
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--severity", type=float, default=12.0)
    ap.add_argument("--noise", choices=["clean", "realistic"], default="realistic")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rows = []
    for name in args.presets:
        cfg = SimConfig(preset=name, duration_s=args.duration, severity_px=args.severity, noise=args.noise, seed=args.seed)
        with tempfile.TemporaryDirectory() as d:
            s = simulate(cfg, Path(d) / name, progress=False)
        tm, st = s["timing"], s["stats"]
        rows.append({
            "preset": name, "duration_s": args.duration, "severity_px": args.severity, "noise": args.noise,
            **{k: round(v, 2) for k, v in tm.items()},
            "events": s["events"], "event_subframes": s["event_subframes"], "rgb_frames": st["rgb_frames"],
            "events_per_s_esim": s["events"] / max(tm["esim_s"], 1e-9),
            "events_per_s_total": s["events"] / max(tm["total_s"], 1e-9),
            "p99_dlog_over_C_median": st["p99_dlog_over_C_median"], "frac_dlog_gt_C": st["frac_dlog_gt_C"],
            "cpus": os.cpu_count(),
        })  # fmt: skip
        r = rows[-1]
        print(
            f"{name:8s} total {r['total_s']:7.1f} s | render rgb {r['render_rgb_s']:6.1f} s | render events "
            f"{r['render_events_s']:6.1f} s | esim {r['esim_s']:5.1f} s | write {r['write_s']:5.1f} s | "
            f"{r['events']:>11,} events, {r['event_subframes']} sub-frames | {r['events_per_s_esim'] / 1e6:.1f} Mev/s esim, "
            f"{r['events_per_s_total'] / 1e6:.2f} Mev/s overall | p99 |dlogI|/C {r['p99_dlog_over_C_median']:.2f}",
            flush=True,
        )
    out = ROOT / "bench" / "results" / "simulate.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
