"""Training configuration: one dataclass per part, named presets, resolved config dumped into RUN.

Learning rates and densification follow gsplat's ``simple_trainer`` (1.5.3); the deblur MLP follows
Deblurring-3DGS as SPEC describes it. ``cpu`` is sized for a 320x180, 30-frame scene on 2 cores,
``paper`` is the paper's Stage 1 (10k iterations, full resolution, GPU).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

Method = Literal["3dgs", "deblurgs"]
METHODS: tuple[str, ...] = ("3dgs", "deblurgs")


@dataclass
class LRConfig:
    """Adam learning rates (gsplat simple_trainer defaults)."""

    means: float = 1.6e-4  # times the scene scale; decays exponentially to 1 % over the schedule
    scales: float = 5e-3  # log scales
    quats: float = 1e-3
    opacities: float = 5e-2  # logit opacities
    sh0: float = 2.5e-3
    shN: float = 2.5e-3 / 20
    mlp: float = 1e-3  # deblur MLP, constant (Deblurring-3DGS)


@dataclass
class StrategyConfig:
    """DefaultStrategyFixed densification (gsplat's DefaultStrategy, opacity-reset fix, optional cap)."""

    refine_start_iter: int = 500  # first step that may grow or prune
    refine_stop_iter: int = 15_000  # no growth, pruning or reset from this step on
    refine_every: int = 100  # steps between refinements
    reset_every: int = 3000  # steps between opacity resets
    grow_grad2d: float = 2e-4  # mean screen-space gradient above which a Gaussian grows
    prune_opa: float = 0.005  # prune below this opacity
    cap_max: int = 0  # most Gaussians growth may reach (0: no cap)


@dataclass
class DeblurConfig:
    """The deblur MLP of Deblurring-3DGS (camera-motion variant), as SPEC describes it."""

    n_sub: int = 5  # sub-frame renders averaged into the blurred frame (4 shifted + 1 in place)
    # picks lambda_s / lambda_p (below) when they are None. "real" is the default: handheld motion, as in the
    # simulator's scenes, moves far Gaussians by ~0.2 scene scales during an exposure, which the synthetic
    # gain (0.001) would need raw MLP outputs of ~200 to reach
    motion: Literal["synthetic", "real"] = "real"
    lambda_s: float | None = None  # scale / rotation factor gain (real 0.01, synthetic 0.005)
    lambda_p: float | None = None  # position offset gain, in scene-scale units (real 0.01, synthetic 0.001)
    width: int = 64  # hidden width
    depth: int = 3  # hidden Linear+ReLU layers
    pos_freqs: int = 3  # sin/cos frequencies of the position encoding (18 dims)
    view_freqs: int = 10  # sin/cos frequencies of the view encoding (60 dims)

    def gains(self) -> tuple[float, float]:
        ls = self.lambda_s if self.lambda_s is not None else (0.01 if self.motion == "real" else 0.005)
        lp = self.lambda_p if self.lambda_p is not None else (0.01 if self.motion == "real" else 0.001)
        return ls, lp


@dataclass
class TrainConfig:
    """Everything one training run uses; dumped as RUN/config.json."""

    method: Method = "3dgs"  # 3dgs: L1 + D-SSIM on the blurred frames; deblurgs: + deblur MLP, L_blur
    preset: str = "cpu"  # the preset this config was built from (informational)
    max_steps: int = 3000  # steps of the schedule; --max-steps stops earlier without rescaling it
    max_width: int = 0  # frames wider than this are downscaled by an integer factor (0: full resolution)
    ssim_lambda: float = 0.2  # a of L = (1 - a) L1 + a (1 - SSIM)
    sh_degree: int = 3  # highest SH degree
    sh_degree_interval: int = 1000  # one more SH degree every this many steps
    init_opacity: float = 0.1
    init_scale: float = 1.0  # times the mean distance to the 3 nearest points
    init_min_confidence: float = 0.0  # drop initial points with a lower confidence
    init_max_points: int = 0  # keep at most this many initial points, highest confidence first (0: all)
    lr: LRConfig = field(default_factory=LRConfig)
    strategy: StrategyConfig = field(default_factory=StrategyConfig)
    deblur: DeblurConfig = field(default_factory=DeblurConfig)
    checkpoint_every: int = 500  # steps between kill-safe checkpoints (also on SIGINT / SIGTERM)
    log_every: int = 10  # steps between log lines (JSONL + TensorBoard)
    num_train_renders: int = 3  # training views rendered into RUN/renders/ at the end
    device: Literal["cpu", "cuda"] = "cpu"  # cuda renders with gsplat; cpu with our numba kernels
    threads: int = 2  # torch CPU threads
    seed: int = 0

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _cpu(method: Method) -> TrainConfig:
    # 320x180 (full resolution of the simulator's scenes), a cap of 20k Gaussians and 1500 steps for both
    # methods (the same schedule, so that they differ only in the deblur MLP). On 2 cores (AVX-512) 3dgs
    # takes about 2.5 min on room, deblurgs (5 renders a step) about 8.5: over the 4 min goal,
    # see bench/train.py. gsplat's schedule (refine 500-15000 every 100, reset every 3000 of 30k) shrunk
    # to the shorter run; 3000 steps with a 30k cap scored 19.67 dB on room for 3dgs, 1500 / 20k 19.72.
    return TrainConfig(
        method=method, preset="cpu", max_steps=1500, max_width=320, sh_degree_interval=250,
        strategy=StrategyConfig(refine_start_iter=100, refine_stop_iter=1100, refine_every=50, reset_every=600,
                                cap_max=20_000),
        checkpoint_every=250,
    )


def _paper(method: Method) -> TrainConfig:
    return TrainConfig(method=method, preset="paper", max_steps=10_000, max_width=0, device="cuda",
                       checkpoint_every=1000, log_every=50)


PRESETS = {"cpu": _cpu, "paper": _paper}


def preset(name: str, method: Method) -> TrainConfig:
    """The named preset for ``method``; raises KeyError with the known names."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
    if method not in METHODS:
        raise KeyError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
    return PRESETS[name](method)


def from_json(d: dict[str, Any]) -> TrainConfig:
    """Inverse of :meth:`TrainConfig.to_json`."""
    d = dict(d)
    return TrainConfig(lr=LRConfig(**d.pop("lr")), strategy=StrategyConfig(**d.pop("strategy")),
                       deblur=DeblurConfig(**d.pop("deblur")), **d)
