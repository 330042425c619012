"""``asyncevgs e2v``: events to grayscale frames (``run``), training our own network (``train``), averaging weights (``average``)."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from asyncevgs.e2v.schedule import ENSEMBLE_WINDOWS, FAR_WINDOWS, FINE_WINDOWS, MERGE_FACTOR
from asyncevgs.errors import InputError


@dataclass
class Run:
    """Reconstruct grayscale frames from an event file or a scene folder; writes PNGs + frames.json."""

    input: tyro.conf.Positional[Path]  # scene folder (events.<ext> at its root) or an event file
    out: Path  # output folder (PNG frames + frames.json); never the input folder
    method: Literal["learned", "hpf", "checkpoint"] = "learned"  # shipped network | high-pass filter | --checkpoint
    checkpoint: Path | None = None  # E2VID / FireNet checkpoint for --method checkpoint
    network: Literal["auto", "general", "clean"] = "auto"
    """--method learned: auto lets the noise gate pick per stream (clean network below a spread ratio of 2.0, else general); clean: only for noise-free (simulated) events"""
    clean_flips: bool = True  # the clean network as a 4-way mirror ensemble (sharper, 4x its time); --no-clean-flips runs it once
    clean_fusion: float = 0.3  # largest share of a 0.5 Hz high-pass filter image blended into the clean network's frames (weighted by their agreement; sharper textures); 0: none
    num_frames: int | None = None  # frames to write (default: as many as RGB frames in a scene, else every window)
    times_us: tuple[int, ...] | None = None  # frames at these event-clock times (us, increasing) instead of windows' ends
    window_us: int | None = None  # fixed-duration windows instead of 0.35 W H events
    events_per_window: int | None = None  # count windows of this many events (default 0.35 W H)
    fine_windows: int | None = FINE_WINDOWS
    """windows the network sees as trained before each frame (the clean network's mirror ensemble runs on these only); None: every window (2-6x slower)"""
    far_windows: Literal["merge", "filters"] = FAR_WINDOWS
    """the other windows: merge: merged, --merge-factor at a time, into one network input; filters: only the network's input filters see them (fastest)"""
    merge_factor: int = MERGE_FACTOR  # --far-windows merge: windows merged into one network input
    ensemble_windows: int | None = ENSEMBLE_WINDOWS
    """of the fine windows, the last ones the clean network's mirror ensemble runs on (None: all)"""
    width: int | None = None  # sensor size when neither the file nor scene.json says (must agree with them where they do)
    height: int | None = None  # sensor height (with --width)
    preprocess: bool = True  # bilateral denoising + brightness balancing (the paper's)
    balance: Literal["auto", "on", "off"] = "auto"
    """weigh each pixel's ON and OFF events so that their counts over the stream balance: removes the fixed pattern of mismatched thresholds (asyncevgs/e2v/balance.py). auto: where the noise gate finds a noisy stream (any real sensor); off: for a scene whose brightness changes for good (a light switched on)"""
    balance_prior: float = 20.0
    """--balance: pseudo-events added to both polarities' counts (pixels with few events keep weights near 1)"""
    hpf_cutoff_hz: float = 5.0  # hpf method: cutoff frequency in Hz (alpha = 2 pi f rad/s)
    precision: Literal["auto", "fp32", "bf16", "int8"] = "auto"
    """the network's arithmetic: auto: int8 on x86 CPUs with AVX2 (FireNet's convolutions in oneDNN int8 after a float32 calibration on the stream's first 16 calls; held-out SSIM -0.0005; the same frames on AVX2 and AVX-512 CPUs), else bf16 where the CPU computes it natively (AVX512_BF16 / AMX), else fp32; bf16 elsewhere is emulated and slower"""
    threads: int = 2  # torch CPU threads
    seed: int = 0  # no randomness is used; kept for the uniform interface

    def run(self) -> int:
        from asyncevgs.e2v.balance import BalanceConfig
        from asyncevgs.e2v.fusion import FusionConfig
        from asyncevgs.e2v.run import E2VRunConfig, run_e2v

        summary = run_e2v(
            self.input,
            self.out,
            E2VRunConfig(
                method=self.method, checkpoint=self.checkpoint, network=self.network, clean_flips=self.clean_flips,
                clean_fusion=FusionConfig(weight=self.clean_fusion), num_frames=self.num_frames, times_us=self.times_us, window_us=self.window_us,
                events_per_window=self.events_per_window, fine_windows=self.fine_windows, far_windows=self.far_windows,
                merge_factor=self.merge_factor, ensemble_windows=self.ensemble_windows, width=self.width, height=self.height, preprocess=self.preprocess,
                hpf_cutoff_hz=self.hpf_cutoff_hz, precision=self.precision, threads=self.threads,
                balance=BalanceConfig(mode=self.balance, prior_events=self.balance_prior),
            ),
        )  # fmt: skip
        net = f", {summary['network']} network" if summary["network"] else ""
        net += f" + {summary['fusion']['cutoff_hz']:g} Hz filter fused" if summary["fusion"] else ""
        net += ", polarity-balanced" if summary["balance"] else ""
        net += f", {summary['precision']}" if summary.get("precision") in ("bf16", "int8") else ""
        print(
            f"wrote {summary['num_frames']} frames to {self.out} ({summary['seconds']:.1f} s; {summary['windows']} windows, reconstructed at {summary['windows_per_second']:.1f}/s{net})"
        )
        return 0


@dataclass
class Train:
    """Train an E2V network on simulated sequences; writes model.pt + train_log.json into --out."""

    out: Path  # output folder
    preset: Literal[
        "firenet-cpu",
        "firenet-hpf-cpu",
        "firenet-hpf-long-cpu",
        "firenet-skip-cpu",
        "firenet-3d-cpu",
        "firenet-3d-skip-cpu",
        "e2vid8-3d-cpu",
        "firenet-3d-clean-a-cpu",
        "firenet-3d-clean-b-cpu",
        "firenet-3d-clean-c-cpu",
        "firenet-3d-clean-d-cpu",
        "firenet-3d-clean-cpu",
        "firenet-3d-clean-fine-cpu",
        "firenet-3d-clean-wide-cpu",
        "smoke",
        "smoke-hpf",
        "smoke-skip",
        "smoke-3d",
        "smoke-soup",
    ] = "firenet-3d-cpu"
    """recipe: firenet-3d-cpu the shipped general network's, firenet-3d-clean-cpu (a soup: stages a-d and their average) the clean network's (asyncevgs/e2v/weights/MODEL_CARD.md)"""
    iterations: int | None = None  # override the preset's optimiser steps (changes the schedule)
    stop_after: int | None = None  # stop after this many steps of the schedule (same weights as the full run there)
    seed: int = 0  # data, initialisation and batch order
    threads: int = 1  # torch CPU threads and data-simulation processes
    device: Literal["cpu", "cuda"] = "cpu"
    """where the network trains (every stage of the recipe); cuda needs a GPU and a CUDA build of torch; only cpu runs repeat bit for bit"""
    init_checkpoint: Path | None = None
    """for presets with a first stage (a soup: its common start) start from this result of it instead of training it"""
    # NAME=PATH [NAME=PATH ...]: use PATH as the result of stage NAME of the recipe's chain instead of training
    # it, e.g. firenet-3d-cpu=asyncevgs/e2v/weights/firenet_asyncevgs.pt (the shipped general network)
    stage_checkpoint: tuple[str, ...] = ()
    scene_cache: Path | None = None
    """presets on 3D-simulator scenes: keep the simulated scenes here and reuse them (one folder per scene and simulation setting)"""

    def run(self) -> int:
        from asyncevgs.e2v.training.presets import PRESETS
        from asyncevgs.e2v.training.soup import SOUPS
        from asyncevgs.e2v.training.train import parse_stage_checkpoints, soup_stages, stages, train, train_soup

        chain = soup_stages(SOUPS[self.preset]) if self.preset in SOUPS else stages(self.preset)
        given = parse_stage_checkpoints(self.stage_checkpoint, chain)
        if self.preset in SOUPS:
            if self.iterations is not None or self.stop_after is not None:
                raise InputError(
                    f"--iterations and --stop-after do not apply to {self.preset}, a soup of fixed runs (asyncevgs/e2v/training/soup.py)"
                )
            log = train_soup(SOUPS[self.preset], self.out, self.seed, self.threads, init_checkpoint=self.init_checkpoint, scene_cache=self.scene_cache,
                             stage_checkpoints=given, device=self.device)  # fmt: skip
            print(
                f"trained a soup of {len(log['members'])} runs in {log['train_seconds']:.0f} s; held-out SSIM {log['val'][-1]['ssim']:.4f}; wrote {self.out / 'model.pt'}"
            )
            return 0
        cfg = dataclasses.replace(PRESETS[self.preset], seed=self.seed, threads=self.threads, device=self.device)
        if self.iterations is not None:
            if self.iterations <= 0:
                raise InputError(f"--iterations must be positive, got {self.iterations}")
            cfg = dataclasses.replace(cfg, iterations=self.iterations)
        log = train(
            cfg,
            self.out,
            stop_after=self.stop_after,
            init_checkpoint=self.init_checkpoint,
            scene_cache=self.scene_cache,
            stage_checkpoints=given,
        )
        v = log["val"][-1]
        print(
            f"trained {cfg.arch} ({log['num_parameters']} parameters) in {log['train_seconds']:.0f} s; held-out SSIM {v['ssim']:.4f}; wrote {self.out / 'model.pt'}",
            file=sys.stdout,
        )
        return 0


@dataclass
class Average:
    """Average the weights of E2V checkpoints of one architecture (runs fine-tuned from one start) into --out."""

    inputs: tyro.conf.Positional[tuple[Path, ...]]  # two or more checkpoints (same architecture and config)
    out: Path  # checkpoint file to write (atomically); records the inputs' sha256
    seed: int = 0  # no randomness is used; kept for the uniform interface

    def run(self) -> int:
        import hashlib

        from asyncevgs.e2v.checkpoint import average_checkpoints, save_checkpoint

        model = average_checkpoints(list(self.inputs))
        meta = {"average_of": [{"file": p.name, "sha256": hashlib.sha256(p.read_bytes()).hexdigest()} for p in self.inputs]}
        save_checkpoint(self.out, model, meta)
        print(f"wrote the mean of {len(self.inputs)} checkpoints to {self.out}")
        return 0


COMMAND = (
    Annotated[Run, tyro.conf.subcommand("run")]
    | Annotated[Train, tyro.conf.subcommand("train")]
    | Annotated[Average, tyro.conf.subcommand("average")]
)
