"""The E2V stage: an event file or a scene folder in, grayscale PNG frames + ``frames.json`` out.

Events are streamed window by window (memory: one window of events plus the written frames) through
``stream.py``'s loop, the one ``evaluate`` scores (:func:`stream_e2v` sets it up; ``run_e2v`` adds
reading and writing). The high-pass filter sees every window; the recurrent network sees the last
``fine_windows`` windows before each written frame as they are and the others merged or through its
input filters only (``stream.sparse_steps``; ``fine_windows`` None: every window). Only the windows
picked by ``voxel.frame_schedule`` are written. ``frames.json``::

    {"method": "learned", "width": W, "height": H, "size_source": "file", "preprocess": {...}, "frames": [
        {"file": "frame_00000.png", "t_us": t1, "t0_us": t0, "t1_us": t1, "window": k, "num_events": n}, ...]}

``balance`` is the polarity balance's record (``balance.py``: its options and the ON gains'
percentiles), None where it was off (``--balance``; ``auto``: on where the noise gate finds a noisy
stream). ``t_us`` is the window's end (event clock): the time the reconstruction shows. Windows are half-open
``[t0_us, t1_us)``. With ``times_us`` (``--times-us``) the frames are at those times instead: each
interval between two of them is cut into equal-count windows (``stream.time_steps``, the evaluation's
schedule), ``[t0_us, t1_us)`` is the interval (events at or before ``t_us``, so ``t1_us = t_us + 1``)
and ``window`` the last window fed before it. ``width``/``height`` are the sensor's, by the one rule of
``asyncevgs.events.size`` (the file's header, then ``--width/--height``, then scene.json's
``event_camera``, then the reader's default; sources that state a size must agree), and
``size_source`` says which ("file", "given", "scene.json" or "assumed").
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from asyncevgs.e2v.balance import BalanceConfig, polarity_gains
from asyncevgs.e2v.balance import summary as balance_summary
from asyncevgs.e2v.checkpoint import load_checkpoint, load_shipped, shipped_path
from asyncevgs.e2v.ensemble import FlipEnsemble, unwrap
from asyncevgs.e2v.fusion import FusionConfig
from asyncevgs.e2v.gate import GateConfig, GateResult, gate_stream
from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.e2v.preprocess import PreprocessConfig, preprocess_frames
from asyncevgs.e2v.schedule import (
    ENSEMBLE_WINDOWS,
    FAR_WINDOWS,
    FINE_WINDOWS,
    MERGE_FACTOR,
    FarMode,
)
from asyncevgs.e2v.stream import (
    Chunks,
    FilterReconstructor,
    Frame,
    NetworkReconstructor,
    check_times,
    reconstruct_stream,
    scan,
    sparse_steps,
    time_plan,
    time_steps,
    window_steps,
)
from asyncevgs.e2v.voxel import WindowSpec, count_for_num_frames, frame_schedule
from asyncevgs.errors import InputError
from asyncevgs.events.size import SensorSize, resolve_sensor_size, scene_sensor_size
from asyncevgs.fileio import write_image, write_json

Method = Literal["learned", "hpf", "checkpoint"]
Network = Literal["auto", "general", "clean"]
Precision = Literal["auto", "fp32", "bf16", "int8"]


@dataclass
class E2VRunConfig:
    """Options of one E2V run."""

    method: Method = "learned"  # learned: shipped weights; hpf: high-pass filter; checkpoint: --checkpoint
    checkpoint: Path | None = None  # E2VID / FireNet checkpoint file (method "checkpoint")
    general_weights: Path | None = None  # method "learned": another file in place of the shipped general network
    clean_weights: Path | None = None  # method "learned": another file in place of the shipped clean network
    network: Network = "auto"  # method "learned": shipped network; auto: the noise gate picks general or clean per stream
    gate: GateConfig = field(default_factory=GateConfig)  # noise gate settings (network "auto")
    clean_flips: bool = True  # the clean network runs as a 4-way mirror ensemble (ensemble.py): sharper, 4x its time
    clean_fusion: FusionConfig = field(
        default_factory=FusionConfig
    )  # slow-filter share blended into the clean network's frames (fusion.py)
    num_frames: int | None = None  # frames to write; None: scene's RGB count, or every window for a file
    times_us: tuple[int, ...] | None = None  # frames at these times instead (event clock, us, increasing; stream.time_steps)
    window_us: int | None = None  # duration windows of this length (else count windows)
    events_per_window: int | None = None  # count windows of this size (default 0.35 W H, smaller if needed for num_frames)
    # windows the network sees as they are before each written frame (the clean network's mirror
    # ensemble runs on these only); None: every window (stream.sparse_steps)
    fine_windows: int | None = FINE_WINDOWS
    far_windows: FarMode = FAR_WINDOWS  # windows farther from a frame: merge: merged; filters: only the input filters see them
    merge_factor: int = MERGE_FACTOR  # far_windows "merge": windows merged into one network input
    ensemble_windows: int | None = ENSEMBLE_WINDOWS  # with fine_windows: the last ones the mirror ensemble runs on (None: all)
    width: int | None = None  # sensor size, where neither the file nor scene.json states it (must agree where they do)
    height: int | None = None
    preprocess: bool = True  # bilateral + brightness balancing
    # per-pixel ON / OFF event weights from the stream's own counts (balance.py): removes the fixed
    # pattern that mismatched thresholds leave (realistic room, rig RGB poses: 0.74 % / 0.32 deg -> 0.42 / 0.17)
    balance: BalanceConfig = field(default_factory=BalanceConfig)
    preprocess_cfg: PreprocessConfig = field(default_factory=PreprocessConfig)
    hpf_cutoff_hz: float = 5.0  # hpf cutoff (alpha = 2 pi f rad/s)
    hpf_contrast: float | None = None  # hpf per-event log step; None: the scene's threshold, else 0.2
    # the network's arithmetic: int8 (FireNet's gate and residual convolutions in oneDNN int8 after a float32
    # calibration on the stream's first calls: int8.py; the same frames on AVX2 and AVX-512 CPUs), bf16 autocast
    # (AVX512_BF16 only), fp32, or auto: int8 where it runs (x86 with AVX2, FireNet), else bf16 where the CPU
    # computes it natively (sysinfo.has_native_bf16), else fp32
    precision: Precision = "auto"
    threads: int = 2  # torch CPU threads
    progress: bool = True  # tqdm bar on stderr

    def to_json(self) -> str:
        """The options that decide the frames, as JSON (for caches keyed on what the stage computes):
        all but ``threads`` and ``progress`` (how it runs, not what it writes). ``precision`` enters
        resolved for this CPU, and only where it is not fp32 (fp32 frames keep the keys they had before
        the option existed)."""
        d = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("threads", "progress", "precision")}
        precision = resolve_precision(self.precision)
        if precision != "fp32":
            d["precision"] = precision
        return json.dumps(d, sort_keys=True, default=str)


def resolve_precision(p: Precision) -> Literal["fp32", "bf16", "int8"]:
    """``auto`` -> int8 where it runs (``int8.int8_available``: x86 with AVX2, torch with oneDNN), else
    bf16 where the CPU has native bf16, else fp32; the others as they are. (A run falls back from auto's
    int8 for a network that int8 does not cover: ``_with_precision``.) int8 leads on CPUs with native bf16
    too (session 22: the large bench scene 42-54 s against bf16's 47-66 s, in pairs), and its frames are the same on
    AVX2 and AVX-512 machines."""
    if p not in ("auto", "fp32", "bf16", "int8"):
        raise InputError(f"unknown --precision {p!r} (auto | fp32 | bf16 | int8)")
    if p == "auto":
        from asyncevgs.e2v.int8 import int8_available

        return "int8" if int8_available() else _float_auto()
    return p


def _float_auto() -> Literal["fp32", "bf16"]:
    """``auto`` where int8 does not apply: bf16 where the CPU computes it natively, else fp32."""
    from asyncevgs.sysinfo import has_native_bf16

    return "bf16" if has_native_bf16() else "fp32"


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


def _weights(cfg: E2VRunConfig, which: Literal["general", "clean"]) -> Path:
    """File of a learned run's network: the config's, else the shipped one."""
    given = cfg.general_weights if which == "general" else cfg.clean_weights
    return Path(given) if given is not None else shipped_path(which)


def _model_for(cfg: E2VRunConfig, which: Literal["general", "clean"]) -> torch.nn.Module:
    if cfg.method == "learned":
        given = cfg.general_weights if which == "general" else cfg.clean_weights
        model = load_shipped(which) if given is None else load_checkpoint(given)
        return FlipEnsemble(model) if which == "clean" and cfg.clean_flips else model
    if cfg.method == "checkpoint":
        if cfg.checkpoint is None:
            raise InputError("--method checkpoint needs --checkpoint PATH")
        return load_checkpoint(cfg.checkpoint)
    raise InputError(f"no model for method {cfg.method!r}")


def _with_precision(model: torch.nn.Module, precision: str, asked: str) -> tuple[torch.nn.Module, str]:
    """The model as it runs at ``precision`` (int8: ``int8.Int8FireNet``, inside the mirror ensemble), and
    the precision it runs at: ``auto``'s int8 falls back to bf16 where native, else fp32, for a network int8
    refuses (E2VID); asked for by name, the refusal stands."""
    if precision != "int8":
        return model, precision
    from asyncevgs.e2v.int8 import Int8FireNet

    try:
        q = Int8FireNet(unwrap(model))  # refuses what it cannot run (E2VID, an even kernel)
    except InputError:
        if asked == "auto":
            return model, _float_auto()
        raise
    return (FlipEnsemble(q) if isinstance(model, FlipEnsemble) else q), "int8"


def _pick_network(cfg: E2VRunConfig, chunks: Chunks, W: int, H: int) -> tuple[Literal["general", "clean"], GateResult | None]:
    """Network of a learned run and the gate's verdict (None when not gated)."""
    if cfg.network == "general" or cfg.network == "clean":
        return cfg.network, None
    elif cfg.network == "auto":
        if cfg.method != "learned":
            return "general", None
        if not _weights(cfg, "clean").is_file():  # an installation without the clean network: never gate
            return "general", None
        g = gate_stream(chunks(), W, H, cfg.gate)  # reads the first gate.span_us of the stream once more
        return g.choice, g
    else:
        raise InputError(f"unknown network {cfg.network!r} (auto | general | clean)")


def _balance_on(cfg: E2VRunConfig, gate: GateResult | None, chunks: Chunks, W: int, H: int) -> tuple[bool, GateResult | None]:
    """Whether the stream's events get the polarity balance (``balance.py``), and the gate's verdict:
    ``auto`` asks the noise gate (run here if the network choice did not already) for a noisy stream."""
    if cfg.balance.mode != "auto":
        return cfg.balance.mode == "on", gate
    if gate is None:
        gate = gate_stream(chunks(), W, H, cfg.gate)
    return gate.choice == "general", gate


def check_config(cfg: E2VRunConfig) -> None:
    """InputError for options that do not go together."""
    if cfg.method not in ("learned", "hpf", "checkpoint"):
        raise InputError(f"unknown method {cfg.method!r} (learned | hpf | checkpoint)")
    if (cfg.width is None) != (cfg.height is None):
        raise InputError("give both --width and --height, or neither")
    if cfg.num_frames is not None and cfg.num_frames <= 0:
        raise InputError(f"--num-frames must be positive, got {cfg.num_frames}")
    if cfg.window_us is not None and cfg.events_per_window is not None:
        raise InputError("give --window-us or --events-per-window, not both")
    if cfg.events_per_window is not None and cfg.events_per_window <= 0:
        raise InputError(f"--events-per-window must be positive, got {cfg.events_per_window}")
    if cfg.times_us is not None:
        if cfg.num_frames is not None or cfg.window_us is not None:
            raise InputError("--times-us sets the frames: give neither --num-frames nor --window-us with it")
        check_times(cfg.times_us)
    if cfg.fine_windows is not None and cfg.fine_windows < 1:
        raise InputError(f"--fine-windows must be >= 1 (or None: every window), got {cfg.fine_windows}")
    if cfg.far_windows not in ("filters", "merge"):
        raise InputError(f"unknown --far-windows {cfg.far_windows!r} (filters | merge)")
    if cfg.merge_factor < 1:
        raise InputError(f"--merge-factor must be >= 1, got {cfg.merge_factor}")
    if cfg.ensemble_windows is not None and cfg.ensemble_windows < 0:
        raise InputError(f"--ensemble-windows must be >= 0 (or None: every fine window), got {cfg.ensemble_windows}")
    if resolve_precision(cfg.precision) == "int8" and cfg.method != "hpf":
        from asyncevgs.e2v.int8 import int8_available

        if not int8_available():  # before any work
            raise InputError("--precision int8 needs an x86 CPU with AVX2 and a torch with oneDNN; use fp32")
    cfg.clean_fusion.check()
    cfg.balance.check()


def _schedule_meta(cfg: E2VRunConfig) -> dict[str, Any]:
    """frames.json's record of the thinned schedule (None where a field does not apply)."""
    sparse = cfg.method != "hpf" and cfg.fine_windows is not None
    return {
        "fine_windows": cfg.fine_windows if sparse else None,
        "far_windows": cfg.far_windows if sparse else None,
        "merge_factor": cfg.merge_factor if sparse and cfg.far_windows == "merge" else None,
        "ensemble_windows": cfg.ensemble_windows if sparse else None,
    }


@dataclass
class E2VStream:
    """One stream set up as ``e2v run`` does (:func:`stream_e2v`); iterate ``frames`` once."""

    frames: Iterator[Frame]  # the images written, in order (the reconstructor's values: not clipped, hpf unscaled)
    num_windows: int  # windows the reconstructor will be fed
    network: Literal["general", "clean"] | None  # learned: the network used
    gate: GateResult | None  # the noise gate's verdict (None when not gated)
    meta: dict[str, Any]  # frames.json's fields but the frames and the sizes


def stream_e2v(chunks: Chunks, width: int, height: int, cfg: E2VRunConfig | None = None, contrast: float | None = None,
               num_frames: int | None = None, on_window: Callable[[], None] | None = None, path: str | Path | None = None) -> E2VStream:  # fmt: skip
    """The E2V stage on a re-readable event stream (``stream.as_chunks``): the network the gate picks (or
    the filter / the checkpoint), the clean network's mirror ensemble and fusion, the windows, and the
    frames picked: ``cfg.times_us`` (``stream.time_steps``), else ``num_frames`` of the windows
    (``cfg.num_frames`` first; None: every window). ``contrast``: the scene's threshold (filters' step
    where the config gives none; default 0.2). ``on_window`` is called after each window (progress);
    ``path`` names the stream in errors. Reads the stream up to three times (gate, count, run)."""
    cfg = cfg or E2VRunConfig()
    check_config(cfg)
    num_frames = cfg.num_frames if cfg.num_frames is not None else num_frames
    W, H = int(width), int(height)
    which, gate = _pick_network(cfg, chunks, W, H)
    model = precision = None
    if cfg.method != "hpf":
        model, precision = _with_precision(_model_for(cfg, which), resolve_precision(cfg.precision), cfg.precision)
    times = None if cfg.times_us is None else check_times(cfg.times_us)
    balance, gate = _balance_on(cfg, gate, chunks, W, H)
    # count, first and last time, the counts at the times and each pixel's ON / OFF counts
    sc = scan(chunks(), times, (W, H) if balance else None)
    if sc.num_events == 0:
        raise InputError("the event stream holds no events", path)
    gains = None if sc.polarity_counts is None else polarity_gains(*sc.polarity_counts, cfg.balance)
    if times is not None:
        per = cfg.events_per_window if cfg.events_per_window is not None else WindowSpec().resolved_count(W, H)
        spec = WindowSpec("count", events_per_window=int(per))
        n_windows = sum(len(w) for w in time_plan(sc.counts, per))
    elif cfg.window_us is not None:
        spec = WindowSpec("duration", window_us=int(cfg.window_us))
        n_windows = (sc.t_last - sc.t_first) // int(cfg.window_us) + 1
    else:
        per = cfg.events_per_window
        if per is None:
            per = (
                count_for_num_frames(sc.num_events, num_frames, W, H)
                if num_frames is not None
                else WindowSpec().resolved_count(W, H)
            )
        spec = WindowSpec("count", events_per_window=int(per))
        n_windows = math.ceil(sc.num_events / int(per))
    t_first = t_init = sc.t_first
    c_scene = contrast if contrast is not None else 0.2  # a filter's log step unless one is given
    hpf = fusion = None
    if cfg.method == "hpf":
        hpf = HighPassFilter(
            W, H, cfg.hpf_cutoff_hz, cfg.hpf_contrast if cfg.hpf_contrast is not None else c_scene, t_init, gains
        )
        recon: Any = FilterReconstructor(hpf)
    else:
        if cfg.method == "learned" and which == "clean" and cfg.clean_fusion.weight > 0:
            fc = cfg.clean_fusion
            fusion = HighPassFilter(W, H, fc.cutoff_hz, fc.contrast if fc.contrast is not None else c_scene, t_init, gains)
        recon = NetworkReconstructor(model, W, H, t_init, fusion, cfg.clean_fusion.weight, gains, precision == "bf16")
    if times is not None:
        steps = time_steps(chunks(), times, sc.counts, spec.events_per_window, t_first)
    else:
        keep = set(frame_schedule(n_windows, num_frames).tolist())
        steps = window_steps(chunks(), spec, W, H, keep, t_start=t_first)
    if cfg.method != "hpf":  # the filter is cheap and has no recurrent state to warm up
        steps = sparse_steps(steps, cfg.fine_windows, cfg.far_windows, cfg.merge_factor, cfg.ensemble_windows)
    meta: dict[str, Any] = {
        "method": cfg.method,
        "weights": _weights(cfg, which).name if cfg.method == "learned" else (str(cfg.checkpoint) if cfg.checkpoint else None),
        "noise_gate": None if gate is None else {**dataclasses.asdict(gate), "threshold": cfg.gate.threshold},
        "ensemble": "flips" if isinstance(model, FlipEnsemble) else None,
        "fusion": None
        if fusion is None
        else {"weight": cfg.clean_fusion.weight, "cutoff_hz": cfg.clean_fusion.cutoff_hz, "contrast": fusion.contrast},
        "windows": {
            "mode": spec.mode,
            "events_per_window": spec.events_per_window,
            "window_us": spec.window_us,
            "at_times": times is not None,
            **_schedule_meta(cfg),
        },
        "hpf": {"cutoff_hz": cfg.hpf_cutoff_hz, "contrast": hpf.contrast} if hpf is not None else None,
        "balance": balance_summary(gains, cfg.balance),
        "precision": precision,
    }
    if precision == "int8":  # the calibration and the features' peak over their range, kept up to date by the network
        meta["int8"] = unwrap(model).stats  # type: ignore[union-attr]
    return E2VStream(
        reconstruct_stream(steps, recon, on_window), n_windows, which if cfg.method == "learned" else None, gate, meta
    )


def run_e2v(input_path: str | Path, out_dir: str | Path, cfg: E2VRunConfig | None = None) -> dict[str, Any]:
    """Reconstruct frames from ``input_path`` (scene folder or event file) into ``out_dir``.

    Returns a summary: num_frames, windows, windows_per_second (windows reconstructed per second of
    wall time, reading included), seconds, method, network (learned: the shipped network used), fusion
    (as in ``frames.json``), width, height, size_source.
    With ``method="learned"`` and ``network="auto"`` the noise gate (``gate.py``) reads the stream's
    first second once more and picks the general or the clean network; ``frames.json`` says which
    (``weights``, ``noise_gate``). The clean network's frames get a slow high-pass filter image blended
    in (``fusion.py``; ``frames.json``: ``fusion``, None when off). The reconstruction is
    :func:`stream_e2v`'s (the one ``evaluate`` scores); this adds reading, clipping, preprocessing and
    writing."""
    from tqdm import tqdm

    from asyncevgs.events import open_events

    cfg = cfg or E2VRunConfig()
    check_config(cfg)
    inp = Path(input_path).resolve()
    out = Path(out_dir).resolve()
    root = inp if inp.is_dir() else inp.parent
    if inp.is_dir() and (out == root or root in out.parents):
        raise InputError("--out must not be inside the input scene folder (derived files go elsewhere)", out)
    ev_path, size, default_frames, contrast = _resolve_input(inp, cfg)
    torch.set_num_threads(max(1, cfg.threads))
    import numba  # the int8 kernels' threads (numba's default: every core)

    numba.set_num_threads(max(1, min(cfg.threads, numba.config.NUMBA_NUM_THREADS)))
    t_start = time.perf_counter()
    reader = open_events(ev_path, size.width, size.height)
    with reader:
        W, H = size
        windows = 0

        def tick() -> None:
            nonlocal windows
            windows += 1
            bar.update(1)

        st = stream_e2v(reader.chunks, W, H, cfg, contrast, default_frames, on_window=tick, path=ev_path)
        bar = tqdm(total=st.num_windows, desc=f"e2v {cfg.method}", unit="win", file=sys.stderr, disable=not cfg.progress)
        frames: list[np.ndarray] = []
        entries: list[dict[str, Any]] = []
        for fr in st.frames:
            img = 0.5 * fr.image if cfg.method == "hpf" else fr.image
            # hpf: 0.5 * exp(L / 2.2), mid-gray where nothing is known (L = 0); the sequence stretch
            # of the preprocessing sets the contrast for all frames alike
            frames.append(np.round(np.clip(img, 0.0, 1.0) * 65535).astype(np.uint16))  # compact until preprocessing
            o = fr.out
            entries.append({"t_us": o.t_us, "t0_us": o.t0_us, "t1_us": o.t1_us, "window": fr.window, "num_events": o.num_events})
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
    m = st.meta
    meta: dict[str, Any] = {
        **{k: m[k] for k in ("method", "weights", "noise_gate", "ensemble", "fusion")},
        "events": str(ev_path),
        "width": W,
        "height": H,
        "size_source": size.source,
        "windows": {**m["windows"], "count": windows},
        "hpf": m["hpf"],
        "balance": m["balance"],
        "precision": m["precision"],
        **({"int8": dict(m["int8"])} if "int8" in m else {}),
        "preprocess": dataclasses.asdict(cfg.preprocess_cfg) if cfg.preprocess else None,
        "frames": [{"file": e["file"], **{kk: vv for kk, vv in e.items() if kk != "file"}} for e in entries],
    }
    write_json(out / "frames.json", meta)
    return {
        "num_frames": len(entries),
        "windows": windows,
        "windows_per_second": windows / max(seconds_recon, 1e-9),
        "seconds": seconds,
        "method": cfg.method,
        "network": st.network,
        "fusion": meta["fusion"],
        "balance": meta["balance"],
        "precision": meta["precision"],
        "width": W,
        "height": H,
        "size_source": size.source,
    }
