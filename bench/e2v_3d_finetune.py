"""Experiment (issue 4): is the training data the gap? Fine-tune an E2V network on 3D-simulator scenes of
some presets and score it on the *other* presets (held out by preset, not only by seed).

    .venv/bin/python bench/e2v_3d_finetune.py [--init PATH] [--steps 200] [--train-presets room,desk] [--skip off|trunk|voxel]

(Round 3b's experiment. The shipped recipe trains on the random ``clutter`` preset instead, inside the
package: ``asyncevgs e2v train --preset firenet-3d-cpu``, ``asyncevgs/e2v/training/data3d.py``.)

1. Simulates training scenes (``asyncevgs.synth.simulate``: presets ``train_presets`` x seeds 8000.. x
   clean / realistic, 96x54, 1 s, GT event-camera frames at ``gt_hz``), cached under
   bench/results/e2v_3d_train/.
2. Every GT interval is one window (~0.26 events per pixel at 1 kHz, near the 0.35 of evaluation); the
   model input (voxel grid + hpf states) runs over the whole scene, and the windows are cut into
   sequences of ``seq_windows`` (the filters keep the history before each sequence, the network starts
   fresh), trained by truncated BPTT in pieces of ``chunk`` windows (``train.optimise``).
3. Scores learned vs tuned hpf on the held-out 3D scenes of the remaining presets (bench/e2v.py's
   cached set, seeds 7000.. and 7002) with bench/e2v.py's protocol. Writes bench/results/NAME.json.
"""

from __future__ import annotations

import copy
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import e2v as B  # noqa: E402

from asyncevgs.e2v.checkpoint import SHIPPED_WEIGHTS, load_checkpoint, save_checkpoint  # noqa: E402
from asyncevgs.e2v.training.loop import cosine_lr, optimise  # noqa: E402
from asyncevgs.e2v.training.presets import _TRUNK, LossConfig  # noqa: E402


@dataclass
class Args:
    init: Path = SHIPPED_WEIGHTS  # weights to start from (their architecture is kept unless ``skip`` says otherwise)
    # "off": the init's architecture; "trunk" / "voxel": the residual FireNet (hpf_skip) on the init's
    # config, trunk from the init, starting as the filter bank; "voxel" keeps the trunk on the voxel grid
    skip: Literal["off", "trunk", "voxel"] = "off"
    w_correction: float = 0.0  # L1 on the residual model's correction
    train_presets: str = "room,desk"  # 3D presets used for training; the others are the test set
    seeds: int = 3  # training scenes per preset and noise preset (seeds 8000..)
    gt_hz: float = 1000.0  # GT frame rate of the training scenes (one window per GT interval)
    seq_windows: int = 128  # windows per training sequence
    chunk: int = 16  # windows per back-propagation piece
    batch: int = 4  # sequences per step
    steps: int = 200  # optimiser steps
    lr: float = 5e-4  # Adam, cosine to 5 %
    threads: int = 2  # torch threads
    seed: int = 0  # batches and augmentation
    name: str = "e2v_3d_finetune"  # results: bench/results/NAME.json, weights NAME_model.pt


def simulate_training_scenes(a: Args) -> list[Path]:
    from asyncevgs.e2v.training.data3d import SceneSetConfig, simulate_scene
    from asyncevgs.synth.simulate import SimConfig

    base = SimConfig()  # the simulator's default threshold and texture size, as in round 3b
    out = []
    for preset in a.train_presets.split(","):
        for noise in ("clean", "realistic"):
            cfg = SceneSetConfig(preset=preset, noise=noise, gt_hz=a.gt_hz, threshold_mean=base.contrast_threshold, threshold_std=0.0,  # type: ignore[arg-type]
                                 texture_size=base.texture_size)  # fmt: skip
            for i in range(a.seeds):
                root = B.RESULTS / "e2v_3d_train" / f"{preset}_{noise}_{8000 + i}"
                if not (root / "gt" / "cameras.json").exists():
                    t = time.time()
                    simulate_scene(8000 + i, cfg, root)
                    print(f"simulated {root.name} in {time.time() - t:.0f} s", file=sys.stderr, flush=True)
                out.append(root)
    return out


def scene_sequences(root: Path, model: torch.nn.Module, seq_windows: int) -> tuple[np.ndarray, np.ndarray]:
    """Windows between GT frames -> (inputs float16 [S, T, C, H, W], GT linear float32 [S, T, H, W])."""
    from asyncevgs.e2v.training.data3d import load_scene_stream, stream_sequences

    return stream_sequences(load_scene_stream(root), model.num_bins, tuple(model.cfg.hpf_inputs), seq_windows)


def initial_model(a: Args) -> torch.nn.Module:
    """The model to fine-tune: the init itself, or the residual FireNet with the init's trunk."""
    init = load_checkpoint(a.init)
    if a.skip == "off":
        return init
    if a.skip not in ("trunk", "voxel"):
        raise ValueError(f"skip must be off | trunk | voxel, got {a.skip!r}")
    from asyncevgs.e2v.models import FireNet

    if not isinstance(init, FireNet) or not init.cfg.hpf_inputs:
        raise ValueError(f"{a.init}: skip needs FireNet weights with hpf inputs")
    model = FireNet(replace(init.cfg, hpf_skip=True, trunk_hpf=a.skip == "trunk"))
    own = model.state_dict()
    # the trunk (and, on the voxel grid only, the head's voxel-grid input channels) from the init
    take = {
        k: v[:, : own[k].shape[1]] if k == "head.conv2d.weight" else v
        for k, v in init.state_dict().items()
        if k.split(".")[0] in _TRUNK
    }
    model.load_state_dict(take, strict=False)
    return model


def main(a: Args) -> int:
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    model = initial_model(a)
    start_model = (
        copy.deepcopy(model).eval() if a.skip != "off" else None
    )  # the residual model before training: the gated filter bank
    roots = simulate_training_scenes(a)
    parts = [scene_sequences(r, model, a.seq_windows) for r in roots]
    vox = torch.from_numpy(np.concatenate([p[0] for p in parts]))
    gt = torch.from_numpy(np.concatenate([p[1] for p in parts]))
    print(f"training pool: {tuple(vox.shape)} from {len(roots)} scenes", file=sys.stderr, flush=True)
    model.train()
    g = torch.Generator().manual_seed(a.seed)
    t0 = time.time()
    losses = []
    for step, loss in optimise(
        model,
        vox,
        gt,
        a.steps,
        cosine_lr(a.lr, 0, a.steps),
        a.batch,
        a.chunk,
        LossConfig(burn_in=2, w_correction=a.w_correction),
        g,
    ):
        losses.append(loss)
        if (step + 1) % 20 == 0:
            print(f"step {step + 1}: loss {np.mean(losses[-20:]):.4f} ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
    model.eval()
    save_checkpoint(B.RESULTS / f"{a.name}_model.pt", model, {"train_step": a.steps, "init": str(a.init)})
    train_s = time.time() - t0
    test_presets = [p for p in B.PRESETS_3D if p not in a.train_presets.split(",")]
    report: dict = {
        "args": {k: str(v) for k, v in vars(a).items()},
        "train_seconds": train_s,
        "pool": list(vox.shape),
        "test_presets": test_presets,
    }
    init_model = load_checkpoint(a.init)
    for noise in ("clean", "realistic"):
        streams = [B._load_scene(B.RESULTS / "e2v_scenes3d" / f"{p}_{noise}_{sd}") for p in test_presets for sd in (7000, 7001, 7002)
                   if (B.RESULTS / "e2v_scenes3d" / f"{p}_{noise}_{sd}" / "gt" / "cameras.json").exists()]  # fmt: skip
        r = B.evaluate_streams(streams, model, 20)
        r0 = B.evaluate_streams(streams, init_model, 20, baselines=False)  # the filters were scored with r
        if start_model is not None:
            report.setdefault("start", {})[noise] = B.evaluate_streams(streams, start_model, 20, baselines=False)["learned"]
        report[noise] = {"finetuned": r["learned"], "init": r0["learned"], "hpf_tuned": r["hpf_tuned"], "hpf_cutoff_hz": r["hpf_best_cutoff_hz"],
                         "raw": r["raw_integration"], "streams": r["streams"], "finetuned_per_stream": r["learned_per_stream_ssim"],
                         "init_per_stream": r0["learned_per_stream_ssim"], "hpf_per_stream": r["hpf_tuned_per_stream_ssim"]}  # fmt: skip
        x = report[noise]
        print(f"{noise:<10} held-out presets {test_presets}: fine-tuned {x['finetuned']['ssim']:.4f}  init {x['init']['ssim']:.4f}  "
              f"hpf {x['hpf_tuned']['ssim']:.4f} ({x['hpf_cutoff_hz']:g} Hz)  raw {x['raw']['ssim']:.4f}  [{len(streams)} scenes]")  # fmt: skip
    (B.RESULTS / f"{a.name}.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {B.RESULTS / (a.name + '.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(tyro.cli(Args)))
