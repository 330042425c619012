"""The E2V stage: an event file or a scene folder in, grayscale PNG frames + ``frames.json`` out.

Events are streamed window by window (memory: one window of events plus the written frames). The
recurrent network (or the high-pass filter) sees every window so its state stays right; only the
windows picked by ``voxel.frame_schedule`` are written. ``frames.json``::

    {"method": "learned", "width": W, "height": H, "size_source": "file", "preprocess": {...}, "frames": [
        {"file": "frame_00000.png", "t_us": t1, "t0_us": t0, "t1_us": t1, "window": k, "num_events": n}, ...]}

``t_us`` is the window's end (event clock): the time the reconstruction shows. Windows are half-open
``[t0_us, t1_us)``. ``width``/``height`` are the sensor's, by the one rule of
``asyncevgs.events.size`` (the file's header, then ``--width/--height``, then scene.json's
``event_camera``, then the reader's default; sources that state a size must agree), and
``size_source`` says which ("file", "given", "scene.json" or "assumed").
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from asyncevgs.e2v.checkpoint import load_checkpoint, load_shipped, shipped_path
from asyncevgs.e2v.ensemble import FlipEnsemble
from asyncevgs.e2v.fusion import FusionConfig, fuse
from asyncevgs.e2v.gate import GateConfig, GateResult, gate_stream
from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.e2v.inputs import model_input_for
from asyncevgs.e2v.preprocess import PreprocessConfig, preprocess_frames
from asyncevgs.e2v.voxel import WindowSpec, count_for_num_frames, frame_schedule, iter_windows
from asyncevgs.errors import InputError
from asyncevgs.events.size import SensorSize, resolve_sensor_size, scene_sensor_size
from asyncevgs.fileio import write_image, write_json

Method = Literal["learned", "hpf", "checkpoint"]
Network = Literal["auto", "general", "clean"]


@dataclass
class E2VRunConfig:
    """Options of one E2V run."""

    method: Method = "learned"  # learned: shipped weights; hpf: high-pass filter; checkpoint: --checkpoint
    checkpoint: Path | None = None  # E2VID / FireNet checkpoint file (method "checkpoint")
    network: Network = "auto"  # method "learned": shipped network; auto: the noise gate picks general or clean per stream
    gate: GateConfig = field(default_factory=GateConfig)  # noise gate settings (network "auto")
    clean_flips: bool = True  # the clean network runs as a 4-way mirror ensemble (ensemble.py): sharper, 4x its time
    clean_fusion: FusionConfig = field(
        default_factory=FusionConfig
    )  # slow-filter share blended into the clean network's frames (fusion.py)
    num_frames: int | None = None  # frames to write; None: scene's RGB count, or every window for a file
    window_us: int | None = None  # duration windows of this length (else count windows)
    events_per_window: int | None = None  # count windows of this size (default 0.35 W H, smaller if needed for num_frames)
    width: int | None = None  # sensor size, where neither the file nor scene.json states it (must agree where they do)
    height: int | None = None
    preprocess: bool = True  # bilateral + brightness balancing
    preprocess_cfg: PreprocessConfig = field(default_factory=PreprocessConfig)
    hpf_cutoff_hz: float = 5.0  # hpf cutoff (alpha = 2 pi f rad/s)
    hpf_contrast: float | None = None  # hpf per-event log step; None: the scene's threshold, else 0.2
    threads: int = 2  # torch CPU threads
    progress: bool = True  # tqdm bar on stderr


def _resolve_input(inp: Path, cfg: E2VRunConfig) -> tuple[Path, SensorSize, int | None, float | None]:
    """(event file, sensor size, default frame count, contrast threshold) of a scene folder or file.

    The size is ``resolve_sensor_size``'s: a file header, ``--width/--height`` and scene.json that
    disagree are an InputError, as is a size that none of them (nor the format's default) states."""
    if inp.is_dir():
        from asyncevgs.scene import load_scene

        scene = load_scene(inp)
        if scene.events is None:
            raise InputError("scene folder has no events.<ext> file", inp)
        size = scene_sensor_size(scene, cfg.width, cfg.height)
        return scene.events, size, len(scene.rgb), scene.contrast_threshold
    if not inp.exists():
        raise InputError("no such file or folder", inp)
    return inp, resolve_sensor_size(inp, None, cfg.width, cfg.height), None, None


def _scan(reader: Any) -> tuple[int, int, int]:
    """(event count, first t, last t) by one streamed pass."""
    n, t_first, t_last = 0, None, None
    for ev in reader.chunks():
        if len(ev) == 0:
            continue
        if t_first is None:
            t_first = int(ev.t[0])
        t_last = int(ev.t[-1])
        n += len(ev)
    if n == 0:
        raise InputError("the event stream holds no events", reader.path)
    return n, int(t_first), int(t_last)


def _model_for(cfg: E2VRunConfig, which: Literal["general", "clean"]) -> torch.nn.Module:
    if cfg.method == "learned":
        model = load_shipped(which)
        return FlipEnsemble(model) if which == "clean" and cfg.clean_flips else model
    if cfg.method == "checkpoint":
        if cfg.checkpoint is None:
            raise InputError("--method checkpoint needs --checkpoint PATH")
        return load_checkpoint(cfg.checkpoint)
    raise InputError(f"no model for method {cfg.method!r}")


def _pick_network(cfg: E2VRunConfig, reader: Any, W: int, H: int) -> tuple[Literal["general", "clean"], GateResult | None]:
    """Shipped network of a learned run and the gate's verdict (None when not gated)."""
    if cfg.network == "general" or cfg.network == "clean":
        return cfg.network, None
    elif cfg.network == "auto":
        if cfg.method != "learned":
            return "general", None
        if not shipped_path("clean").is_file():  # an installation without the clean network: never gate
            return "general", None
        g = gate_stream(reader.chunks(), W, H, cfg.gate)  # reads the first gate.span_us of the stream once more
        return g.choice, g
    else:
        raise InputError(f"unknown network {cfg.network!r} (auto | general | clean)")


def run_e2v(input_path: str | Path, out_dir: str | Path, cfg: E2VRunConfig | None = None) -> dict[str, Any]:
    """Reconstruct frames from ``input_path`` (scene folder or event file) into ``out_dir``.

    Returns a summary: num_frames, windows, frames_per_second (windows reconstructed per second of
    wall time, reading included), seconds, method, network (learned: the shipped network used), fusion
    (as in ``frames.json``), width, height, size_source.
    With ``method="learned"`` and ``network="auto"`` the noise gate (``gate.py``) reads the stream's
    first second once more and picks the general or the clean network; ``frames.json`` says which
    (``weights``, ``noise_gate``). The clean network's frames get a slow high-pass filter image blended
    in (``fusion.py``; ``frames.json``: ``fusion``, None when off)."""
    from tqdm import tqdm

    from asyncevgs.events import open_events

    cfg = cfg or E2VRunConfig()
    if cfg.method not in ("learned", "hpf", "checkpoint"):
        raise InputError(f"unknown method {cfg.method!r} (learned | hpf | checkpoint)")
    inp = Path(input_path).resolve()
    out = Path(out_dir).resolve()
    root = inp if inp.is_dir() else inp.parent
    if inp.is_dir() and (out == root or root in out.parents):
        raise InputError("--out must not be inside the input scene folder (derived files go elsewhere)", out)
    if (cfg.width is None) != (cfg.height is None):
        raise InputError("give both --width and --height, or neither")
    if cfg.num_frames is not None and cfg.num_frames <= 0:
        raise InputError(f"--num-frames must be positive, got {cfg.num_frames}")
    if cfg.window_us is not None and cfg.events_per_window is not None:
        raise InputError("give --window-us or --events-per-window, not both")
    cfg.clean_fusion.check()
    ev_path, size, default_frames, contrast = _resolve_input(inp, cfg)
    num_frames = cfg.num_frames if cfg.num_frames is not None else default_frames
    torch.set_num_threads(max(1, cfg.threads))
    t_start = time.perf_counter()
    reader = open_events(ev_path, size.width, size.height)
    with reader:
        W, H = size
        which, gate = _pick_network(cfg, reader, W, H)
        model = None if cfg.method == "hpf" else _model_for(cfg, which)
        n_total = t_first = t_last = None
        if num_frames is not None or cfg.window_us is None:
            n_total, t_first, t_last = _scan(reader)
        if cfg.window_us is not None:
            spec = WindowSpec("duration", window_us=int(cfg.window_us))
            if t_first is None:
                n_total, t_first, t_last = _scan(reader)
            n_windows = (t_last - t_first) // int(cfg.window_us) + 1
        else:
            per = cfg.events_per_window
            if per is None:
                per = (
                    count_for_num_frames(n_total, num_frames, W, H)
                    if num_frames is not None
                    else WindowSpec().resolved_count(W, H)
                )
            spec = WindowSpec("count", events_per_window=int(per))
            n_windows = math.ceil(n_total / int(per))
        keep = set(frame_schedule(n_windows, num_frames).tolist())
        hpf = fusion = None
        t_init = t_first if t_first is not None else 0
        c_scene = contrast if contrast is not None else 0.2  # a filter's log step unless one is given
        if cfg.method == "hpf":
            hpf = HighPassFilter(
                W, H, cfg.hpf_cutoff_hz, cfg.hpf_contrast if cfg.hpf_contrast is not None else c_scene, t_init=t_init
            )
        elif cfg.method == "learned" and which == "clean" and cfg.clean_fusion.weight > 0:
            fc = cfg.clean_fusion
            fusion = HighPassFilter(W, H, fc.cutoff_hz, fc.contrast if fc.contrast is not None else c_scene, t_init=t_init)
        mk = model_input_for(model, W, H, t_init) if model is not None else None
        frames: list[np.ndarray] = []
        entries: list[dict[str, Any]] = []
        state = None
        bar = tqdm(total=n_windows, desc=f"e2v {cfg.method}", unit="win", file=sys.stderr, disable=not cfg.progress)
        k = -1
        with torch.inference_mode():
            for k, (win, t0, t1) in enumerate(iter_windows(reader.chunks(), spec, W, H, t_start=t_first)):
                if hpf is not None:
                    hpf.update(win)
                    # 0.5 * exp(L / 2.2): mid-gray where nothing is known (L = 0); the sequence stretch
                    # of the preprocessing sets the contrast for all frames alike
                    img = np.clip(0.5 * hpf.display(t1), 0.0, 1.0) if k in keep else None
                else:
                    pred, state = model(mk(win, t1), state)
                    if fusion is not None:
                        fusion.update(win)  # every window, written or not: the filter's state must follow the stream
                    img = None
                    if k in keep:
                        img = pred[0, 0].numpy()
                        if fusion is not None:
                            img = fuse(img, fusion.display(t1), cfg.clean_fusion.weight)
                        img = np.clip(img, 0.0, 1.0)
                if img is not None:
                    frames.append(np.round(img * 65535).astype(np.uint16))  # compact until preprocessing
                    entries.append({"t_us": int(t1), "t0_us": int(t0), "t1_us": int(t1), "window": k, "num_events": len(win)})
                bar.update(1)
        bar.close()
    seconds_recon = time.perf_counter() - t_start
    if not frames:
        raise InputError("no frames were produced (empty stream?)", ev_path)
    stack = np.stack(frames).astype(np.float32) / 65535.0
    if cfg.preprocess:
        stack = preprocess_frames(stack, cfg.preprocess_cfg)
    for i, (img, e) in enumerate(zip(stack, entries)):
        e["file"] = f"frame_{i:05d}.png"
        if not np.isfinite(img).all():
            raise InputError(f"frame {i} has non-finite values (model or input broken)", ev_path)
        write_image(out / e["file"], np.round(np.clip(img, 0, 1) * 255).astype(np.uint8))
    seconds = time.perf_counter() - t_start
    meta: dict[str, Any] = {
        "method": cfg.method,
        "weights": shipped_path(which).name if cfg.method == "learned" else (str(cfg.checkpoint) if cfg.checkpoint else None),
        "noise_gate": None if gate is None else {**dataclasses.asdict(gate), "threshold": cfg.gate.threshold},
        "ensemble": "flips" if isinstance(model, FlipEnsemble) else None,
        "fusion": None
        if fusion is None
        else {"weight": cfg.clean_fusion.weight, "cutoff_hz": cfg.clean_fusion.cutoff_hz, "contrast": fusion.contrast},
        "events": str(ev_path),
        "width": W,
        "height": H,
        "size_source": size.source,
        "windows": {"mode": spec.mode, "events_per_window": spec.events_per_window, "window_us": spec.window_us, "count": k + 1},
        "hpf": {"cutoff_hz": cfg.hpf_cutoff_hz, "contrast": hpf.contrast} if hpf is not None else None,
        "preprocess": dataclasses.asdict(cfg.preprocess_cfg) if cfg.preprocess else None,
        "frames": [{"file": e["file"], **{kk: vv for kk, vv in e.items() if kk != "file"}} for e in entries],
    }
    write_json(out / "frames.json", meta)
    return {
        "num_frames": len(entries),
        "windows": k + 1,
        "frames_per_second": (k + 1) / max(seconds_recon, 1e-9),
        "seconds": seconds,
        "method": cfg.method,
        "network": which if cfg.method == "learned" else None,
        "fusion": meta["fusion"],
        "width": W,
        "height": H,
        "size_source": size.source,
    }
