"""Training an E2V network on simulated sequences (``asyncevgs e2v train``).

Recipe (presets ``firenet-cpu``: plain FireNet; ``firenet-hpf-cpu``: FireNet with two high-pass-filter
input channels; ``firenet-hpf-long-cpu``: ``firenet-hpf-cpu`` followed by a second stage on a larger
pool with long hpf histories, see ``weights/MODEL_CARD.md``): a pool of simulated 64x64
sequences of 16 count-windows each (``data.py``: still pictures and procedural textures, random smooth
affine motion, C ~ N(0.18, 0.03), half clean / half v2e-noisy), random flips and 90-degree turns,
FireNet (38k parameters, sigmoid output), Adam with cosine decay, back-propagation through the whole
sequence. Loss per window after a burn-in of ``burn_in`` windows, against the GT in display
space (gamma 1/2.2):

    L = L1(fit(out), gt) + w_ssim (1 - SSIM(fit(out), gt)) + w_abs L1(out, gt)
        + w_temp L1(out_k - out_{k-1}, gt_k - gt_{k-1})

with ``fit`` the per-frame least-squares affine brightness map of the evaluation (events carry no
absolute brightness; ``w_abs`` keeps the raw output in a sensible range).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from asyncevgs.e2v.checkpoint import save_checkpoint
from asyncevgs.e2v.data import SequenceConfig, make_dataset
from asyncevgs.e2v.metrics import affine_fit, frame_scores, ssim, to_display
from asyncevgs.e2v.models import E2VIDConfig, E2VIDRecurrent, FireNet, FireNetConfig, num_parameters
from asyncevgs.errors import InputError
from asyncevgs.fileio import write_json


@dataclass
class LossConfig:
    """Weights of the loss terms."""

    w_ssim: float = 1.0  # (1 - SSIM) of the brightness-fitted output
    w_abs: float = 0.2  # L1 of the raw output (keeps it in range)
    w_temp: float = 0.5  # L1 of temporal differences against the GT's
    burn_in: int = 2  # first windows of a sequence left out of the loss (no state yet)


@dataclass
class TrainConfig:
    """One training run."""

    arch: Literal["FireNet", "E2VIDRecurrent"] = "FireNet"  # model family
    base_channels: int = 16  # FireNet width (E2VID: base_num_channels)
    train_sequences: int = 320  # simulated training pool size
    val_sequences: int = 24  # held-out sequences (held-out pictures / texture seeds)
    data: SequenceConfig = field(default_factory=SequenceConfig)  # how sequences are simulated
    iterations: int = 900  # optimiser steps
    batch: int = 8  # sequences per step
    lr: float = 2e-3  # Adam peak learning rate (cosine decay to 5 %)
    warmup: int = 30  # linear warm-up steps
    loss: LossConfig = field(default_factory=LossConfig)
    val_every: int = 100  # steps between held-out evaluations
    threads: int = 1  # torch CPU threads (the machines are shared)
    seed: int = 0  # seeds data, initialisation and batches
    init: str | None = None  # preset trained first (same seed, same command) whose weights start this run


PRESETS: dict[str, TrainConfig] = {
    "firenet-cpu": TrainConfig(),  # plain FireNet (voxel grid only), ~35 min on one CPU core
    "firenet-hpf-cpu": TrainConfig(data=SequenceConfig(hpf_inputs=(1.0, 10.0)), iterations=700),  # + 2 hpf input channels
    # second stage (issue 4, round 2): continues firenet-hpf-cpu's weights on twice the pool, half of it
    # with long event histories in the hpf inputs (pre-roll), 600 more steps at half the peak lr
    "firenet-hpf-long-cpu": TrainConfig(
        train_sequences=640, data=SequenceConfig(hpf_inputs=(1.0, 10.0), preroll_fraction=0.5), iterations=600, lr=1e-3, warmup=20,
        init="firenet-hpf-cpu",
    ),
    "smoke": TrainConfig(
        train_sequences=4, val_sequences=2, data=SequenceConfig(width=32, height=32, num_windows=5), iterations=3, batch=2, val_every=2, warmup=1,
        loss=LossConfig(burn_in=1),
    ),
}


def build(cfg: TrainConfig) -> FireNet | E2VIDRecurrent:
    """Fresh model for a config (initialised from the torch seed)."""
    if cfg.arch == "FireNet":
        return FireNet(FireNetConfig(num_bins=cfg.data.num_bins, base_num_channels=cfg.base_channels, final_activation="sigmoid", hpf_inputs=cfg.data.hpf_inputs))
    if cfg.arch == "E2VIDRecurrent":
        if cfg.data.hpf_inputs:
            raise InputError("hpf_inputs are implemented for FireNet only")
        return E2VIDRecurrent(E2VIDConfig(num_bins=cfg.data.num_bins, base_num_channels=cfg.base_channels))
    raise InputError(f"unknown arch {cfg.arch!r} (FireNet | E2VIDRecurrent)")


def sequence_loss(model: torch.nn.Module, vox: torch.Tensor, gt_lin: torch.Tensor, lc: LossConfig) -> torch.Tensor:
    """Mean loss over a batch of sequences. vox [B, T, bins, H, W], gt_lin [B, T, H, W] linear."""
    gt = to_display(gt_lin)
    state = None
    total = vox.new_zeros(())
    prev_out = prev_gt = None
    n = 0
    for k in range(vox.shape[1]):
        out, state = model(vox[:, k], state)
        o = out[:, 0]
        if k >= lc.burn_in:
            g = gt[:, k]
            fit = affine_fit(o, g)
            loss = (fit - g).abs().mean() + lc.w_ssim * (1 - ssim(fit[:, None], g[:, None])).mean() + lc.w_abs * (o - g).abs().mean()
            if prev_out is not None:
                loss = loss + lc.w_temp * ((o - prev_out) - (g - prev_gt)).abs().mean()
            total = total + loss
            n += 1
        prev_out, prev_gt = o, gt[:, k]
    return total / max(n, 1)


@torch.no_grad()
def evaluate(model: torch.nn.Module, vox: np.ndarray, gt: np.ndarray, burn_in: int) -> dict[str, float]:
    """Mean SSIM / MSE (evaluation protocol of ``metrics.frame_scores``) over windows >= burn_in."""
    model.eval()
    ss, ms = [], []
    for i in range(vox.shape[0]):
        state = None
        outs = []
        for k in range(vox.shape[1]):
            out, state = model(torch.from_numpy(vox[i, k][None].astype(np.float32)), state)
            outs.append(out[0, 0])
        o = torch.stack(outs)[burn_in:]
        s, m = frame_scores(o, torch.from_numpy(gt[i, burn_in:].astype(np.float32)))
        ss.append(s.mean().item())
        ms.append(m.mean().item())
    model.train()
    return {"ssim": float(np.mean(ss)), "mse": float(np.mean(ms))}


def _augment(vox: torch.Tensor, gt: torch.Tensor, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Same random flip / 90-degree turn for events and GT (spatial maps commute with the sensor)."""
    k = int(torch.randint(0, 4, (1,), generator=g))
    if int(torch.randint(0, 2, (1,), generator=g)):
        vox, gt = vox.flip(-1), gt.flip(-1)
    return torch.rot90(vox, k, (-2, -1)), torch.rot90(gt, k, (-2, -1))


def train(cfg: TrainConfig, out_dir: str | Path, progress: bool = True, stop_after: int | None = None, init_checkpoint: str | Path | None = None) -> dict:
    """Simulate the data, train, write ``model.pt`` and ``train_log.json`` into ``out_dir``; return the log.

    ``stop_after`` ends the run after that many steps of the ``cfg.iterations``-step schedule (same
    weights as the full run's at that step: the learning-rate schedule is unchanged). A config with
    ``init`` first trains that preset (same seed and threads) into ``out_dir/init`` and starts from its
    weights; ``init_checkpoint`` skips that stage and starts from a file holding its result instead."""
    if stop_after is not None and not 0 < stop_after <= cfg.iterations:
        raise InputError(f"stop_after must be in 1..{cfg.iterations}, got {stop_after}")
    init_info: dict | None = None
    if cfg.init is not None or init_checkpoint is not None:
        from asyncevgs.e2v.checkpoint import load_checkpoint

        if init_checkpoint is None:
            if cfg.init not in PRESETS:
                raise InputError(f"unknown init preset {cfg.init!r}")
            from dataclasses import replace

            t = time.time()
            train(replace(PRESETS[cfg.init], seed=cfg.seed, threads=cfg.threads), Path(out_dir) / "init", progress)
            init_checkpoint = Path(out_dir) / "init" / "model.pt"
            init_info = {"preset": cfg.init, "trained_here": True, "seconds": time.time() - t}
        else:
            init_info = {"preset": cfg.init, "trained_here": False, "checkpoint": str(init_checkpoint)}
        init_model = load_checkpoint(init_checkpoint)
        import hashlib

        init_info["sha256"] = hashlib.sha256(Path(init_checkpoint).read_bytes()).hexdigest()
    steps = cfg.iterations if stop_after is None else stop_after
    from tqdm import tqdm

    out_dir = Path(out_dir)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    t_start = time.time()
    cpu_start = time.process_time()  # wall time includes SIGSTOP pauses by other jobs; CPU time does not
    tr_vox, tr_gt = make_dataset(range(cfg.seed * 100_000, cfg.seed * 100_000 + cfg.train_sequences), cfg.data, "train", progress)
    va_vox, va_gt = make_dataset(range(cfg.val_sequences), cfg.data, "heldout", progress)
    tr_vox16 = torch.from_numpy(tr_vox.astype(np.float16))  # halves the pool's memory
    tr_gt_t = torch.from_numpy(tr_gt)
    del tr_vox
    t_data = time.time() - t_start
    model = build(cfg)
    if init_info is not None:
        model.load_state_dict(init_model.state_dict())  # same arch and config, else a clear torch error
        model.train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)

    def lr_at(step: int) -> float:
        if step < cfg.warmup:
            return cfg.lr * (step + 1) / cfg.warmup
        p = (step - cfg.warmup) / max(1, cfg.iterations - cfg.warmup)
        return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * p)))

    g = torch.Generator().manual_seed(cfg.seed)
    log: dict = {"config": asdict(cfg), "num_parameters": num_parameters(model), "data_seconds": t_data, "init": init_info, "val": [], "loss": []}
    bar = tqdm(range(steps), desc="training", disable=not progress, file=sys.stderr)
    running = None
    for step in bar:
        for pg in opt.param_groups:
            pg["lr"] = lr_at(step)
        idx = torch.randint(0, tr_vox16.shape[0], (cfg.batch,), generator=g)
        vox, gt = _augment(tr_vox16[idx].float(), tr_gt_t[idx], g)
        loss = sequence_loss(model, vox, gt, cfg.loss)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        running = loss.item() if running is None else 0.95 * running + 0.05 * loss.item()
        if step % 10 == 0:
            log["loss"].append([step, running])
            bar.set_postfix(loss=f"{running:.4f}")
        if (step + 1) % cfg.val_every == 0 or step + 1 == steps:
            v = evaluate(model, va_vox, va_gt, cfg.loss.burn_in)
            v["step"] = step + 1
            v["elapsed_s"] = time.time() - t_start
            v["cpu_s"] = time.process_time() - cpu_start
            log["val"].append(v)
            print(f"[e2v train] step {step + 1}: held-out SSIM {v['ssim']:.4f} MSE {v['mse']:.5f} ({v['elapsed_s']:.0f} s)", file=sys.stderr, flush=True)
            save_checkpoint(out_dir / "model.pt", model, {"train_step": step + 1})
            write_json(out_dir / "train_log.json", log)
    log["train_seconds"] = time.time() - t_start
    log["train_cpu_seconds"] = time.process_time() - cpu_start
    log["steps_run"] = steps
    meta = {"train_step": steps, "schedule_iterations": cfg.iterations, "train_seconds": round(log["train_seconds"], 1), "train_cpu_seconds": round(log["train_cpu_seconds"], 1), "seed": cfg.seed, "val_ssim": log["val"][-1]["ssim"]}
    save_checkpoint(out_dir / "model.pt", model, meta)
    write_json(out_dir / "train_log.json", log)
    return log


def dump_config(cfg: TrainConfig) -> str:
    """The config as JSON (recorded in the model card)."""
    return json.dumps(asdict(cfg), indent=1)
