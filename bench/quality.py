"""Quality benchmark (the paper's Tables 2 and 4b): every method on the simulator's presets, cpu preset
(or, on a CUDA machine, the paper's).

For each scene preset (realistic noise, seed 0; cached under bench/results/scenes/ and shared
with bench/poses.py): E2V frames (``e2v run``, 2x the RGB frames), poses from ``asyncevgs poses``
(``rig``; where rig fails on a scene, the ``gt`` backend with the same frames, and the row says
so), then every method trained with the ``cpu`` preset (``--train-preset paper`` on a CUDA machine: the
paper's 10k + 30k steps at full resolution) on those same poses and initial points and
evaluated with ``asyncevgs eval`` on the scene's sharp test views (Sim(3) alignment on the
training cameras, test-pose refinement). Ablations of ``ours`` run on the first two scenes
(``--ablation-presets``) and reuse that scene's ``ours`` Stage 1 (``--stage1``). Two more
``ours`` rows per scene measure E2V as a lever:

- ``ours@gt-frames``: the simulator's sharp GT event frames in place of E2V frames (bench only:
  reads gt/, flagged ``reads_gt``), with poses estimated from them: what a perfect E2V would buy;
- ``ours@hpf``: frames from ``e2v run --method hpf`` with the cutoff tuned on the scene (the best
  mean SSIM against its GT event frames over 1-40 Hz; bench only): what the learned network
  buys over a filter.

Prints per-scene and average tables (PSNR / SSIM / LPIPS or null, best in bold) and writes JSON to
bench/results/<name>.json; each row records when it was run (``run_at``) and the CPU's ISA.
``--merge`` keeps the rows of earlier parts (one training is minutes on 2 cores); a finished run
folder is evaluated again but not retrained unless ``--retrain``.

    .venv/bin/python bench/quality.py                                    # everything (hours)
    .venv/bin/python bench/quality.py --presets room --methods 3dgs deblurgs lsenerf ours --merge
    .venv/bin/python bench/quality.py --presets room --methods ours-no-struct --merge
    .venv/bin/python bench/quality.py --presets room --methods bags --merge
    .venv/bin/python bench/quality.py --presets room --methods ours --max-steps 60 --name quality_smoke
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))
from poses import e2v_frames, ensure_scene  # noqa: E402
from train import cpu_isa  # noqa: E402

MAIN = ("3dgs", "bags", "deblurgs", "lsenerf", "ours")
ABLATIONS = ("ours-no-pose-opt", "ours-no-reg-r", "ours-no-struct", "ours-no-reg-e")
LEVERS = ("ours@gt-frames", "ours@hpf")


def poses_for(scene: Path, frames: Path, out: Path, seed: int) -> str:
    """A poses folder from ``frames`` (rig; gt where rig fails), reused when present; returns which ran."""
    from asyncevgs.errors import InputError
    from asyncevgs.poses.estimate import estimate_poses
    from asyncevgs.poses.gt import gt_poses

    rep = out / "report.json"
    if rep.is_file() and (out / "points.ply").is_file():
        return json.loads(rep.read_text()).get("bench_backend", json.loads(rep.read_text()).get("backend", "?"))
    try:
        estimate_poses(scene, frames, out, "rig", seed, overwrite=True)
        used = "rig"
    except InputError as e:
        gt_poses(scene, out, frames_dir=frames, seed=seed, overwrite=True)
        used = f"gt (rig failed: {str(e)[:120]})"
    r = json.loads(rep.read_text())
    r["bench_backend"] = used
    rep.write_text(json.dumps(r, indent=1))
    return used


def train_and_eval(scene: Path, poses: Path, run: Path, method: str, args, stage1: Path | None, cache: Path) -> dict:
    from asyncevgs.evaluate.run import evaluate_run
    from asyncevgs.train.config import from_json, preset
    from asyncevgs.train.run import train_run

    cfg = dataclasses.replace(preset(args.train_preset, method), seed=args.seed, threads=args.threads)
    marker = run / "bench.json"  # what this run folder was trained with
    # the resolved config (method and seed included): a changed preset retrains; JSON round trip: tuples as lists
    want = {"config": cfg.to_json(), "max_steps": args.max_steps, "stage1": str(stage1) if stage1 else None}
    want = json.loads(json.dumps(want))
    done = False
    if marker.is_file() and (run / "summary.json").is_file():
        old = json.loads(marker.read_text())
        try:  # through from_json: a config written before a field was added compares with that field's default
            old["config"] = json.loads(json.dumps(from_json(old["config"]).to_json()))
            done = old == want
        except (KeyError, TypeError, ValueError):  # a marker of another layout: retrain
            done = False
    t0 = time.perf_counter()
    if args.retrain or not done:
        train_run(
            scene,
            poses,
            run,
            cfg,
            overwrite=True,
            stop_at=args.max_steps,
            progress=not args.quiet,
            stage1=stage1,
            cache_dir=cache,
        )
        marker.write_text(json.dumps(want))
        (run / "metrics.json").unlink(missing_ok=True)
    s = json.loads((run / "summary.json").read_text())
    wall = time.perf_counter() - t0
    m = (
        json.loads((run / "metrics.json").read_text())
        if (run / "metrics.json").is_file()
        else evaluate_run(run, scene, progress=False)
    )
    return {
        "psnr": m["psnr"],
        "ssim": m["ssim"],
        "lpips": m.get("lpips"),
        "psnr_aligned": m["psnr_aligned"],
        "ssim_aligned": m["ssim_aligned"],
        "train_s": s["train_seconds"],
        "train_wall_s": round(wall, 1),
        "steps": s["steps"],
        "ms_per_step": s["ms_per_step"],
        "num_gaussians": s["num_gaussians"],
        "stage1_seconds": s.get("stage1_seconds"),
        "complete": s["complete"],
    }


HPF_CUTOFFS = (1.0, 2.0, 5.0, 10.0, 20.0, 40.0)  # Hz, the grid the hpf lever's cutoff is tuned on


def tuned_hpf_frames(scene: Path, work: Path, n: int) -> tuple[Path, float, dict]:
    """``e2v run --method hpf`` frames at the cutoff that scores best against the scene's GT event frames
    (mean SSIM at the nearest GT time, GT stretched and gamma-encoded as bench GT frames are; bench only:
    reads gt/); returns (folder, cutoff, {cutoff: mean SSIM})."""
    import numpy as np
    from PIL import Image
    from skimage.metrics import structural_similarity

    from asyncevgs.scene import load_scene

    gt = sorted((c for c in load_scene(scene).gt_cameras if c["camera"] == "event"), key=lambda c: c["t_us"])
    gt_t = np.array([c["t_us"] for c in gt])
    scores = {}
    for f in HPF_CUTOFFS:
        out, _ = e2v_frames(scene, work / f"hpf_{f:g}hz", n, "hpf", ("--hpf-cutoff-hz", str(f)))
        vals = []
        for fr in json.loads((out / "frames.json").read_text())["frames"]:
            g = gt[int(np.abs(gt_t - fr["t_us"]).argmin())]
            a = np.asarray(Image.open(scene / g["file"]), np.float64) / 65535.0
            lo, hi = np.percentile(a, [1, 99])
            a = np.clip((a - lo) / max(hi - lo, 1e-9), 0, 1) ** (1 / 2.2)
            b = np.asarray(Image.open(out / fr["file"]).convert("L"), np.float64) / 255.0
            vals.append(structural_similarity(a, b, data_range=1.0))
        scores[f] = float(np.mean(vals))
    best = max(scores, key=scores.get)
    return work / f"hpf_{best:g}hz", best, scores


def pose_refinement(scene: Path, poses: Path, run: Path) -> dict:
    """Pose errors against GT (median rotation deg / centre % per camera) of the poses folder and of
    the run's refined cameras, for the runs that refine poses (bench only: reads gt/)."""
    from asyncevgs.poses.gt import gt_pose_errors
    from asyncevgs.scene import load_scene

    cams = json.loads((run / "cameras.json").read_text())
    if not any(f.get("refined") for f in cams):
        return {}
    sc = load_scene(scene)

    def short(frames: list[dict]) -> dict:
        e, _ = gt_pose_errors(sc, frames)
        return {k: None if v is None else [round(v["rot_deg_median"], 3), round(v["centre_pct_median"], 3)] for k, v in e.items()}

    return {"pose_err_in": short(json.loads((poses / "cameras.json").read_text())), "pose_err_out": short(cams)}


def run_preset(preset: str, args, rows: list[dict]) -> None:
    from asyncevgs.poses.gt import gt_event_frames
    from asyncevgs.scene import load_scene
    from asyncevgs.train.run import Interrupted

    scene = ensure_scene(preset, "realistic", args.seed)
    n = 2 * len(list((scene / "rgb").glob("*.png")))
    work = RESULTS / "poses_work" / f"{preset}_realistic"
    runs = RESULTS / args.name / (preset if args.train_preset == "cpu" else f"{preset}_{args.train_preset}")
    want = [m for m in args.methods if m in MAIN or m in LEVERS or (m in ABLATIONS and preset in args.ablation_presets)]
    for method in want:
        base, _, kind = method.partition("@")
        kind = kind or "e2v"
        if kind == "gt-frames":
            fdir = work / "gt-frames"
            if not (fdir / "frames.json").is_file():
                gt_event_frames(load_scene(scene), fdir, n)
        elif kind == "hpf":
            fdir, cutoff, hpf_scores = tuned_hpf_frames(scene, work, n)
        else:
            fdir, _ = e2v_frames(scene, work / kind, n, "learned")
        poses = work / (f"poses_hpf_{cutoff:g}hz_rig" if kind == "hpf" else f"poses_{kind}_rig")
        backend = poses_for(scene, fdir, poses, args.seed)
        stage1 = runs / "ours" if base in ABLATIONS and (runs / "ours" / "stage1.ckpt").is_file() else None
        run = runs / method.replace("@", "_at_")
        row = {
            "scene": preset,
            "method": method,
            "frames": kind,
            "poses": backend,
            "reads_gt": kind == "gt-frames",
            "isa": cpu_isa(),
            "run_at": time.strftime("%Y-%m-%d %H:%M:%S"),
            "max_steps": args.max_steps,
            "train_preset": args.train_preset,
            "stage1_reused": str(stage1) if stage1 else None,
        }
        if kind == "hpf":
            row.update(hpf_cutoff_hz=cutoff, hpf_ssim_by_cutoff=hpf_scores)
        try:
            row.update(train_and_eval(scene, poses, run, base, args, stage1, work / f"counts_{kind}"))
            row.update(pose_refinement(scene, poses, run))
        except Interrupted:  # Ctrl-C / SIGTERM: stop the bench (the run folder resumes with --resume)
            raise
        except Exception as e:  # one failed row must not lose the others
            row["error"] = f"{type(e).__name__}: {e}"
        rows[:] = [r for r in rows if (r["scene"], r["method"]) != (preset, method)] + [row]
        print(fmt(row), flush=True)
        save(rows, args)


def fmt(r: dict) -> str:
    if "error" in r:
        return f"{r['scene']:7s} {r['method']:18s} FAILED: {r['error']}"
    pe = ""
    if r.get("pose_err_out"):
        pe = "  pose err (deg, %) rgb {} -> {}, event {} -> {}".format(
            r["pose_err_in"].get("rgb"),
            r["pose_err_out"].get("rgb"),
            r["pose_err_in"].get("event"),
            r["pose_err_out"].get("event"),
        )
    return (
        f"{r['scene']:7s} {r['method']:18s} PSNR {r['psnr']:6.2f} SSIM {r['ssim']:.3f} (aligned {r['psnr_aligned']:.2f})"
        f"  train {r['train_s']:6.0f} s  {r['ms_per_step']:6.1f} ms/step  poses {r['poses'][:24]}{pe}"
    )


def _cell(v, best: bool, f: str) -> str:
    if v is None:
        return "null"
    s = format(v, f)
    return f"**{s}**" if best else s


def table(rows: list[dict], methods: list[str], title: str) -> str:
    ok = [r for r in rows if "error" not in r and r["method"] in methods]
    scenes = sorted({r["scene"] for r in ok})
    out = [f"### {title}", "", "| scene | method | PSNR | SSIM | LPIPS | train s | poses |", "|---|---|---|---|---|---|---|"]
    for sc in scenes + ["average"]:
        sub = [r for r in ok if r["scene"] == sc] if sc != "average" else _average(ok, scenes)
        if not sub:
            continue
        bp = max(r["psnr"] for r in sub)
        bs = max(r["ssim"] for r in sub)
        lp = [r["lpips"] for r in sub if r.get("lpips") is not None]
        for r in sorted(sub, key=lambda r: methods.index(r["method"])):
            out.append(
                f"| {sc} | {r['method']} | {_cell(r['psnr'], r['psnr'] == bp, '.2f')} | "
                f"{_cell(r['ssim'], r['ssim'] == bs, '.3f')} | "
                f"{_cell(r.get('lpips'), bool(lp) and r.get('lpips') == min(lp), '.3f')} | "
                f"{r['train_s']:.0f} | {r.get('poses', '')[:20]} |"
            )
    return "\n".join(out)


def _average(ok: list[dict], scenes: list[str]) -> list[dict]:
    """Per method, the mean over the scenes where every listed method ran (else no average row)."""
    import numpy as np

    by = {}
    for r in ok:
        by.setdefault(r["method"], {})[r["scene"]] = r
    common = [s for s in scenes if all(s in d for d in by.values())]
    if len(common) < 1 or len(scenes) < 2:
        return []
    avg = []
    for m, d in by.items():
        rs = [d[s] for s in common]
        lp = [r.get("lpips") for r in rs]
        avg.append(
            {
                "method": m,
                "psnr": float(np.mean([r["psnr"] for r in rs])),
                "ssim": float(np.mean([r["ssim"] for r in rs])),
                "lpips": None if None in lp else float(np.mean(lp)),
                "train_s": float(np.mean([r["train_s"] for r in rs])),
                "poses": f"{len(common)} scenes",
            }
        )
    return avg


def save(rows: list[dict], args) -> None:
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{args.name}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"isa": cpu_isa(), "rows": rows}, indent=1))
    tmp.replace(path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["room", "desk", "street", "shelf"])
    ap.add_argument("--methods", nargs="+", default=[*MAIN, *ABLATIONS, *LEVERS], choices=[*MAIN, *ABLATIONS, *LEVERS])
    ap.add_argument("--ablation-presets", nargs="+", default=["room", "desk"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=None, help="cap every training (smoke runs; rows say so)")
    ap.add_argument("--train-preset", default="cpu", choices=["cpu", "paper"],
                    help="training preset of every method: cpu (2 cores) or paper (10k + 30k steps at full resolution, "
                         "CUDA: gsplat); use another --name for paper rows")  # fmt: skip
    ap.add_argument("--merge", action="store_true", help="keep the rows of an earlier JSON of the same --name")
    ap.add_argument("--retrain", action="store_true", help="retrain finished run folders")
    ap.add_argument("--name", default="quality")
    ap.add_argument("--threads", type=int, default=2, help="torch threads per training (1 when two benches share 2 cores)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    path = RESULTS / f"{args.name}.json"
    rows: list[dict] = json.loads(path.read_text())["rows"] if args.merge and path.is_file() else []
    other = {r.get("train_preset", "cpu") for r in rows} - {args.train_preset}
    if other:
        print(f"{path}: holds {', '.join(sorted(other))}-preset rows; use another --name for "
              f"{args.train_preset}-preset rows (or drop --merge)", file=sys.stderr)  # fmt: skip
        return 2
    if args.train_preset == "paper":
        import torch

        if not torch.cuda.is_available():
            print("--train-preset paper trains on CUDA (gsplat); this machine has no CUDA device", file=sys.stderr)
            return 2
    print(f"ISA {cpu_isa()}; {args.train_preset} preset; methods {' '.join(args.methods)}", flush=True)
    for preset in args.presets:
        run_preset(preset, args, rows)
    print()
    print(table(rows, [*MAIN], "Methods (Table 2): same poses and initial points per scene"))
    print()
    print(table(rows, ["ours", *ABLATIONS], "Ablations (Table 4b)"))
    print()
    print(table(rows, ["ours", *LEVERS], "E2V as a lever: ours on E2V, GT and hpf event frames (poses from each)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
