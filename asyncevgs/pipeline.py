"""``asyncevgs run``: one command from a scene folder to splats, cameras and metrics.

::

    DIR/
      e2v/           an 'e2v run' folder (event frames, frames.json)
      poses/         a poses folder (cameras.json, event_frames/, points.ply, report.json)
      train/         a run folder ('asyncevgs train'); eval adds metrics.json and eval/ there
      metrics.json   the same metrics as train/metrics.json (only where the scene has rgb_test/ and gt/)
      pipeline.json  per stage: its input hash, state (ran / skipped / reused / failed), seconds, a short result

A stage is skipped when its output is complete and the hash of its inputs is the one recorded when
it last ran: the hash covers the content of the files it reads (SHA-256 of the RGB frames, the event
file, scene.json, gt/ for eval) and its configuration, and chains the previous stage's hash, so a
changed input reruns its stage and everything after it. Timestamps are not trusted. e2v and poses
write into a temporary sibling that replaces their folder only when complete; a killed ``train``
resumes from its last checkpoint when its inputs are unchanged.

``run_pipeline(..., reuse=SIBLING)`` takes e2v/ and poses/ from another run folder (another method
on the same scene, as ``asyncevgs bench`` does) instead of computing them, but only where SIBLING's
pipeline.json records that stage as complete with exactly the input hash this run computes (file
contents and options, so the same scene content and e2v / pose settings); the files are hard-linked
(copied across disks) and the stage's state is ``reused``. ``until="poses"`` stops after the poses
stage (bench prepares a scene's shared stages first, then trains its methods in parallel).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import tyro

from asyncevgs.e2v import schedule
from asyncevgs.errors import InputError
from asyncevgs.fileio import staged_folder, write_json
from asyncevgs.scene import read_json

STAGES = ("e2v", "poses", "train", "eval")
DONE = ("ran", "skipped", "reused")  # recorded states of a stage whose output was complete


@dataclass
class PipelineConfig:
    """What ``asyncevgs run`` does; every field enters the hashes of the stages that use it."""

    method: str = "ours"  # training method (asyncevgs train --method)
    preset: str = "cpu"  # training preset
    pose_backend: str = "auto"  # asyncevgs poses --backend (auto: rig, falling back to colmap)
    event_frames: int = 0  # E2V frames to write (0: twice the scene's RGB frames)
    e2v_method: str = "learned"  # e2v run --method (learned or hpf)
    e2v_fine_windows: int | None = schedule.FINE_WINDOWS  # e2v run --fine-windows (None: every window, slower)
    e2v_balance: str = "auto"  # e2v run --balance (auto | on | off: the per-pixel polarity balance)
    e2v_precision: str = (
        "auto"  # e2v run --precision: auto (int8 on x86 with AVX2, else bf16 where native, else fp32), fp32, bf16, int8
    )
    max_steps: int | None = None  # cap on the training steps (asyncevgs train --max-steps)
    seed: int = 0


def file_sha256(path: Path, chunk: int = 1 << 22) -> str:
    """SHA-256 of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def tree_sha256(paths: list[Path], root: Path) -> str:
    """One SHA-256 over files (their paths relative to ``root`` and their content), in sorted order."""
    h = hashlib.sha256()
    for p in sorted(paths):
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + file_sha256(p).encode())
    return h.hexdigest()


def _gt_files(scene_dir: Path) -> list[Path]:
    p = scene_dir / "gt" / "cameras.json"
    return [p] if p.is_file() else []


def _hash(*parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


class Pipeline:
    """The stages of one ``run`` folder and their recorded states (``pipeline.json``)."""

    def __init__(self, out: Path):
        self.out = out
        self.path = out / "pipeline.json"
        self.record: dict[str, Any] = {}
        if self.path.is_file():
            try:
                self.record = json.loads(self.path.read_text()).get("stages", {})
            except (OSError, ValueError):
                self.record = {}
        self.states: list[dict[str, Any]] = []
        self.previous: dict[str, Any] = {}

    def stage(
        self,
        name: str,
        inputs: str,
        complete: Callable[[Path], bool],
        fn: Callable[[], str],
        progress: bool = True,
        reuse: Path | None = None,
    ) -> str:
        """Run ``fn`` (returns a one-line result) unless the stage is complete with these inputs.

        ``complete(run_folder)`` says whether a run folder holds the stage's output. With ``reuse`` (a
        sibling run folder whose record has this stage complete with the same inputs), its output folder
        ``reuse/name`` is linked in instead of running ``fn``."""
        old = self.record.get(name, {})
        if old.get("inputs") == inputs and old.get("state") in DONE and complete(self.out):
            st = {"name": name, "state": "skipped", "seconds": 0.0, "inputs": inputs, "result": old.get("result", "")}
            self.states.append(st)
            self.record[name] = {**old, "state": "skipped"}
            self._save()
            if progress:
                print(f"== {name}: skipped (inputs unchanged, output complete)", flush=True)
            return inputs
        donor = _sibling_record(reuse, name, inputs, complete) if reuse is not None else None
        if donor is not None:
            t0 = time.perf_counter()
            with staged_folder(self.out / name) as tmp:
                shutil.copytree(reuse / name, tmp, dirs_exist_ok=True, copy_function=_link_or_copy)
            result = f"reused {reuse / name} (same inputs): {donor.get('result', '')}"
            sec = round(time.perf_counter() - t0, 2)
            self.record[name] = {"inputs": inputs, "state": "reused", "seconds": sec, "result": result}
            self.states.append({"name": name, "state": "reused", "seconds": sec, "inputs": inputs, "result": result})
            self._save()
            if progress:
                print(f"== {name}: reused from {reuse} (same inputs)", flush=True)
            return inputs
        if progress:
            print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        self.previous = old  # what the stage's last try recorded (a killed train resumes from it)
        self.record[name] = {"inputs": inputs, "state": "running"}
        self._save()
        try:
            result = fn()
        except BaseException:
            self.record[name] = {"inputs": inputs, "state": "failed", "seconds": round(time.perf_counter() - t0, 2)}
            self.states.append({"name": name, "state": "failed", "seconds": self.record[name]["seconds"]})
            self._save()
            raise
        sec = round(time.perf_counter() - t0, 2)
        self.record[name] = {"inputs": inputs, "state": "ran", "seconds": sec, "result": result}
        self.states.append({"name": name, "state": "ran", "seconds": sec, "inputs": inputs, "result": result})
        self._save()
        return inputs

    def _save(self) -> None:
        write_json(self.path, {"stages": self.record})


def _sibling_record(sibling: Path, name: str, inputs: str, complete: Callable[[Path], bool]) -> dict | None:
    """``sibling``'s record of stage ``name`` where it is complete with exactly ``inputs``, else None."""
    try:
        rec = json.loads((sibling / "pipeline.json").read_text()).get("stages", {}).get(name, {})
    except (OSError, ValueError, AttributeError):
        return None
    ok = isinstance(rec, dict) and rec.get("inputs") == inputs and rec.get("state") in DONE and complete(sibling)
    return rec if ok else None


def _link_or_copy(src: str, dst: str) -> None:
    """Hard-link ``src`` to ``dst`` (outputs are only ever replaced, never edited in place), else copy."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def run_pipeline(
    scene_dir: str | Path,
    out: str | Path,
    cfg: PipelineConfig = PipelineConfig(),
    *,
    progress: bool = True,
    overwrite: bool = False,
    reuse: str | Path | None = None,
    until: Literal["poses"] | None = None,
) -> dict[str, Any]:
    """e2v -> poses -> train -> eval into ``out`` (layout above); returns a summary
    ({"stages": [...], "metrics": ... or None, "eval_skipped": reason or None}).

    ``reuse``: a sibling run folder whose e2v/ and poses/ are taken where their input hashes equal
    this run's (else they are computed as usual). ``until="poses"``: stop after the poses stage."""
    from asyncevgs.scene import load_scene
    from asyncevgs.train.config import METHODS

    scene_dir, out = Path(scene_dir).resolve(), Path(out).resolve()
    scene = load_scene(scene_dir)
    if cfg.method not in METHODS:
        raise InputError(f"unknown method {cfg.method!r} (known: {', '.join(METHODS)})")
    if out == scene_dir or out.is_relative_to(scene_dir):
        raise InputError("the output folder must lie outside the scene folder (inputs are never written)", out)
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder", out)
    if out.is_dir() and any(out.iterdir()) and not (out / "pipeline.json").is_file() and not overwrite:
        raise InputError("exists, is not empty and is not an 'asyncevgs run' folder (pass --overwrite)", out)
    if until not in (None, "poses"):
        raise InputError(f"run_pipeline: until must be None or 'poses', got {until!r}")
    sibling = None if reuse is None else Path(reuse).resolve()
    if sibling is not None and sibling == out:
        sibling = None  # its own stages are skipped by the usual rule
    if overwrite and out.is_dir():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    if scene.events is None:
        raise InputError("scene folder has no events.<ext> file", scene_dir)
    pipe = Pipeline(out)
    n_frames = cfg.event_frames or 2 * len(scene.rgb)
    meta = scene_dir / "scene.json"
    h_rgb = tree_sha256(scene.rgb, scene_dir)
    h_meta = file_sha256(meta) if meta.is_file() else None
    from asyncevgs.e2v.balance import BalanceConfig
    from asyncevgs.e2v.run import E2VRunConfig, run_e2v

    ecfg = E2VRunConfig(
        method=cfg.e2v_method,
        num_frames=n_frames,
        fine_windows=cfg.e2v_fine_windows,
        balance=BalanceConfig(mode=cfg.e2v_balance),
        precision=cfg.e2v_precision,
        progress=progress,
    )
    # the resolved config, as for training: a changed E2V default (its schedule, say) reruns the stage
    h_e2v = _hash("e2v", file_sha256(scene.events), h_meta, ecfg.to_json())

    def e2v() -> str:
        with staged_folder(out / "e2v") as tmp:
            r = run_e2v(scene_dir, tmp, ecfg)
        return f"{r['num_frames']} frames ({r.get('network') or r['method']}), {r['seconds']:.0f} s"

    pipe.stage("e2v", h_e2v, lambda d: (d / "e2v" / "frames.json").is_file(), e2v, progress, sibling)
    h_poses = _hash(
        "poses",
        h_e2v,
        h_rgb,
        h_meta,
        cfg.pose_backend,
        cfg.seed,
        tree_sha256(_gt_files(scene_dir), scene_dir) if cfg.pose_backend == "gt" else None,
    )

    def poses() -> str:
        if cfg.pose_backend == "gt":
            from asyncevgs.poses.gt import gt_poses

            rep = gt_poses(scene_dir, out / "poses", out / "e2v", seed=cfg.seed, overwrite=True)
        elif cfg.pose_backend == "vggt":
            from asyncevgs.poses.estimate import vggt_poses

            rep = vggt_poses(scene_dir, out / "e2v", out / "poses", seed=cfg.seed, overwrite=True)
        else:
            from asyncevgs.poses.estimate import estimate_poses

            rep = estimate_poses(scene_dir, out / "e2v", out / "poses", cfg.pose_backend, cfg.seed, overwrite=True)
        reg = rep["registered"]
        return f"{rep['backend']}: RGB {reg['rgb'][0]}/{reg['rgb'][1]}, event {reg['event'][0]}/{reg['event'][1]}"

    pipe.stage("poses", h_poses, lambda d: (d / "poses" / "points.ply").is_file(), poses, progress, sibling)
    if until == "poses":
        return {"stages": pipe.states, "metrics": None, "eval_skipped": "stopped after poses", "out": str(out)}
    from asyncevgs.train.config import preset

    tcfg = dataclasses.replace(preset(cfg.preset, cfg.method), seed=cfg.seed)  # type: ignore[arg-type]
    # the resolved config, not only the preset's name: a preset whose definition changed trains again
    h_train = _hash("train", h_poses, h_rgb, h_e2v, tcfg.to_json(), cfg.max_steps)  # method, preset and seed are in it

    def train() -> str:
        from asyncevgs.train.run import train_run

        run = out / "train"
        rec = pipe.previous
        # a killed training with the same inputs resumes; anything else starts over
        resume = (run / "checkpoint.pt").is_file() or (run / "stage1" / "checkpoint.pt").is_file()
        resume = resume and rec.get("inputs") == h_train and rec.get("state") in ("running", "failed")
        if resume:  # and only a run of this very configuration
            from asyncevgs.train.config import from_json

            resume = (run / "config.json").is_file() and from_json(read_json(run / "config.json")) == tcfg
        s = train_run(
            scene_dir, out / "poses", run, tcfg, resume=resume, overwrite=not resume, stop_at=cfg.max_steps, progress=progress
        )
        return f"{cfg.method}: {s['steps']} steps, {s['num_gaussians']:,} Gaussians, {s['train_seconds']:.0f} s"

    pipe.stage("train", h_train, lambda d: (d / "train" / "splats.ckpt").is_file(), train, progress)
    can_eval = bool(scene.rgb_test) and scene.gt_cameras is not None
    metrics, reason = None, None
    if can_eval:
        h_eval = _hash("eval", h_train, tree_sha256(scene.rgb_test + _gt_files(scene_dir), scene_dir))

        def evaluate() -> str:
            from asyncevgs.evaluate.run import evaluate_run

            m = evaluate_run(out / "train", scene_dir, progress=progress)
            write_json(out / "metrics.json", m)
            return f"PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.4f} on {len(m['views'])} test views"

        pipe.stage("eval", h_eval, lambda d: (d / "metrics.json").is_file(), evaluate, progress)
        metrics = json.loads((out / "metrics.json").read_text())
    else:
        reason = "the scene has no rgb_test/ with gt/cameras.json: no novel-view metrics (splats and cameras written)"
        (out / "metrics.json").unlink(missing_ok=True)
        pipe.states.append({"name": "eval", "state": "skipped", "seconds": 0.0, "result": reason})
    return {"stages": pipe.states, "metrics": metrics, "eval_skipped": reason, "out": str(out)}


@dataclass
class Run:
    """Run the whole pipeline on a scene folder: e2v -> poses -> train -> eval.

    DIR gets e2v/ (event frames), poses/ (cameras and points), train/ (the splats: a run folder)
    and, where the scene has rgb_test/ and gt/, metrics.json. Run it again and the stages whose
    inputs (file contents and options, hashed) are unchanged are skipped; a killed run resumes where
    it stopped (training from its last checkpoint). Ends with a summary of the stages and metrics.
    """

    scene: tyro.conf.Positional[Path]
    """The scene folder (rgb/, events.<ext>, scene.json; rgb_test/ and gt/ for metrics)."""
    out: Path
    """The output folder."""
    method: Literal[
        "3dgs", "bags", "deblurgs", "lsenerf", "ours", "ours-no-pose-opt", "ours-no-reg-r", "ours-no-struct", "ours-no-reg-e"
    ] = "ours"
    """Training method (see 'asyncevgs train --help')."""
    preset: Literal["cpu", "demo", "paper"] = "cpu"
    """Training preset: cpu (2 cores, up to 320 px wide), demo (cpu at 160 px, shorter schedules) or paper
    (full resolution, CUDA)."""
    pose_backend: Literal["auto", "rig", "colmap", "vggt", "gt"] = "auto"
    """Pose backend (see 'asyncevgs poses --help'); gt reads the scene's gt/ (simulated scenes)."""
    event_frames: int = 0
    """E2V frames to reconstruct and use as event views (0: twice the RGB frames)."""
    e2v_method: Literal["learned", "hpf"] = "learned"
    """Events to frames: the shipped network (learned) or a high-pass filter (hpf)."""
    e2v_fine_windows: int | None = schedule.FINE_WINDOWS
    """Windows the E2V network sees as trained before each frame (see 'asyncevgs e2v run --help'); None:
    every window (about 2x the E2V time; the demo scene's ours gave 21.05 dB that way against 20.44)."""
    e2v_balance: Literal["auto", "on", "off"] = "auto"
    """Per-pixel polarity balance of the events (see 'asyncevgs e2v run --help'); auto: on noisy streams."""
    e2v_precision: Literal["auto", "fp32", "bf16", "int8"] = "auto"
    """The E2V network's arithmetic: auto: int8 on x86 CPUs with AVX2, else bf16 where the CPU computes it natively, else fp32."""
    max_steps: int | None = None
    """Cap on the training steps (a quicker, weaker run)."""
    seed: int = 0
    """Seed of every stage (poses, training)."""
    overwrite: bool = False
    """Start over: remove DIR first."""
    quiet: bool = False
    """No progress bars."""

    def run(self) -> int:
        cfg = PipelineConfig(
            method=self.method,
            preset=self.preset,
            pose_backend=self.pose_backend,
            event_frames=self.event_frames,
            e2v_method=self.e2v_method,
            e2v_fine_windows=self.e2v_fine_windows,
            e2v_balance=self.e2v_balance,
            e2v_precision=self.e2v_precision,
            max_steps=self.max_steps,
            seed=self.seed,
        )
        s = run_pipeline(self.scene, self.out, cfg, progress=not self.quiet, overwrite=self.overwrite)
        print(f"\nasyncevgs run: {self.out}")
        for st in s["stages"]:
            print(f"  [{st['state']:>7}] {st['name']:<6} {st['seconds']:7.1f} s  {st.get('result', '')}")
        m = s["metrics"]
        if m is not None:
            lp = "null" if m.get("lpips") is None else f"{m['lpips']:.4f}"
            print(f"  {self.method}: PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.4f}, LPIPS {lp} ({self.out / 'metrics.json'})")
        else:
            print(f"  {s['eval_skipped']}")
        return 0


COMMAND = Run
