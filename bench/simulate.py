"""Simulator benchmark: wall time of ``asyncevgs simulate`` split into rendering and event generation.

    .venv/bin/python bench/simulate.py                         # default scene (room, 2 s, 320x180)
    .venv/bin/python bench/simulate.py --presets room desk street shelf --duration 0.5
    .venv/bin/python bench/simulate.py --presets shelf --merge    # one preset per run, keep the others' rows

Prints a table and writes bench/results/simulate.json. Columns: total wall time, RGB rendering
(exposure sub-frames + sharp GT + test views), event-camera rendering (adaptive full sub-frames),
per-pixel refinement (re-rendering only the pixels whose log intensity moves too much, plus its
bookkeeping), ESIM (event generation), writing; events, event sub-frames, events per second of ESIM
time and of total time, and the sampling statistics in units of C: the median over coarse steps of the
per-step 99th percentile of |d log I| (before refinement), and over all pixel-steps after refinement
the fraction above C and above the target, p99 and max, extra pixel samples (in full frames) and the
steps left above the target at the depth limit (discontinuities). ``--refine 0`` turns refinement off.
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
    ap.add_argument("--merge", action="store_true", help="keep the other presets' rows of the existing JSON (one preset per run)")
    ap.add_argument("--refine", type=float, default=SimConfig.refine_log_step, help="refinement bound, x C (0 = off)")
    args = ap.parse_args()
    rows = []
    for name in args.presets:
        cfg = SimConfig(preset=name, duration_s=args.duration, severity_px=args.severity, noise=args.noise, seed=args.seed,
                        refine_log_step=args.refine)  # fmt: skip
        with tempfile.TemporaryDirectory() as d:
            s = simulate(cfg, Path(d) / name, progress=False)
        tm, st = s["timing"], s["stats"]
        rf = st["refined"]
        rows.append({
            "preset": name, "duration_s": args.duration, "severity_px": args.severity, "noise": args.noise,
            **{k: round(v, 2) for k, v in tm.items()},
            "events": s["events"], "event_subframes": s["event_subframes"], "rgb_frames": st["rgb_frames"],
            "events_per_s_esim": s["events"] / max(tm["esim_s"], 1e-9),
            "events_per_s_total": s["events"] / max(tm["total_s"], 1e-9),
            "p99_dlog_over_C_median": st["p99_dlog_over_C_median"], "frac_dlog_gt_C": st["frac_dlog_gt_C"],
            "refine": {k: rf[k] for k in ("enabled", "target_over_C", "frac_dlog_gt_C", "frac_dlog_gt_target", "p99_dlog_over_C",
                                          "max_dlog_over_C", "extra_pixel_samples", "extra_samples_in_frames",
                                          "unresolved_pixel_steps", "frac_unresolved")},
            "cpus": os.cpu_count(), "load_avg_1min_after": os.getloadavg()[0],
        })  # fmt: skip
        r = rows[-1]
        print(
            f"{name:8s} total {r['total_s']:6.1f} s | render rgb {r['render_rgb_s']:5.1f} s | render events "
            f"{r['render_events_s']:5.1f} s | refine {r['refine_s']:5.1f} s | esim {r['esim_s']:4.1f} s | write "
            f"{r['write_s']:4.1f} s | {r['events']:>11,} events, {r['event_subframes']} sub-frames | "
            f"{r['events_per_s_esim'] / 1e6:.1f} Mev/s esim, {r['events_per_s_total'] / 1e6:.2f} Mev/s overall",
            flush=True,
        )
        print(
            f"{'':8s} |dlogI|/C: coarse steps p99 {r['p99_dlog_over_C_median']:.2f} (median), > C {r['frac_dlog_gt_C']:.2%}"
            f" | after refinement ({'on' if rf['enabled'] else 'off'}, target {rf['target_over_C']:.2f} C): > C "
            f"{rf['frac_dlog_gt_C']:.2%}, > target {rf['frac_dlog_gt_target']:.2%}, p99 {rf['p99_dlog_over_C']:.2f}, max "
            f"{rf['max_dlog_over_C']:.1f}; {rf['extra_pixel_samples']:,} extra pixel samples "
            f"({rf['extra_samples_in_frames']:.0f} frames), {rf['unresolved_pixel_steps']:,} steps unresolved",
            flush=True,
        )
    out = ROOT / "bench" / "results" / "simulate.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.merge and out.exists():
        new = {r["preset"]: r for r in rows}
        old = [r for r in json.loads(out.read_text()) if r.get("preset") not in new]
        rows = old + rows
    out.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
