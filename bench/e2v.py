"""E2V benchmark: learned vs tuned high-pass filter vs raw integration, real recordings, speed.

    .venv/bin/python bench/e2v.py [--quick] [--weights PATH] [--seed 0]

Writes bench/results/e2v.json, bench/results/e2v_real_contact.png and prints tables. "learned" is
``e2v run --method learned`` itself, through its streamed loop (``run.stream_e2v`` via
``evaluate.reconstruct_as_run``, frames at the GT times; scenes are streamed from their event files):
the noise gate picks the general or the clean network per stream; the clean one runs as a mirror
ensemble with the 0.5 Hz filter fused in (``fusion.py``; the per-stream rows keep the general
network's and the unblended clean scores too, and the stage's seconds per stream, printed per 3D scene).

1. Held-out generator sequences (``asyncevgs.e2v.training.data``, held-out pictures / texture seeds, not seen in
   training), clean and realistic (v2e noisy) presets.
2. Scenes of the 3D simulator (``asyncevgs simulate``, GT event-camera frames at 100 Hz), clean and
   realistic: the ``tiny`` preset (0.4 s sweeps, seeds 500..) and the held-out set ``scenes3d``: the
   presets room, desk, street and shelf at 160x90, 1 s sweeps, seeds 7000.. (the shipped weights train
   on the random ``clutter`` preset only; none of these presets). The 3D sets leave out the first ``scene_skip_s`` seconds (0.2 s): every method starts from
   a flat image (the initial image is not observable from events) and the filters need ~0.1-0.2 s to
   forget it; the scores after only ``skip`` frames are kept in the JSON as well (``at_skip``).
   Metric (both): GT linear -> display (gamma 1/2.2), per-frame least-squares affine fit of the
   output, SSIM (Gaussian 11x11, sigma 1.5) and MSE; the first ``skip`` frames are left out (no history
   yet) for every method alike. hpf uses the true mean contrast threshold and its best cutoff of a sweep
   *on the test data itself* (the most generous tuning); raw integration is the cutoff-0 filter.
   Structure agreement: SSIM between SPEC's structure maps S(.) of the fitted output and of the GT.
   Oracle (not a method; every simulated set): the hpf run on the true log intensity at the GT frames,
   no events, over the filter's cutoff sweep; what a perfect high-pass filter could score on the same
   frames. It cannot know the first image either, so a goal above it asks a method to guess that image.
3. Real recordings (``../shared/data/real-events``): frames from learned and hpf, sanity checks and a
   contact sheet.
4. Speed: windows/s (keys ``*_fps``) at 320x180 and 1280x720 (0.35 W H events a window); the whole stage: bench/e2v_stage.py.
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
import torch.nn.functional as F
import tyro

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from asyncevgs.e2v.balance import BalanceConfig  # noqa: E402
from asyncevgs.e2v.checkpoint import SHIPPED_CLEAN_WEIGHTS, SHIPPED_WEIGHTS, load_checkpoint  # noqa: E402
from asyncevgs.e2v.ensemble import FlipEnsemble  # noqa: E402
from asyncevgs.e2v.evaluate import AsRun, reconstruct_as_run, reconstruct_hpf, reconstruct_learned, score  # noqa: E402
from asyncevgs.e2v.fusion import FusionConfig  # noqa: E402
from asyncevgs.e2v.hpf import HighPassFilter  # noqa: E402
from asyncevgs.e2v.inputs import model_input_for  # noqa: E402
from asyncevgs.e2v.metrics import affine_fit, ssim, to_display  # noqa: E402
from asyncevgs.e2v.run import E2VRunConfig, check_config, resolve_precision  # noqa: E402
from asyncevgs.e2v.training.data import SequenceConfig, make_sequence  # noqa: E402
from asyncevgs.events import open_events  # noqa: E402
from asyncevgs.events.base import Events  # noqa: E402
from asyncevgs.sysinfo import cpu_isa  # noqa: E402

RESULTS = REPO / "bench" / "results"
CUTOFFS_HZ = (0.0, 0.1, 0.3, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
PRESETS_3D = ("room", "desk", "street", "shelf")
SEED_3D = 7000  # first held-out 3D scene seed
# issue 4's goals per report section: learned SSIM >= tuned hpf + this
GOALS = {
    "synth_clean": 0.05,
    "synth_realistic": 0.10,
    "scenes_clean": 0.05,
    "scenes_realistic": 0.10,
    "scenes3d_clean": 0.05,
    "scenes3d_realistic": 0.10,
}


@dataclass
class Args:
    quick: bool = False  # fewer sequences and scenes (a smoke run)
    weights: Path = SHIPPED_WEIGHTS  # checkpoint of the learned method (the general network)
    clean_weights: Path = SHIPPED_CLEAN_WEIGHTS  # the clean network that the noise gate picks for clean streams
    gate: bool = True  # learned = the gated pair (as ``e2v run --method learned``); --no-gate: --weights alone
    clean_flips: bool = True  # the clean network as a 4-way mirror ensemble (as ``e2v run``)
    clean_fusion: float = (
        FusionConfig.weight
    )  # largest share of the 0.5 Hz filter image blended into the clean network's frames (as ``e2v run``); 0: none
    seed: int = 0  # first held-out sequence / scene seed
    threads: int = 2  # torch threads
    skip: int = 2  # frames left out of the scores at the start of each sequence
    sequences: int = 12  # held-out generator sequences per noise preset
    scenes: int = 2  # 3D-simulator ``tiny`` scenes per noise preset
    scene3d_seeds: int = 2  # held-out 3D scenes per preset (room, desk, street, shelf) and noise preset
    scene3d_first_seed: int = SEED_3D  # their first seed (7002.. is a second set, never looked at while designing round 3)
    scene_skip_s: float = 0.2  # 3D sets: seconds left out at the start of each sweep (filters settle)
    sections: str = "synth,scenes,scenes3d,real,speed"  # which parts to run
    noise: str = "clean,realistic"  # noise presets of the simulated sections
    balance: str = "auto"  # learned: e2v run's --balance (auto | on | off; asyncevgs/e2v/balance.py)
    # learned: e2v run's --precision: auto (int8 on x86 with AVX2, else bf16 where native, else fp32), fp32, bf16, int8
    precision: str = "auto"
    name: str = "e2v"  # results file: bench/results/NAME.json
    regenerate: bool = False  # re-simulate the held-out 3D scenes even when cached


def exact_log_hpf(gt_linear: np.ndarray, times_us: np.ndarray, cutoff_hz: float) -> np.ndarray:
    """Oracle, not a method: the high-pass filter run on the *true* log intensity at the GT frames
    (no events, no quantisation, no noise), starting from zero like every method. [K, H, W] float32."""
    L = np.log(np.clip(gt_linear.astype(np.float64), 1e-3, None))
    t = np.asarray(times_us, np.float64) * 1e-6
    out = np.zeros_like(L)
    for k in range(1, len(L)):
        out[k] = out[k - 1] * np.exp(-2 * np.pi * cutoff_hz * (t[k] - t[k - 1])) + (L[k] - L[k - 1])
    return out.astype(np.float32)


ORACLE_CUTOFFS_HZ = tuple(c for c in CUTOFFS_HZ if c > 0)  # the filter's own sweep


def oracle_scores(streams: list[dict], skip: int) -> dict:
    """Mean SSIM / MSE of the exact-log hpf oracle per cutoff, and the best one (run at the GT frames: the 3D
    sets' 100 Hz, the generator's window ends)."""
    rows = {str(c): [score(exact_log_hpf(s["gt"], s["times"], c), s["gt"], skip) for s in streams] for c in ORACLE_CUTOFFS_HZ}
    sweep = {
        c: {"ssim": float(np.mean([r["ssim"] for r in v])), "mse": float(np.mean([r["mse"] for r in v]))} for c, v in rows.items()
    }
    best = max(sweep, key=lambda c: sweep[c]["ssim"])
    return {"sweep": sweep, "best_cutoff_hz": float(best), "best": sweep[best]}


def structure_map(y: torch.Tensor, sigma: float = 2.0, c: float = 0.01) -> torch.Tensor:
    """SPEC's structure extractor on gray [N, H, W]: (Y - mu) / (sigma_local + c), min-max to [0, 1].
    (Bench-local; mu / sigma_local from a Gaussian of std ``sigma`` px.)"""
    r = int(3 * sigma)
    x = torch.arange(-r, r + 1, dtype=y.dtype)
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = g / g.sum()
    t = y[:, None]

    def blur(a: torch.Tensor) -> torch.Tensor:
        a = F.pad(a, (r, r, r, r), mode="reflect")
        return F.conv2d(F.conv2d(a, g.view(1, 1, 1, -1)), g.view(1, 1, -1, 1))

    mu = blur(t)
    sd = (blur(t * t) - mu * mu).clamp_min(0).sqrt()
    s = ((t - mu) / (sd + c))[:, 0]
    lo = s.flatten(1).min(1).values[:, None, None]
    hi = s.flatten(1).max(1).values[:, None, None]
    return (s - lo) / (hi - lo).clamp_min(1e-12)


def structure_ssim(out: np.ndarray, gt_linear: np.ndarray, skip: int) -> float:
    gt = to_display(torch.from_numpy(gt_linear[skip:].astype(np.float64)))
    fit = affine_fit(torch.from_numpy(out[skip:].astype(np.float64)), gt).clamp(0, 1)
    return float(ssim(structure_map(fit)[:, None], structure_map(gt)[:, None]).mean())


def learned_as_run(s: dict, cfg: E2VRunConfig | torch.nn.Module) -> AsRun:
    """``e2v run`` with ``cfg`` on stream ``s`` at its GT times: streamed from its event file where it has
    one (``path``), else from memory. A network instead of a config: that network alone."""
    if isinstance(cfg, torch.nn.Module):
        t = time.perf_counter()
        out = reconstruct_learned(cfg, s["events"], s["width"], s["height"], s["times"], s["n_per"])
        return AsRun(out, None, None, None, {}, time.perf_counter() - t, -1)
    cfg = dataclasses.replace(cfg, events_per_window=s["n_per"])
    if "path" not in s:
        return reconstruct_as_run(s["events"], s["width"], s["height"], s["times"], s["C"], cfg)
    with open_events(s["path"], s["width"], s["height"]) as rd:
        return reconstruct_as_run(rd, s["width"], s["height"], s["times"], s["C"], cfg)


def evaluate_streams(streams: list[dict], learned: E2VRunConfig | torch.nn.Module, skip: int, extra_skips: tuple[int, ...] = (),
                     baselines: bool = True) -> dict:  # fmt: skip
    """streams: dicts with events, width, height, times, gt [K, H, W] linear, C, n_per (and a name, and
    the event file ``path``). Scores frames ``skip:``; ``extra_skips`` are scored from the same outputs
    too (``at_skip``). ``baselines=False`` scores learned only (no hpf sweep, no raw integration: the
    costly part). learned is ``e2v run`` with ``learned`` (``evaluate.reconstruct_as_run``; a network:
    that network alone, ``evaluate.reconstruct_learned``); where the
    noise gate picks the clean network the general network's score is kept too (``gate``), and with
    fusion the unblended one. Per stream the stage's wall time is kept (``learned_per_stream_seconds``)."""
    skips = (skip, *extra_skips)
    cutoffs = CUTOFFS_HZ if baselines else ()
    rows: dict = {
        sk: {
            "learned": [],
            "hpf": {str(c): [] for c in cutoffs},
            "struct_learned": [],
            "struct_hpf": {str(c): [] for c in cutoffs},
        }
        for sk in skips
    }
    gate_rows, seconds = [], []
    for s in streams:
        r = learned_as_run(s, learned)
        out = r.images
        seconds.append(r.seconds)
        if r.gate is not None:
            g = r.gate
            row = {"stream": s.get("name", str(len(gate_rows))), "spread_ratio": g.spread_ratio, "choice": g.choice}
            if r.network == "clean":
                general = learned_as_run(s, dataclasses.replace(learned, network="general"))
                row["general_ssim"] = score(general.images, s["gt"], skip)["ssim"]
                row["general_seconds"] = general.seconds
            if r.unfused is not None:
                row["clean_unfused_ssim"] = score(r.unfused, s["gt"], skip)["ssim"]
            gate_rows.append(row)
        hpf_out = {c: reconstruct_hpf(s["events"], s["width"], s["height"], s["times"], c, s["C"]) for c in cutoffs}
        for sk, res in rows.items():
            res["learned"].append(score(out, s["gt"], sk))
            res["struct_learned"].append(structure_ssim(out, s["gt"], sk))
            for c, o in hpf_out.items():
                res["hpf"][str(c)].append(score(o, s["gt"], sk))
                res["struct_hpf"][str(c)].append(structure_ssim(o, s["gt"], sk))

    def mean(rows: list[dict]) -> dict:
        return {
            "ssim": float(np.mean([r["ssim"] for r in rows])),
            "mse": float(np.mean([r["mse"] for r in rows])),
            "n": len(rows),
        }

    def summary(res: dict, sk: int) -> dict:
        out = {"skip_frames": sk, "learned": mean(res["learned"]), "learned_per_stream_ssim": [r["ssim"] for r in res["learned"]]}
        if not baselines:
            out["structure_ssim"] = {"learned": float(np.mean(res["struct_learned"]))}
            return out
        hpf = {c: mean(v) for c, v in res["hpf"].items()}
        best = max((c for c in hpf if float(c) > 0), key=lambda c: hpf[c]["ssim"])  # tuned on the test data itself
        return {
            **out,
            "hpf_tuned_per_stream_ssim": [r["ssim"] for r in res["hpf"][best]],
            "hpf_sweep": hpf,
            "hpf_best_cutoff_hz": float(best),
            "hpf_tuned": hpf[best],
            "raw_integration": hpf["0.0"],
            "structure_ssim": {
                "learned": float(np.mean(res["struct_learned"])),
                "hpf_tuned": float(np.mean(res["struct_hpf"][best])),
                "raw_integration": float(np.mean(res["struct_hpf"]["0.0"])),
            },
        }

    out = summary(rows[skip], skip)
    out["streams"] = [s.get("name", str(i)) for i, s in enumerate(streams)]
    out["learned_per_stream_seconds"] = seconds
    if gate_rows:
        out["gate"] = gate_rows
    if extra_skips:
        out["at_skip"] = {str(sk): summary(rows[sk], sk) for sk in extra_skips}
    return out


def synth_streams(noise: str, n: int, seed: int) -> list[dict]:
    cfg = SequenceConfig(width=96, height=96, num_windows=24, noise=noise, events_per_pixel=(0.35, 0.35))  # type: ignore[arg-type]
    out = []
    for i in range(n):
        seq = make_sequence(seed + i, cfg, "heldout")
        out.append({"events": seq.events, "width": 96, "height": 96, "times": seq.t_end_us, "gt": seq.gt, "C": seq.threshold,
                    "n_per": int(round(0.35 * 96 * 96))})  # fmt: skip
    return out


def _load_scene(root: Path) -> dict:
    """A simulated scene folder -> stream dict (GT event-camera frames, events, threshold)."""
    from asyncevgs.e2v.training.data3d import load_scene_stream

    s = load_scene_stream(root)
    return {"events": s.events, "width": s.width, "height": s.height, "times": s.times_us, "gt": s.gt, "C": s.threshold,
            "n_per": int(round(0.35 * s.width * s.height)), "name": s.name, "path": s.events_path}  # fmt: skip


def scene_streams(noise: str, n: int, seed: int, work: Path) -> list[dict]:
    """``tiny``-preset scenes (cached under ``work``)."""
    from asyncevgs.synth.simulate import SimConfig, simulate

    out = []
    for i in range(n):
        root = work / f"scene_{noise}_{seed + i}"
        if not (root / "gt" / "cameras.json").exists():
            simulate(SimConfig.tiny(noise=noise, seed=seed + i), root, overwrite=True, progress=False)
        out.append(_load_scene(root))
    return out


def scene3d_streams(noise: str, n_seeds: int, work: Path, regenerate: bool, first_seed: int = SEED_3D) -> tuple[list[dict], dict]:
    """Held-out 3D set: each preset of ``PRESETS_3D`` x seeds ``first_seed``.. at 160x90, 1 s, through the CLI
    (``asyncevgs simulate``). Returns the streams and the simulator's event counts / run times."""
    import subprocess

    exe = Path(sys.executable).with_name("asyncevgs")
    out, info = [], {}
    for preset in PRESETS_3D:
        for i in range(n_seeds):
            root = work / f"{preset}_{noise}_{first_seed + i}"
            if regenerate or not (root / "gt" / "cameras.json").exists():
                t = time.time()
                cmd = [str(exe), "simulate", "--preset", preset, "--width", "160", "--height", "90", "--duration", "1", "--seed", str(first_seed + i),
                       "--noise", noise, "--out", str(root), "--overwrite", "--quiet"]  # fmt: skip
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
                info[root.name] = {"simulate_s": round(time.time() - t, 1)}
            s = _load_scene(root)
            info.setdefault(root.name, {})["events"] = int(len(s["events"]))
            out.append(s)
    return out, info


def real_section(learned: E2VRunConfig) -> dict:
    """Frames of the real recordings; the learned rows are ``e2v run`` with ``learned`` (the gate's
    ratio and choice, the ensemble and fusion are kept in the rows)."""
    from PIL import Image

    from asyncevgs.e2v.run import run_e2v

    src = REPO.parent / "shared" / "data" / "real-events"
    rows, tiles = {}, []
    for f in sorted(src.glob("*.raw")):
        for method in ("learned", "hpf"):
            out = RESULTS / "e2v_real" / f"{f.stem}_{method}"
            cfg = (
                dataclasses.replace(learned, num_frames=12)
                if method == "learned"
                else E2VRunConfig("hpf", num_frames=12, progress=False)
            )
            s = run_e2v(f, out, cfg)
            meta = json.loads((out / "frames.json").read_text())
            g = meta["noise_gate"] or {}
            gate = None if method == "hpf" else {"spread_ratio": g.get("spread_ratio"), "choice": s["network"], "ensemble": meta["ensemble"],
                                                 "fusion": meta["fusion"]}  # fmt: skip
            imgs = [np.array(Image.open(out / e["file"])) for e in meta["frames"]]
            st = np.array([im.std() for im in imgs])
            sat = np.array([((im <= 1) | (im >= 254)).mean() for im in imgs])
            rows[f"{f.stem}/{method}"] = {"frames": len(imgs), "windows_per_second": s["windows_per_second"], "nan": bool(any(not np.isfinite(im).all() for im in imgs)),
                                          "min_std": float(st.min()), "max_saturated_frac": float(sat.max()), "constant_frames": int((st < 2).sum()), "gate": gate}  # fmt: skip
            pick = [imgs[i] for i in np.linspace(0, len(imgs) - 1, 4).round().astype(int)]
            tiles.append(
                np.concatenate([np.array(Image.fromarray(p).resize((320, int(320 * p.shape[0] / p.shape[1])))) for p in pick], 1)
            )
    hmax = max(t.shape[0] for t in tiles)
    sheet = np.concatenate([np.pad(t, ((0, hmax - t.shape[0] + 4), (0, 0)), constant_values=255) for t in tiles], 0)
    Image.fromarray(sheet).save(RESULTS / "e2v_real_contact.png")
    return rows


def _network_fps(model: torch.nn.Module, wins: list[Events], W: int, H: int) -> float:
    state = None
    mk = model_input_for(model, W, H)
    with torch.inference_mode():
        model(mk(wins[0], int(wins[0].t[-1])), None)  # warm-up
        t = time.perf_counter()
        for w in wins[1:]:
            _, state = model(mk(w, int(w.t[-1])), state)
    return (len(wins) - 1) / (time.perf_counter() - t)


def speed_section(model: torch.nn.Module, threads: int, clean_model: torch.nn.Module | None = None) -> dict:
    """Windows/s (keys ``*_fps``) of the general network, the clean one as run (mirror ensemble) and the filter."""
    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    res = {}
    for W, H, reps in ((320, 180, 8), (1280, 720, 3)):
        n = int(0.35 * W * H)
        wins = [
            Events(
                rng.integers(0, W, n),
                rng.integers(0, H, n),
                np.sort(rng.integers(0, 30_000, n)) + 30_000 * k,
                rng.choice([-1, 1], n),
            )
            for k in range(reps + 1)
        ]
        learned = _network_fps(model, wins, W, H)
        clean = _network_fps(clean_model, wins, W, H) if clean_model is not None else None
        f = HighPassFilter(W, H, 5.0, 0.2)
        f.update(wins[0])
        t = time.perf_counter()
        for w in wins[1:]:
            f.update(w)
            f.display(int(w.t[-1]))
        hpf = reps / (time.perf_counter() - t)
        res[f"{W}x{H}"] = {
            "learned_fps": learned,
            "learned_clean_fps": clean,
            "hpf_fps": hpf,
            "events_per_window": n,
            "threads": threads,
        }
    return res


def main(args: Args) -> int:
    RESULTS.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    if args.gate and not args.clean_weights.is_file():
        raise SystemExit(f"{args.clean_weights}: no such clean network; pass --no-gate to score --weights alone")
    learned = E2VRunConfig(method="learned", network="auto" if args.gate else "general", general_weights=args.weights,
                           clean_weights=args.clean_weights, clean_flips=args.clean_flips,
                           clean_fusion=FusionConfig(weight=args.clean_fusion), threads=args.threads, progress=False,
                           balance=BalanceConfig(mode=args.balance), precision=args.precision)  # fmt: skip
    check_config(learned)
    sections = set(args.sections.split(","))
    n_seq = 3 if args.quick else args.sequences
    n_scene = 1 if args.quick else args.scenes
    report: dict = {
        "weights": str(args.weights),
        "clean_weights": str(args.clean_weights) if args.gate else None,
        "args": {k: str(v) for k, v in vars(args).items()},
        "isa": cpu_isa(),
        "precision": resolve_precision(learned.precision),  # the network's arithmetic on this CPU
    }
    print(f"ISA {report['isa']}, network precision {report['precision']}", file=sys.stderr, flush=True)
    t0 = time.time()
    for noise in args.noise.split(","):
        if noise not in ("clean", "realistic"):
            raise SystemExit(f"--noise: unknown preset {noise!r} (clean, realistic)")
        if "synth" in sections:
            streams = synth_streams(noise, n_seq, 1000 + args.seed)
            report[f"synth_{noise}"] = evaluate_streams(streams, learned, args.skip)
            report[f"synth_{noise}"]["oracle_exact_log_hpf"] = oracle_scores(streams, args.skip)
            print(f"[{time.time() - t0:.0f} s] held-out generator, {noise}: done", file=sys.stderr, flush=True)
        if "scenes" in sections:
            streams = scene_streams(noise, n_scene, 500 + args.seed, RESULTS / "e2v_scenes")
            report[f"scenes_{noise}"] = evaluate_streams(streams, learned, args.skip)
            report[f"scenes_{noise}"]["oracle_exact_log_hpf"] = oracle_scores(streams, args.skip)
            print(f"[{time.time() - t0:.0f} s] 3D simulator tiny scenes, {noise}: done", file=sys.stderr, flush=True)
        if "scenes3d" in sections:
            streams, info = scene3d_streams(
                noise, 1 if args.quick else args.scene3d_seeds, RESULTS / "e2v_scenes3d", args.regenerate, args.scene3d_first_seed
            )
            skip3d = int(round(args.scene_skip_s * 100.0))  # GT frames are at 100 Hz
            report[f"scenes3d_{noise}"] = evaluate_streams(streams, learned, skip3d, extra_skips=(args.skip,))
            report[f"scenes3d_{noise}"]["simulator"] = info
            report[f"scenes3d_{noise}"]["oracle_exact_log_hpf"] = oracle_scores(streams, skip3d)
            del streams
            print(f"[{time.time() - t0:.0f} s] held-out 3D scenes, {noise}: done", file=sys.stderr, flush=True)
    if "real" in sections:
        report["real"] = real_section(learned)
    if "speed" in sections:
        clean = load_checkpoint(args.clean_weights) if args.gate else None
        clean = FlipEnsemble(clean) if clean is not None and args.clean_flips else clean
        report["speed"] = speed_section(load_checkpoint(args.weights), args.threads, clean)
    report["bench_seconds"] = round(time.time() - t0, 1)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(report, indent=2) + "\n")

    print(
        f"\n{'data':<22} {'learned SSIM':>12} {'hpf tuned':>10} {'(cutoff)':>9} {'raw int.':>9} {'oracle':>7} {'gap':>7} {'goal':>5} | {'MSE learned':>11} {'hpf':>8} {'raw':>8} | {'struct L/H/R':>17}"
    )
    for key, goal in GOALS.items():
        if key not in report:
            continue
        r = report[key]
        gap = r["learned"]["ssim"] - r["hpf_tuned"]["ssim"]
        oracle = f"{r['oracle_exact_log_hpf']['best']['ssim']:>7.4f}"
        print(f"{key:<22} {r['learned']['ssim']:>12.4f} {r['hpf_tuned']['ssim']:>10.4f} {r['hpf_best_cutoff_hz']:>7.1f}Hz {r['raw_integration']['ssim']:>9.4f} {oracle} {gap:>+7.3f} {'met' if gap >= goal else 'NOT':>5} | "
              f"{r['learned']['mse']:>11.5f} {r['hpf_tuned']['mse']:>8.5f} {r['raw_integration']['mse']:>8.5f} | "
              f"{r['structure_ssim']['learned']:.3f}/{r['structure_ssim']['hpf_tuned']:.3f}/{r['structure_ssim']['raw_integration']:.3f}")  # fmt: skip
    for key, goal in GOALS.items():
        if key in report:
            o = report[key]["oracle_exact_log_hpf"]
            target = report[key]["hpf_tuned"]["ssim"] + goal
            print(
                f"{key} oracle (not a method): hpf on the true log intensity at the GT frames, no events: SSIM {o['best']['ssim']:.4f} at {o['best_cutoff_hz']:g} Hz"
                f" (the goal asks for {target:.4f})"
            )
    for key in ("scenes3d_clean", "scenes3d_realistic"):
        if key in report:
            r = report[key]
            print(f"\n{key} per scene (SSIM learned / tuned hpf at {r['hpf_best_cutoff_hz']:g} Hz, E2V stage seconds):")
            gates = r.get("gate") or [None] * len(r["streams"])
            per = zip(
                r["streams"], r["learned_per_stream_ssim"], r["hpf_tuned_per_stream_ssim"], r["learned_per_stream_seconds"], gates
            )
            for name, a, b, sec, g in per:
                tag = (
                    ""
                    if g is None
                    else f"   gate: {g['choice']} ({g['spread_ratio']:.2f})"
                    + (f", general network {g['general_ssim']:.4f}" if "general_ssim" in g else "")
                    + (f", clean unblended {g['clean_unfused_ssim']:.4f}" if "clean_unfused_ssim" in g else "")
                )
                print(f"  {name:<28} {a:.4f} / {b:.4f}  {sec:6.1f} s{tag}")
    for key in GOALS:
        if "gate" in report.get(key, {}):
            ch = [g["choice"] for g in report[key]["gate"]]
            print(f"noise gate, {key}: {ch.count('clean')} of {len(ch)} streams to the clean network")
    if "real" in report:
        print("\nreal recordings: frames, min std, max saturated fraction, constant frames, windows/s")
        for k, v in report["real"].items():
            print(
                f"  {k:<40} {v['frames']:>3} {v['min_std']:>7.1f} {v['max_saturated_frac']:>6.3f} {v['constant_frames']:>3} {v['windows_per_second']:>7.1f}"
            )
    if "speed" in report:
        print("\nspeed (windows/s, voxel grid + model, %d threads):" % args.threads)
        for k, v in report["speed"].items():
            cl = f"   clean network (as run) {v['learned_clean_fps']:>7.2f}" if v.get("learned_clean_fps") else ""
            print(
                f"  {k:<10} learned (general) {v['learned_fps']:>8.2f}{cl}   hpf {v['hpf_fps']:>8.2f}   ({v['events_per_window']} events/window)"
            )
    print(f"\nwrote {RESULTS / (args.name + '.json')} ({report['bench_seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args)))
