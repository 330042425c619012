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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from asyncevgs.errors import AsyncEvGSError, InputError
from asyncevgs.fileio import atomic_path, write_image, write_json
from asyncevgs.scene import read_json
from asyncevgs.train import checkpoint as ckpt
from asyncevgs.train.config import TrainConfig, from_json, has_stage1, is_event_method
from asyncevgs.train.views import Views, load_views


class Interrupted(AsyncEvGSError):
    """Training stopped by SIGINT / SIGTERM after writing a checkpoint; ``--resume`` continues."""

    exit_code = 130


def prepare_run_dir(run: Path, cfg: TrainConfig, resume: bool, overwrite: bool, need_checkpoint: bool = True) -> bool:
    """Create or check RUN; returns True when a checkpoint is to be resumed (``need_checkpoint=False``:
    when RUN was started, for runs whose first stage writes no checkpoint.pt in RUN)."""
    if resume and overwrite:
        raise InputError("--resume and --overwrite exclude each other", run)
    if run.exists() and not run.is_dir():
        raise InputError("exists and is not a folder", run)
    non_empty = run.is_dir() and any(run.iterdir())
    if resume:
        if not (run / ("checkpoint.pt" if need_checkpoint else "config.json")).is_file():
            raise InputError(f"nothing to resume: no {'checkpoint.pt' if need_checkpoint else 'config.json'}", run)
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
    return {
        "params": {k: v.detach().cpu().clone() for k, v in trainer.params.items()},
        "sh_degree": trainer.cfg.sh_degree,
        "method": trainer.cfg.method,
        "step": trainer.step,
        "scene_scale": trainer.scale,
    }


def export_ply(path: Path, params: dict[str, torch.Tensor]) -> None:
    """Standard 3DGS PLY (INRIA layout: log scales, logit opacities, f_dc, f_rest) via gsplat's exporter."""
    from gsplat.exporter import export_splats

    with atomic_path(path) as tmp:
        export_splats(
            params["means"],
            params["scales"],
            params["quats"],
            params["opacities"],
            params["sh0"],
            params["shN"],
            format="ply",
            save_to=str(tmp),
        )


def _trim_log(path: Path, step: int) -> None:
    """Keep the log lines of steps before ``step`` (a resumed run writes the rest again)."""
    if not path.exists():
        return
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln).get("step", 0) < step]
    with atomic_path(path) as tmp:
        tmp.write_text("".join(ln + "\n" for ln in lines))


def make_trainer(
    cfg: TrainConfig,
    training: tuple[Views, np.ndarray, np.ndarray, list[dict]],
    data: EventData | None,
    cache_dir: Path,
    g_ref: dict[str, Any] | None = None,
):
    """The trainer of ``cfg.method`` over loaded inputs (:func:`load_training_data`, and for the event
    methods :func:`load_event_data`): :class:`Trainer` for 3dgs / deblurgs, :class:`EventTrainer` (event
    views, their counts from the scene's event file) otherwise."""
    from asyncevgs.train.trainer import Trainer

    views, xyz, rgb, frames = training
    if data is None:
        return Trainer(cfg, views, xyz, rgb), frames
    from asyncevgs.train.event_views import attach_counts
    from asyncevgs.train.stage2 import EventTrainer

    attach_counts(data.views, data.event_file, data.width, data.height, cache_dir)
    trainer = EventTrainer(cfg, views, xyz, rgb, data.views, g_ref, data.contrast)
    return trainer, frames + data.frames


@dataclass
class EventData:
    """What the event methods read besides the RGB views (checked before any training starts)."""

    views: Any  # EventViews
    frames: list[dict]  # their cameras.json entries, in the views' (time) order
    event_file: Path
    width: int  # the event sensor's size
    height: int
    contrast: float | None  # scene.json's contrast threshold


def load_event_data(scene_dir: Path, poses_dir: Path, cfg: TrainConfig) -> EventData:
    """The event views of a poses folder and the scene's event file and sensor size, validated."""
    from asyncevgs.events.size import scene_sensor_size
    from asyncevgs.poses.folder import load_poses
    from asyncevgs.scene import load_scene
    from asyncevgs.train.event_views import load_event_views

    poses = load_poses(poses_dir, scene_dir)
    ev_frames = poses.event_frames()
    events = load_event_views(ev_frames, [poses.image_path(f, scene_dir) for f in ev_frames], cfg.max_width)
    scene = load_scene(scene_dir)
    if scene.events is None:
        raise InputError(f"{cfg.method} needs the scene's event file (events.<ext>) for the event counts", scene_dir)
    size = scene_sensor_size(scene)
    if size is None or events.sensor != (size.width, size.height):
        raise InputError(
            f"cameras.json's event views are {events.sensor[0]}x{events.sensor[1]} but the event sensor "
            f"is {size.width}x{size.height} ({size.source})"
            if size
            else "event sensor size unknown",
            poses.root / "cameras.json",
        )
    by_name = {f["name"]: f for f in ev_frames}
    return EventData(events, [by_name[n] for n in events.names], scene.events, size.width, size.height, scene.contrast_threshold)


def train_run(
    scene_dir: str | Path,
    poses_dir: str | Path,
    run_dir: str | Path,
    cfg: TrainConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    stop_at: int | None = None,
    progress: bool = True,
    tensorboard: bool = True,
    on_step=None,
    stage1: str | Path | None = None,
    cache_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Train ``cfg.method`` and write RUN (layout above); returns summary.json's content.

    ``stop_at`` (``--max-steps``) ends the run after that many steps of the schedule, which is not
    rescaled (for ``ours``: of Stage 1 + Stage 2, split in their schedules' proportion).
    ``stage1`` (ours): a run folder whose ``stage1.ckpt`` is reused as G_ref instead of training
    Stage 1. ``cache_dir``: where event counts are cached (default RUN/cache). ``on_step(trainer)``
    is called after every step (tests use it to simulate kills)."""
    run = Path(run_dir).resolve()
    scene_dir, poses_dir = Path(scene_dir).resolve(), Path(poses_dir).resolve()
    if run == scene_dir or run.is_relative_to(scene_dir):
        raise InputError("the run folder must lie outside the scene folder (inputs are never written)", run)
    torch.set_num_threads(cfg.threads)
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise InputError("device 'cuda' asked for but no CUDA GPU is available (use --device cpu)")
    if stage1 is not None and not has_stage1(cfg.method):
        raise InputError(f"--stage1 is for ours and its ablations, not {cfg.method}")
    # every input is checked before RUN is touched (and before a Stage 1 trains for minutes)
    training = load_training_data(scene_dir, poses_dir, cfg)
    events = load_event_data(scene_dir, poses_dir, cfg) if is_event_method(cfg.method) else None
    if stage1 is not None:
        check_stage1_source(Path(stage1), poses_dir, cfg)
    g_ref, extra = None, {}
    if has_stage1(cfg.method):
        resuming = prepare_run_dir(run, cfg, resume, overwrite, need_checkpoint=False)
        s1_stop, s2_stop = split_steps(cfg, stop_at, reuse=stage1 is not None)
        g_ref, extra = _stage1(scene_dir, poses_dir, run, cfg, s1_stop, stage1, progress, tensorboard, on_step)
        resuming = (run / "checkpoint.pt").is_file()
        stop_at = s2_stop
    else:
        resuming = prepare_run_dir(run, cfg, resume, overwrite)
    cache = Path(cache_dir) if cache_dir is not None else run / "cache"
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    trainer, frames = make_trainer(cfg, training, events, cache, g_ref)
    prior_seconds = 0.0
    if resuming:
        state = ckpt.load(run / "checkpoint.pt")
        trainer.load_state_dict(state["trainer"])
        ckpt.set_rng_state(state["rng"])
        prior_seconds = float(state.get("train_seconds", 0.0))
    stop = cfg.max_steps if stop_at is None else min(int(stop_at), cfg.max_steps)
    seconds = _loop(run, trainer, cfg, stop, resuming, prior_seconds, progress, tensorboard, on_step)
    extra["poses_dir"] = str(poses_dir)
    return finish_run(run, trainer, frames, seconds, stop, extra)


def split_steps(cfg: TrainConfig, stop_at: int | None, reuse: bool = False) -> tuple[int, int | None]:
    """(Stage 1 steps, Stage 2 stop) of ``ours``: ``stop_at`` caps the total, each stage keeps its share
    (all of it goes to Stage 2 when Stage 1 is reused)."""
    s1, s2 = cfg.stage2.stage1_steps, cfg.max_steps
    if stop_at is None:
        return s1, None
    if reuse:
        return s1, int(stop_at)
    n1 = min(s1, int(round(int(stop_at) * s1 / (s1 + s2))))
    return n1, max(int(stop_at) - n1, 0)


def check_stage1_source(src: Path, poses_dir: Path, cfg: TrainConfig) -> None:
    """A run folder whose stage1.ckpt may serve as G_ref: finished, on the same poses folder (its
    resolution does not matter: Gaussians render at any size)."""
    src = src.resolve()
    for need in ("stage1.ckpt", "summary.json", "config.json"):
        if not (src / need).is_file():
            raise InputError(f"--stage1: no {need} (train deblurgs or ours there first, to the end)", src)
    summ = read_json(src / "summary.json")
    if summ.get("method", "").startswith("ours"):
        summ = {**summ, "complete": summ.get("stage1_complete", summ.get("complete"))}
    if not summ.get("complete"):
        raise InputError("--stage1: that run's Stage 1 did not finish (resume it first)", src)
    if summ.get("poses_dir") not in (None, str(poses_dir)):
        raise InputError(f"--stage1: that run trained on another poses folder ({summ['poses_dir']})", src)


def _stage1(
    scene_dir: Path,
    poses_dir: Path,
    run: Path,
    cfg: TrainConfig,
    stop: int,
    source: Path | None,
    progress: bool,
    tensorboard: bool,
    on_step=None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """G_ref for ``ours``: reused from ``source`` (copied to RUN/stage1.ckpt), or trained in RUN/stage1/ (a
    deblurgs run folder, resumed where it stopped; copied to RUN/stage1.ckpt once it is complete)."""
    from asyncevgs.train.config import stage1_config

    dst = run / "stage1.ckpt"
    info: dict[str, Any] = {}
    if source is not None:
        src = Path(source).resolve() / "stage1.ckpt"
        ckpt.save(dst, ckpt.load(src))
        info = {"stage1_source": str(src), "stage1_complete": True}
        path = dst
    else:
        sub = run / "stage1"
        done = dst.is_file() and (sub / "summary.json").is_file() and read_json(sub / "summary.json").get("complete")
        if not done:
            started = (sub / "checkpoint.pt").is_file()
            s = train_run(
                scene_dir,
                poses_dir,
                sub,
                stage1_config(cfg),
                resume=started,
                overwrite=not started,
                stop_at=stop,
                progress=progress,
                tensorboard=tensorboard,
                on_step=on_step,
            )
            if s["complete"]:
                ckpt.save(dst, ckpt.load(sub / "stage1.ckpt"))
        s = read_json(sub / "summary.json")
        info = {
            "stage1_source": "RUN/stage1",
            "stage1_complete": bool(s["complete"]),
            "stage1_steps": s["steps"],
            "stage1_seconds": s["train_seconds"],
        }
        path = dst if s["complete"] else sub / "stage1.ckpt"  # a cut Stage 1 (--max-steps) serves until resumed
    p = ckpt.load(path)
    info.setdefault("stage1_steps", int(p.get("step", 0)))
    return {"params": {k: v.detach() for k, v in p["params"].items()}, "sh_degree": int(p["sh_degree"])}, info


def _loop(
    run: Path,
    trainer,
    cfg: TrainConfig,
    stop: int,
    resuming: bool,
    prior_seconds: float,
    progress: bool,
    tensorboard: bool,
    on_step,
) -> float:
    """Steps until ``stop``: log, checkpoint, signals; returns the run's training seconds."""
    from tqdm import tqdm

    _trim_log(run / "log.jsonl", trainer.step)
    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run / "tb"), purge_step=trainer.step if resuming else None)

    def save_checkpoint(seconds: float) -> None:
        ckpt.save(
            run / "checkpoint.pt",
            {"trainer": trainer.state_dict(), "rng": ckpt.rng_state(), "train_seconds": seconds, "config": cfg.to_json()},
        )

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
                    rec = {
                        "step": step,
                        **out,
                        "num_gaussians": trainer.num_gaussians,
                        "skipped_total": trainer.skipped,
                        "lr_means": trainer.optimizers["means"].param_groups[0]["lr"],
                        "seconds": round(prior_seconds + time.perf_counter() - t_start, 3),
                    }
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
                    raise Interrupted(
                        f"stopped by signal {flag['signal']} at step {step}; checkpoint written to "
                        f"{run / 'checkpoint.pt'} (continue with --resume)"
                    )
    finally:
        bar.close()
        if writer is not None:
            writer.close()
        for sig, h in handlers.items():
            signal.signal(sig, h)
    seconds = prior_seconds + time.perf_counter() - t_start
    save_checkpoint(seconds)
    return seconds


def trained_cameras(trainer, frames: list[dict]) -> list[dict]:
    """cameras.json as trained: the input frames, with refined ``camera_from_world`` where poses were
    refined (and ``refined: true``)."""
    refine = getattr(trainer, "pose_opt", None) is not None
    if not refine:
        return frames
    rgb, ev = trainer.refined_viewmats()
    mats = torch.cat([rgb, ev]).double().cpu().numpy()
    assert len(mats) == len(frames)
    return [{**f, "camera_from_world": m.tolist(), "refined": True} for f, m in zip(frames, mats)]


def finish_run(
    run: Path, trainer, frames: list[dict], seconds: float, stop: int, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write splats, PLY, cameras, training renders and summary.json."""
    cfg = trainer.cfg
    payload = splats_payload(trainer)
    ckpt.save(run / "splats.ckpt", payload)
    if cfg.method == "deblurgs":
        ckpt.save(run / "stage1.ckpt", payload)
    export_ply(run / "point_cloud.ply", payload["params"])
    write_json(run / "cameras.json", trained_cameras(trainer, frames))
    v = trainer.views
    with torch.no_grad():
        for i in np.linspace(0, len(v) - 1, min(cfg.num_train_renders, len(v))).round().astype(int):
            img, _ = trainer.render(trainer.rgb_viewmat(int(i)), v.Ks[i], v.width, v.height)
            u8 = (img[0].clamp(0, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)
            write_image(run / "renders" / f"{v.names[i].replace('/', '_')}.png", u8)
    t = trainer.timing
    n = max(t["steps"], 1)
    summary = {
        "method": cfg.method,
        "preset": cfg.preset,
        "steps": trainer.step,
        "max_steps": cfg.max_steps,
        "complete": trainer.step >= cfg.max_steps,
        "stopped_at": stop,
        "skipped_steps": trainer.skipped,
        "train_seconds": round(seconds, 2),
        "num_gaussians": trainer.num_gaussians,
        "resolution": [v.width, v.height],
        "downscale": v.factor,
        "views": len(v),
        "ms_per_step": round(1e3 * t["total"] / n, 2),
        "render_forward_ms_per_step": round(1e3 * t["render"] / n, 2),
        "backward_ms_per_step": round(1e3 * t["backward"] / n, 2),
        "scene_scale": trainer.scale,
    }
    if hasattr(trainer, "events"):
        summary.update(
            event_views=len(trainer.events),
            event_resolution=[trainer.events.width, trainer.events.height],
            loss_weights=trainer.weights,
            contrast=float(trainer.contrast.detach()),
            pose_opt=trainer.pose_opt is not None,
        )
        if trainer.pose_opt is not None:
            d = trainer.pose_opt.embeds.weight.detach()
            summary["pose_delta_max"] = {
                "translation": float(d[:, :3].norm(dim=1).max()),
                "rotation6d": float(d[:, 3:].norm(dim=1).max()),
            }
    summary.update(extra or {})
    if "stage1_complete" in summary:  # ours: complete when both stages are
        summary["stage2_complete"] = summary["complete"]
        summary["complete"] = bool(summary["complete"] and summary["stage1_complete"])
    if isinstance(summary.get("stage1_seconds"), (int, float)):  # ours, Stage 1 trained in RUN/stage1
        summary["stage2_seconds"] = summary["train_seconds"]
        summary["train_seconds"] = round(summary["train_seconds"] + summary["stage1_seconds"], 2)
    write_json(run / "summary.json", summary)
    return summary
