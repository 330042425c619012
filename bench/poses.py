"""Poses benchmark (the paper's Table 4a and beyond): registration and pose error per backend.

For every simulator preset and noise preset: simulate the scene (cached under
bench/results/scenes/), make event frames three ways, run ``asyncevgs poses`` with each backend
on each, and compare with the scene's ground truth:

- ``e2v``: ``e2v run`` (the shipped network), --num-frames 2x the RGB frames;
- ``gt-frames``: the simulator's sharp GT event frames at the same count (bench-only: reads gt/,
  says so in the JSON) - what a perfect E2V would buy;
- ``hpf``: ``e2v run --method hpf`` frames - what the learned network buys over a filter.

Per row: registration per camera, rotation error (deg) and camera-centre error (% of the GT
trajectory's extent), medians and maxima, each camera after its own similarity fit (rotations
and centres: evaluate.align.fit_sim3, the function eval uses); for ``rig`` also the extrinsic's
rotation and baseline errors and the clock error against gt/rig.json; and seconds. The CPU's
vector ISA is printed beside the timings. JSON: bench/results/<name>.json.

    .venv/bin/python bench/poses.py                                  # 4 presets, realistic noise
    .venv/bin/python bench/poses.py --presets room --noise clean realistic --frames e2v gt-frames
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))
from train import cpu_isa  # noqa: E402  (a sibling script: importable once HERE is on the path)


def ensure_scene(preset: str, noise: str, seed: int) -> Path:
    from asyncevgs.synth.simulate import SimConfig, ensure_simulated

    return ensure_simulated(
        SimConfig(preset=preset, seed=seed, noise=noise), RESULTS / "scenes" / f"poses_{preset}_{noise}_s{seed}"
    )


def e2v_frames(scene: Path, out: Path, n: int, method: str, extra: tuple[str, ...] = ()) -> tuple[Path, float]:
    """``e2v run`` frames of ``scene`` in ``out``; kept when already there from the same command, the same
    E2V defaults (``E2VRunConfig.to_json``) and the same event file (``bench_key.json``), else made again (a stale cache
    once kept frames of an older schedule); ``extra``: more e2v run options."""
    from asyncevgs.e2v.run import E2VRunConfig
    from asyncevgs.fileio import write_json
    from asyncevgs.scene import load_scene

    t0 = time.perf_counter()
    opts = ["--num-frames", str(n), *(["--method", "hpf"] if method == "hpf" else []), *extra]
    ev = load_scene(scene).events
    # the bench pins the network to fp32: its rows then compare across CPUs (bf16, e2v run's default where
    # the CPU has it, moves the held-out SSIM by 2e-4 but would change every frame and so the poses)
    key = {"options": opts, "events": [ev.name, ev.stat().st_size, ev.stat().st_mtime_ns],
           "defaults": E2VRunConfig(precision="fp32").to_json()}  # fmt: skip
    stamp = out / "bench_key.json"
    if not (out / "frames.json").is_file() or not stamp.is_file() or json.loads(stamp.read_text()) != key:
        cmd = [str(Path(sys.executable).parent / "asyncevgs"), "e2v", "run", str(scene), "--out", str(out), *opts,
               *([] if method == "hpf" else ["--precision", "fp32"])]  # fmt: skip
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        write_json(stamp, key)
    return out, time.perf_counter() - t0


def errors(scene: Path, poses_dir: Path) -> dict:
    from asyncevgs.poses.gt import gt_event_trajectory, gt_pose_errors
    from asyncevgs.scene import load_scene

    sc = load_scene(scene)
    out, sims = gt_pose_errors(sc, json.loads((poses_dir / "cameras.json").read_text()))
    gte = sorted((c for c in sc.gt_cameras if c["camera"] == "event"), key=lambda c: c["t_us"])
    mats = gt_event_trajectory(sc).camera_from_world
    if "event" in sims:
        out["points_surface"] = surface_distance(scene, poses_dir, sims["event"], gte)
    rig_path = poses_dir / "rig.json"
    if rig_path.is_file() and "event" in sims:
        from asyncevgs.evaluate.align import rotation_angle_deg

        rig, g = json.loads(rig_path.read_text()), json.loads((scene / "gt" / "rig.json").read_text())
        E, Eg = np.array(rig["event_from_rgb"]), np.array(g["event_from_rgb"])
        c = g["clock"]
        a = 1 + c["drift"]
        b = 1e6 * (c["event_offset_s"] - a * c["rgb_offset_s"])
        meta = json.loads((scene / "scene.json").read_text())["rgb_camera"]["frames"]
        tm = 1e6 * float(np.mean([f["t_s"] for f in meta]))
        gext = float(np.ptp(np.array([np.linalg.inv(m)[:3, 3] for m in mats]), axis=0).max())
        base_err = np.linalg.norm(E[:3, 3] * sims["event"].scale - Eg[:3, 3])
        out["rig"] = {
            "extrinsic_rot_deg": float(rotation_angle_deg(E[:3, :3], Eg[:3, :3])),
            "baseline_err_pct": float(100 * base_err / gext),
            "clock_err_ms": float(((rig["clock"]["a"] * tm + rig["clock"]["b"]) - (a * tm + b)) / 1e3),
        }
    return out


def surface_distance(scene: Path, poses_dir: Path, sim, gte: list, n_views: int = 8) -> dict:
    """Median distance of points.ply (mapped into the GT world by the event cameras' Sim3) to the
    simulated surface: along each GT camera's ray, |point depth - GT depth| at its pixel, the
    smallest over n_views GT event cameras that see it (% of the GT trajectory's extent)."""
    from asyncevgs.poses.ply import read_points_ply
    from asyncevgs.synth.scenes import build_preset

    meta = json.loads((scene / "scene.json").read_text())["params"]
    renderer = build_preset(meta["preset"], meta["seed"]).renderer(meta["texture_size"], meta["seed"])
    X = sim.apply_points(read_points_ply(poses_dir / "points.ply").xyz)
    best = np.full(len(X), np.inf)
    for c in [gte[i] for i in np.unique(np.round(np.linspace(0, len(gte) - 1, n_views)).astype(int))]:
        K, T, W, H = np.array(c["K"]), np.array(c["camera_from_world"]), c["width"], c["height"]
        _, depth = renderer.render(K=K, camera_from_world=T, width=W, height=H, ss=1)
        xc = X @ T[:3, :3].T + T[:3, 3]
        z = xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (xc @ K.T)[:, :2] / z[:, None]
        ok = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        col, row = np.floor(uv[ok, 0]).astype(int), np.floor(uv[ok, 1]).astype(int)
        d = depth[row, col].astype(np.float64)
        err = np.where(d > 0, np.abs(z[ok] - d), np.inf)
        best[ok] = np.minimum(best[ok], err)
    mats = np.array([g["camera_from_world"] for g in gte])
    ext = float(np.ptp(np.array([np.linalg.inv(m)[:3, 3] for m in mats]), axis=0).max())
    fin = np.isfinite(best)
    return {
        "n_points": len(X),
        "n_measured": int(fin.sum()),
        "median_m": float(np.median(best[fin])) if fin.any() else None,
        "median_pct": float(100 * np.median(best[fin]) / ext) if fin.any() else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["room", "desk", "street", "shelf"])
    ap.add_argument("--noise", nargs="+", default=["realistic"], choices=["clean", "realistic"])
    ap.add_argument("--frames", nargs="+", default=["e2v", "gt-frames", "hpf"], choices=["e2v", "gt-frames", "hpf"])
    ap.add_argument("--backends", nargs="+", default=["rig", "colmap"], choices=["rig", "colmap"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--name", default="poses")
    args = ap.parse_args()
    from asyncevgs.errors import InputError
    from asyncevgs.poses.estimate import estimate_poses
    from asyncevgs.poses.gt import gt_event_frames
    from asyncevgs.scene import load_scene

    isa = cpu_isa()
    work = RESULTS / "poses_work"
    rows = []
    for noise in args.noise:
        for preset in args.presets:
            scene = ensure_scene(preset, noise, args.seed)
            n = 2 * len(list((scene / "rgb").glob("*.png")))
            for fr in args.frames:
                fdir = work / f"{preset}_{noise}" / fr
                e2v_s = None
                if fr == "gt-frames":
                    gt_event_frames(load_scene(scene), fdir, n)
                else:
                    fdir, e2v_s = e2v_frames(scene, fdir, n, "hpf" if fr == "hpf" else "learned")
                for be in args.backends:
                    out = work / f"{preset}_{noise}" / f"poses_{fr}_{be}"
                    t0 = time.perf_counter()
                    row = {
                        "preset": preset,
                        "noise": noise,
                        "frames": fr,
                        "backend": be,
                        "isa": isa,
                        "reads_gt": fr == "gt-frames",
                    }
                    try:
                        rep = estimate_poses(scene, fdir, out, be, args.seed, overwrite=True)
                        row.update(
                            registered=rep["registered"],
                            seconds=time.perf_counter() - t0,
                            e2v_seconds=e2v_s,
                            points=rep["points"].get("n_points"),
                            **errors(scene, out),
                        )
                    except InputError as e:
                        row.update(error=str(e), seconds=time.perf_counter() - t0)
                    rows.append(row)
                    print(fmt(row), flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps({"isa": isa, "rows": rows}, indent=1))
    print("\n" + table(rows))
    return 0


def fmt(r: dict) -> str:
    if "error" in r:
        return f"{r['preset']:7s} {r['noise']:9s} {r['frames']:9s} {r['backend']:6s} FAILED: {r['error']}"
    reg = r["registered"]
    cells = []
    for cam in ("rgb", "event"):
        e = r.get(cam)
        pct = 100 * reg[cam][0] / max(reg[cam][1], 1)
        cells.append(f"{pct:5.1f}% " + (f"{e['centre_pct_median']:6.2f}% {e['rot_deg_median']:5.2f}d" if e else "     -      -"))
    rig = r.get("rig")
    rs = f"{rig['extrinsic_rot_deg']:5.2f}d {rig['baseline_err_pct']:5.2f}% {rig['clock_err_ms']:7.2f}ms" if rig else ""
    ps = r.get("points_surface") or {}
    if ps.get("median_pct") is not None:
        rs = f"{r.get('points', 0):6d} pts {ps['median_pct']:5.2f}% " + rs
    return (
        f"{r['preset']:7s} {r['noise']:9s} {r['frames']:9s} {r['backend']:6s} "
        + " | ".join(cells)
        + f" | {r['seconds']:5.1f}s {rs}"
    )


def table(rows: list[dict]) -> str:
    head = (
        "scene   noise     frames    backend   RGB reg  centre  rot  |  event reg centre rot  |  time  "
        "points: count, median distance to the surface (% extent); rig: extrinsic rot, baseline err (% extent), clock err"
    )
    return "\n".join([head] + [fmt(r) for r in rows])


if __name__ == "__main__":
    raise SystemExit(main())
