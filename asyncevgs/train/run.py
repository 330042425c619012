"""``asyncevgs train``: a run folder from a scene folder and a poses folder.

::

    RUN/
      config.json        the resolved TrainConfig (a resume must match it)
      checkpoint.pt      kill-safe state: model, optimisers, strategy, MLP, RNG states, step
      splats.ckpt        the trained Gaussians (params, SH degree, method) for eval and Stage 2
      stage1.ckpt        deblurgs only: the same, as Stage 2's frozen colour reference G_ref
      point_cloud.ply    standard 3DGS PLY (gsplat's exporter)
      cameras.json       the cameras trained with (unrefined for 3dgs / deblurgs)
      log.jsonl, tb/     losses, Gaussian count, learning rate, timings (JSON lines + TensorBoard)
      renders/           a few training views rendered sharp (eval renders the test views)
      summary.json       steps, skipped steps, train seconds, timings, Gaussian count

Training reads the poses folder and the RGB files it names, nothing else of the scene (no
``gt/``, no ``rgb_test/``). Checkpoints are written every ``checkpoint_every`` steps and on
SIGINT / SIGTERM (then :class:`Interrupted` is raised).
"""

from __future__ import annotations

import json
import shutil
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from asyncevgs.errors import AsyncEvGSError, InputError
from asyncevgs.fileio import atomic_path, write_image, write_json
from asyncevgs.scene import read_json
from asyncevgs.train import checkpoint as ckpt
from asyncevgs.train.config import TrainConfig, from_json
from asyncevgs.train.views import Views, load_views


class Interrupted(AsyncEvGSError):
    """Training stopped by SIGINT / SIGTERM after writing a checkpoint; ``--resume`` continues."""

    exit_code = 130


def prepare_run_dir(run: Path, cfg: TrainConfig, resume: bool, overwrite: bool) -> bool:
    """Create or check RUN; returns True when a checkpoint is to be resumed."""
    if resume and overwrite:
        raise InputError("--resume and --overwrite exclude each other", run)
    if run.exists() and not run.is_dir():
        raise InputError("exists and is not a folder", run)
    non_empty = run.is_dir() and any(run.iterdir())
    if resume:
        if not (run / "checkpoint.pt").is_file():
            raise InputError("nothing to resume: no checkpoint.pt", run)
        old = from_json(read_json(run / "config.json")).to_json()
        new = cfg.to_json()
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        if diff:
            raise InputError(f"--resume needs the options of the original run; these differ: {', '.join(diff)}", run)
        return True
    if non_empty and not overwrite:
        raise InputError("run folder exists (pass --resume to continue it or --overwrite to replace it)", run)
    if non_empty:
        shutil.rmtree(run)
    run.mkdir(parents=True, exist_ok=True)
    write_json(run / "config.json", cfg.to_json())
    return False


def load_training_data(scene_dir: Path, poses_dir: Path, cfg: TrainConfig) -> tuple[Views, np.ndarray, np.ndarray, list[dict]]:
    """The RGB training views and the initial points (confidence-filtered) of a poses folder."""
    from asyncevgs.poses.folder import load_poses
    from asyncevgs.poses.ply import read_points_ply

    scene_dir = Path(scene_dir).resolve()
    if not scene_dir.is_dir():
        raise InputError("scene folder does not exist", scene_dir)
    poses = load_poses(poses_dir, scene_dir)
    frames = poses.rgb_frames()
    views = load_views(frames, [poses.image_path(f, scene_dir) for f in frames], cfg.max_width)
    pc = read_points_ply(poses.points_path)
    keep = np.flatnonzero(pc.confidence >= cfg.init_min_confidence)
    if cfg.init_max_points and len(keep) > cfg.init_max_points:
        keep = keep[np.argsort(-pc.confidence[keep], kind="stable")[: cfg.init_max_points]]
    if len(keep) == 0:
        raise InputError(f"no point has confidence >= {cfg.init_min_confidence}", poses.points_path)
    return views, pc.xyz[keep], pc.rgb[keep].astype(np.float32) / 255.0, frames


def splats_payload(trainer) -> dict[str, Any]:
    return {"params": {k: v.detach().cpu().clone() for k, v in trainer.params.items()},
            "sh_degree": trainer.cfg.sh_degree, "method": trainer.cfg.method, "step": trainer.step,
            "scene_scale": trainer.scale}


def export_ply(path: Path, params: dict[str, torch.Tensor]) -> None:
    """Standard 3DGS PLY (INRIA layout: log scales, logit opacities, f_dc, f_rest) via gsplat's exporter."""
    from gsplat.exporter import export_splats

    with atomic_path(path) as tmp:
        export_splats(params["means"], params["scales"], params["quats"], params["opacities"], params["sh0"],
                      params["shN"], format="ply", save_to=str(tmp))


def _trim_log(path: Path, step: int) -> None:
    """Keep the log lines of steps before ``step`` (a resumed run writes the rest again)."""
    if not path.exists():
        return
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln).get("step", 0) < step]
    with atomic_path(path) as tmp:
        tmp.write_text("".join(ln + "\n" for ln in lines))


def train_run(scene_dir: str | Path, poses_dir: str | Path, run_dir: str | Path, cfg: TrainConfig, *,
              resume: bool = False, overwrite: bool = False, stop_at: int | None = None,
              progress: bool = True, tensorboard: bool = True, on_step=None) -> dict[str, Any]:
    """Train ``cfg.method`` and write RUN (layout above); returns summary.json's content.

    ``stop_at`` (``--max-steps``) ends the run after that many steps of the schedule, which is not
    rescaled. ``on_step(trainer)`` is called after every step (tests use it to simulate kills)."""
    from tqdm import tqdm

    from asyncevgs.train.trainer import Trainer

    run = Path(run_dir).resolve()
    scene_dir, poses_dir = Path(scene_dir).resolve(), Path(poses_dir).resolve()
    if run == scene_dir or run.is_relative_to(scene_dir):
        raise InputError("the run folder must lie outside the scene folder (inputs are never written)", run)
    torch.set_num_threads(cfg.threads)
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise InputError("device 'cuda' asked for but no CUDA GPU is available (use --device cpu)")
    views, xyz, rgb, frames = load_training_data(scene_dir, poses_dir, cfg)
    resuming = prepare_run_dir(run, cfg, resume, overwrite)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    trainer = Trainer(cfg, views, xyz, rgb)
    prior_seconds = 0.0
    if resuming:
        state = ckpt.load(run / "checkpoint.pt")
        trainer.load_state_dict(state["trainer"])
        ckpt.set_rng_state(state["rng"])
        prior_seconds = float(state.get("train_seconds", 0.0))
    stop = cfg.max_steps if stop_at is None else min(int(stop_at), cfg.max_steps)
    _trim_log(run / "log.jsonl", trainer.step)
    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run / "tb"), purge_step=trainer.step if resuming else None)

    def save_checkpoint(seconds: float) -> None:
        ckpt.save(run / "checkpoint.pt", {"trainer": trainer.state_dict(), "rng": ckpt.rng_state(),
                                         "train_seconds": seconds, "config": cfg.to_json()})

    flag: dict[str, int] = {}
    handlers = {}

    def on_signal(signum, _frame):
        flag["signal"] = signum

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            handlers[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread: no handlers, periodic checkpoints only
            pass
    t_start = time.perf_counter()
    bar = tqdm(total=stop, initial=trainer.step, desc=f"train {cfg.method}", disable=not progress, dynamic_ncols=True)
    try:
        with open(run / "log.jsonl", "a") as log:
            while trainer.step < stop:
                out = trainer.train_step()
                step = trainer.step  # steps done
                if step % cfg.log_every == 0 or step == stop:
                    rec = {"step": step, **out, "num_gaussians": trainer.num_gaussians, "skipped_total": trainer.skipped,
                           "lr_means": trainer.optimizers["means"].param_groups[0]["lr"],
                           "seconds": round(prior_seconds + time.perf_counter() - t_start, 3)}
                    log.write(json.dumps(rec) + "\n")
                    log.flush()
                    if writer is not None:
                        for k, v in out.items():
                            writer.add_scalar(f"loss/{k}" if k != "skipped" else "train/skipped", v, step)
                        writer.add_scalar("train/num_gaussians", trainer.num_gaussians, step)
                    bar.set_postfix(loss=f"{out['loss']:.4f}", gaussians=trainer.num_gaussians, skipped=trainer.skipped)
                bar.update(1)
                if on_step is not None:
                    on_step(trainer)
                if step % cfg.checkpoint_every == 0 or "signal" in flag:
                    save_checkpoint(prior_seconds + time.perf_counter() - t_start)
                if "signal" in flag:
                    raise Interrupted(f"stopped by signal {flag['signal']} at step {step}; checkpoint written to "
                                      f"{run / 'checkpoint.pt'} (continue with --resume)")
    finally:
        bar.close()
        if writer is not None:
            writer.close()
        for sig, h in handlers.items():
            signal.signal(sig, h)
    seconds = prior_seconds + time.perf_counter() - t_start
    save_checkpoint(seconds)
    return finish_run(run, trainer, frames, seconds, stop)


def finish_run(run: Path, trainer, frames: list[dict], seconds: float, stop: int) -> dict[str, Any]:
    """Write splats, PLY, cameras, training renders and summary.json."""
    cfg = trainer.cfg
    payload = splats_payload(trainer)
    ckpt.save(run / "splats.ckpt", payload)
    if cfg.method == "deblurgs":
        ckpt.save(run / "stage1.ckpt", payload)
    export_ply(run / "point_cloud.ply", payload["params"])
    write_json(run / "cameras.json", frames)
    v = trainer.views
    with torch.no_grad():
        for i in np.linspace(0, len(v) - 1, min(cfg.num_train_renders, len(v))).round().astype(int):
            img, _ = trainer.render(v.viewmats[i], v.Ks[i], v.width, v.height)
            u8 = (img[0].clamp(0, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)
            write_image(run / "renders" / f"{v.names[i].replace('/', '_')}.png", u8)
    t = trainer.timing
    n = max(t["steps"], 1)
    summary = {
        "method": cfg.method, "preset": cfg.preset, "steps": trainer.step, "max_steps": cfg.max_steps,
        "complete": trainer.step >= cfg.max_steps, "stopped_at": stop, "skipped_steps": trainer.skipped,
        "train_seconds": round(seconds, 2), "num_gaussians": trainer.num_gaussians,
        "resolution": [v.width, v.height], "downscale": v.factor, "views": len(v),
        "ms_per_step": round(1e3 * t["total"] / n, 2), "render_forward_ms_per_step": round(1e3 * t["render"] / n, 2),
        "backward_ms_per_step": round(1e3 * t["backward"] / n, 2), "scene_scale": trainer.scale,
    }
    write_json(run / "summary.json", summary)
    return summary
