"""One training run of an E2V network on simulated sequences, from given start weights (:func:`fit`).

The recipes are the presets of ``presets.py``; ``train.py`` trains a recipe end to end (its chain of
init stages, soups) and calls :func:`fit` for each run. The first preset (``firenet-hpf-cpu``): a pool
of simulated 64x64 sequences of 16 count-windows each (``data.py``: still pictures and procedural
textures, random smooth affine motion, C ~ N(0.18, 0.03), half clean / half v2e-noisy), random flips
and 90-degree turns, FireNet (38k parameters, sigmoid output), Adam with cosine decay,
back-propagation through the whole sequence; later ones fine-tune on 3D-simulator scenes
(``data3d.py``) in chunks of windows. Loss per window after a burn-in of ``burn_in`` windows, against
the GT in display space (gamma 1/2.2):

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
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from asyncevgs.e2v.checkpoint import load_checkpoint, save_checkpoint
from asyncevgs.e2v.metrics import affine_fit, frame_scores, ssim, to_display
from asyncevgs.e2v.models import E2VIDConfig, E2VIDRecurrent, FireNet, FireNetConfig, num_parameters
from asyncevgs.e2v.training.data import make_dataset
from asyncevgs.e2v.training.data3d import make_scene_dataset
from asyncevgs.e2v.training.presets import VAL_SCENE_SEED, LossConfig, TrainConfig
from asyncevgs.e2v.training.widen import widen_to
from asyncevgs.errors import InputError
from asyncevgs.fileio import write_json


def build(cfg: TrainConfig) -> FireNet | E2VIDRecurrent:
    """Fresh model for a config (initialised from the torch seed)."""
    if cfg.arch == "FireNet":
        return FireNet(
            FireNetConfig(
                num_bins=cfg.data.num_bins,
                base_num_channels=cfg.base_channels,
                final_activation="sigmoid",
                hpf_inputs=cfg.data.hpf_inputs,
                hpf_skip=cfg.hpf_skip,
                trunk_hpf=cfg.trunk_hpf,
            )
        )
    if cfg.arch == "E2VIDRecurrent":
        if cfg.hpf_skip:
            raise InputError("hpf_skip is implemented for FireNet only")
        return E2VIDRecurrent(
            E2VIDConfig(
                num_bins=cfg.data.num_bins, base_num_channels=cfg.base_channels, hpf_inputs=cfg.data.hpf_inputs, norm=cfg.norm
            )
        )
    raise InputError(f"unknown arch {cfg.arch!r} (FireNet | E2VIDRecurrent)")


def chunk_loss(
    model: torch.nn.Module,
    vox: torch.Tensor,
    gt_lin: torch.Tensor,
    lc: LossConfig,
    state: Any = None,
    prev: tuple[torch.Tensor, torch.Tensor] | None = None,
    burn_in: int | None = None,
) -> tuple[torch.Tensor, Any, tuple]:
    """Mean loss over the windows of a batch of sequence pieces. vox [B, T, bins, H, W], gt_lin [B, T, H, W] linear.

    ``state`` and ``prev`` (last output and GT, for the temporal term) continue an earlier piece of the
    same sequences; returns (loss, state, prev) for the next piece. ``burn_in`` defaults to ``lc.burn_in``."""
    gt = to_display(gt_lin)
    burn = lc.burn_in if burn_in is None else burn_in
    total = vox.new_zeros(())
    prev_out, prev_gt = prev if prev is not None else (None, None)
    n = 0
    for k in range(vox.shape[1]):
        out, state = model(vox[:, k], state)
        o = out[:, 0]
        if k >= burn:
            g = gt[:, k]
            fit = affine_fit(o, g)
            loss = (
                (fit - g).abs().mean() + lc.w_ssim * (1 - ssim(fit[:, None], g[:, None])).mean() + lc.w_abs * (o - g).abs().mean()
            )
            if lc.w_correction > 0:
                loss = loss + lc.w_correction * model.last_correction.abs().mean()
            if prev_out is not None:
                loss = loss + lc.w_temp * ((o - prev_out) - (g - prev_gt)).abs().mean()
            total = total + loss
            n += 1
        prev_out, prev_gt = o, gt[:, k]
    return total / max(n, 1), state, (prev_out, prev_gt)


def sequence_loss(model: torch.nn.Module, vox: torch.Tensor, gt_lin: torch.Tensor, lc: LossConfig) -> torch.Tensor:
    """Mean loss over a batch of whole sequences. vox [B, T, bins, H, W], gt_lin [B, T, H, W] linear."""
    return chunk_loss(model, vox, gt_lin, lc)[0]


def _detach(x: Any) -> Any:
    """A recurrent state (tensors in lists / tuples) cut from the graph."""
    if isinstance(x, torch.Tensor):
        return x.detach()
    if isinstance(x, (list, tuple)):
        return type(x)(_detach(v) for v in x)
    return x


@torch.no_grad()
def evaluate(model: torch.nn.Module, vox: np.ndarray, gt: np.ndarray, burn_in: int) -> dict[str, float]:
    """Mean SSIM / MSE (evaluation protocol of ``metrics.frame_scores``) over windows >= burn_in."""
    model.eval()
    dev = next(model.parameters()).device
    ss, ms = [], []
    for i in range(vox.shape[0]):
        state = None
        outs = []
        for k in range(vox.shape[1]):
            out, state = model(torch.from_numpy(vox[i, k][None].astype(np.float32)).to(dev), state)
            outs.append(out[0, 0])
        o = torch.stack(outs)[burn_in:].cpu()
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


def cosine_lr(peak: float, warmup: int, iterations: int) -> Callable[[int], float]:
    """Learning rate at a step: linear warm-up over ``warmup`` steps, then cosine decay to 5 % of ``peak``."""

    def lr_at(step: int) -> float:
        if step < warmup:
            return peak * (step + 1) / warmup
        p = (step - warmup) / max(1, iterations - warmup)
        return peak * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * p)))

    return lr_at


def optimise(
    model: torch.nn.Module,
    vox16: torch.Tensor,
    gt: torch.Tensor,
    steps: int,
    lr_at: Callable[[int], float],
    batch: int,
    chunk: int,
    lc: LossConfig,
    g: torch.Generator,
    device: torch.device | str = "cpu",
) -> Iterator[tuple[int, float]]:
    """Adam steps over a pool of sequences; yields (step, loss) after each.

    vox16 [S, T, C, H, W] (float16 to halve memory), gt [S, T, H, W] linear. Each step draws ``batch``
    sequences (random flip / turn, ``g``) and runs them whole, or, with 0 < ``chunk`` < T, their next
    ``chunk`` windows with the recurrent state carried over (truncated BPTT; a new batch when they end).
    Gradients are clipped to norm 1. The pool stays where it is; each batch moves to ``device`` (the model's)."""
    opt = torch.optim.Adam(model.parameters(), lr=lr_at(0))
    T = vox16.shape[1]
    chunk = chunk if 0 < chunk < T else T
    pos, state, prev = 0, None, None
    for step in range(steps):
        for pg in opt.param_groups:
            pg["lr"] = lr_at(step)
        if pos == 0:  # a new batch of sequences
            idx = torch.randint(0, vox16.shape[0], (batch,), generator=g)
            vox, gtb = _augment(vox16[idx].to(device).float(), gt[idx].to(device), g)
            state = prev = None
        loss, state, prev = chunk_loss(model, vox[:, pos : pos + chunk], gtb[:, pos : pos + chunk], lc, state, prev,
                                       burn_in=lc.burn_in if pos == 0 else 0)  # fmt: skip
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        state, prev = _detach(state), _detach(prev)
        pos = pos + chunk if pos + chunk < T else 0
        yield step, loss.item()


def _load_init(model: torch.nn.Module, sd: dict[str, torch.Tensor], modules: tuple[str, ...], source: str | Path | None) -> None:
    """Copy init weights into ``model``: all of them (same arch and config), or only ``modules``."""
    if not modules:
        model.load_state_dict(sd)  # same arch and config, else a clear torch error
        return
    own = model.state_dict()
    take = {k: v for k, v in sd.items() if k.split(".")[0] in modules}
    wanted = [k for k in own if k.split(".")[0] in modules]
    missing = sorted(set(wanted) - set(take))
    bad = [k for k in take if k not in own or own[k].shape != take[k].shape]
    if missing or bad or not take:
        raise InputError(f"init weights do not fit modules {modules}: missing {missing[:3]}, mismatched {bad[:3]}", source)
    model.load_state_dict(take, strict=False)


def validation_set(
    cfg: TrainConfig, progress: bool = True, scene_cache: str | Path | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A config's held-out set: (inputs [S, T, C, H, W], GT [S, T, H, W] linear). Planar: ``val_sequences``
    sequences on held-out pictures; 3D: ``val_scenes`` scenes from ``VAL_SCENE_SEED`` (any training seed)."""
    if cfg.scenes is None:
        return make_dataset(range(cfg.val_sequences), cfg.data, "heldout", progress, workers=cfg.threads)
    seeds = range(VAL_SCENE_SEED, VAL_SCENE_SEED + cfg.val_scenes)
    return make_scene_dataset(seeds, cfg.scenes, cfg.data.num_bins, cfg.data.hpf_inputs, progress, cfg.threads, scene_cache)


def training_device(name: str) -> torch.device:
    """``TrainConfig.device`` as a torch device, with a clear error where it is not there."""
    if name == "cpu":
        return torch.device("cpu")
    elif name == "cuda":
        if not torch.cuda.is_available():
            raise InputError(
                "device 'cuda' asked for, but this torch sees no CUDA GPU (torch.cuda.is_available() is False); train with device 'cpu'"
            )
        return torch.device("cuda")
    else:
        raise InputError(f"unknown training device {name!r} (cpu | cuda)")


def check_config(cfg: TrainConfig, stop_after: int | None = None, scene_cache: str | Path | None = None) -> torch.device:
    """A run's config, checked before any work (simulation, an init stage): InputError on a bad one; returns its device."""
    if cfg.loss.w_correction > 0 and not cfg.hpf_skip:
        raise InputError("loss.w_correction penalises the hpf_skip correction: set hpf_skip or w_correction = 0")
    if cfg.chunk < 0:
        raise InputError(f"chunk must be >= 0 windows, got {cfg.chunk}")
    if scene_cache is not None and cfg.scenes is None:
        raise InputError("scene_cache (--scene-cache) is for configs on 3D-simulator scenes; this one uses the planar generator")
    if cfg.mix_scenes is not None and (
        cfg.scenes is None
        or cfg.mix_train_scenes <= 0
        or cfg.mix_scenes.seq_windows != cfg.scenes.seq_windows
        or (cfg.mix_scenes.width, cfg.mix_scenes.height) != (cfg.scenes.width, cfg.scenes.height)
    ):
        raise InputError(
            "mix_scenes adds 3D scenes to a scenes config: it needs scenes, mix_train_scenes > 0 and the same seq_windows and size"
        )
    if cfg.scenes is not None and not (cfg.train_scenes > 0 and cfg.val_scenes > 0 and 0 <= cfg.seed < 9):
        raise InputError(
            f"3D-scene training needs train_scenes and val_scenes > 0 and a seed in 0..8, got {cfg.train_scenes}, {cfg.val_scenes}, {cfg.seed}"
        )
    if stop_after is not None and not 0 < stop_after <= cfg.iterations:
        raise InputError(f"stop_after must be in 1..{cfg.iterations}, got {stop_after}")
    return training_device(cfg.device)


def fit(cfg: TrainConfig, out_dir: str | Path, progress: bool = True, stop_after: int | None = None, init: tuple[Path, dict] | None = None,
        scene_cache: str | Path | None = None) -> dict:  # fmt: skip
    """Simulate the data, train, write ``model.pt`` and ``train_log.json`` into ``out_dir``; return the log.

    ``stop_after`` ends the run after that many steps of the ``cfg.iterations``-step schedule (same
    weights as the full run's at that step: the learning-rate schedule is unchanged). ``init``: the
    start weights' file and its log entry (``train.init_stage``), widened where the model is wider
    (``widen.py``) and loaded into ``cfg.init_modules`` (all when empty); None: fresh weights (``cfg.init``
    is not followed here: ``train.train`` trains it first). ``scene_cache`` keeps the simulated 3D scenes
    of a ``scenes`` config there and reuses them (one folder per scene config)."""
    device = check_config(cfg, stop_after, scene_cache)
    init_checkpoint, init_info = init if init is not None else (None, None)
    if init_checkpoint is not None:
        init_model = load_checkpoint(init_checkpoint)
    steps = cfg.iterations if stop_after is None else stop_after
    from tqdm import tqdm

    out_dir = Path(out_dir)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    t_start = time.time()
    cpu_start = time.process_time()  # wall time includes SIGSTOP pauses by other jobs; CPU time does not
    if cfg.scenes is None:
        tr_vox, tr_gt = make_dataset(
            range(cfg.seed * 100_000, cfg.seed * 100_000 + cfg.train_sequences), cfg.data, "train", progress, workers=cfg.threads
        )
    else:
        tr_vox, tr_gt = make_scene_dataset(range(cfg.seed * 100_000, cfg.seed * 100_000 + cfg.train_scenes), cfg.scenes, cfg.data.num_bins,
                                           cfg.data.hpf_inputs, progress, cfg.threads, scene_cache)  # fmt: skip
        if cfg.mix_scenes is not None:
            mx_vox, mx_gt = make_scene_dataset(range(cfg.seed * 100_000, cfg.seed * 100_000 + cfg.mix_train_scenes), cfg.mix_scenes, cfg.data.num_bins,
                                               cfg.data.hpf_inputs, progress, cfg.threads, scene_cache)  # fmt: skip
            tr_vox, tr_gt = np.concatenate([tr_vox, mx_vox]), np.concatenate([tr_gt, mx_gt])
            del mx_vox, mx_gt
    va_vox, va_gt = validation_set(cfg, progress, scene_cache)
    tr_vox16 = torch.from_numpy(tr_vox.astype(np.float16, copy=False))  # halves the pool's memory
    tr_gt_t = torch.from_numpy(tr_gt)
    del tr_vox
    t_data = time.time() - t_start
    model = build(cfg)
    if init_info is not None:
        init_model, init_info["widened_from"] = widen_to(
            init_model, model, torch.Generator().manual_seed(cfg.seed), cfg.widen_noise
        )
        _load_init(model, init_model.state_dict(), cfg.init_modules, init_checkpoint)
        init_info["modules"] = list(cfg.init_modules) or "all"
        model.train()
    model.to(device)
    g = torch.Generator().manual_seed(cfg.seed)
    log: dict = {"config": asdict(cfg), "num_parameters": num_parameters(model), "data_seconds": t_data, "pool_sequences": int(tr_vox16.shape[0]),
                 "init": init_info, "val": [], "loss": []}  # fmt: skip
    if init_info is not None:  # where the run starts from, on the same validation set
        log["val_start"] = evaluate(model, va_vox, va_gt, cfg.loss.burn_in)
        print(
            f"[e2v train] start (init weights): held-out SSIM {log['val_start']['ssim']:.4f} MSE {log['val_start']['mse']:.5f}",
            file=sys.stderr,
            flush=True,
        )
    bar = tqdm(total=steps, desc="training", disable=not progress, file=sys.stderr)
    running = None
    schedule = cosine_lr(cfg.lr, cfg.warmup, cfg.iterations)
    for step, loss_value in optimise(model, tr_vox16, tr_gt_t, steps, schedule, cfg.batch, cfg.chunk, cfg.loss, g, device):
        bar.update(1)
        running = loss_value if running is None else 0.95 * running + 0.05 * loss_value
        if step % 10 == 0:
            log["loss"].append([step, running])
            bar.set_postfix(loss=f"{running:.4f}")
        if (step + 1) % cfg.val_every == 0 or step + 1 == steps:
            v = evaluate(model, va_vox, va_gt, cfg.loss.burn_in)
            v["step"] = step + 1
            v["elapsed_s"] = time.time() - t_start
            v["cpu_s"] = time.process_time() - cpu_start
            log["val"].append(v)
            print(
                f"[e2v train] step {step + 1}: held-out SSIM {v['ssim']:.4f} MSE {v['mse']:.5f} ({v['elapsed_s']:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
            save_checkpoint(out_dir / "model.pt", model, {"train_step": step + 1})
            write_json(out_dir / "train_log.json", log)
    log["train_seconds"] = time.time() - t_start
    log["train_cpu_seconds"] = time.process_time() - cpu_start
    log["steps_run"] = steps
    meta = {
        "train_step": steps,
        "schedule_iterations": cfg.iterations,
        "train_seconds": round(log["train_seconds"], 1),
        "train_cpu_seconds": round(log["train_cpu_seconds"], 1),
        "seed": cfg.seed,
        "val_ssim": log["val"][-1]["ssim"],
    }
    save_checkpoint(out_dir / "model.pt", model, meta)
    write_json(out_dir / "train_log.json", log)
    return log


def dump_config(cfg: TrainConfig) -> str:
    """The config as JSON (recorded in the model card)."""
    return json.dumps(asdict(cfg), indent=1)
