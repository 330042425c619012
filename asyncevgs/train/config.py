"""Training configuration: one dataclass per part, named presets, resolved config dumped into RUN.

Learning rates and densification follow gsplat's ``simple_trainer`` (1.5.3); the deblur MLP follows
Deblurring-3DGS as SPEC describes it, the blur proposal network BAGS (``asyncevgs/train/bags.py``).
``cpu`` is sized for a 320x180, 30-frame scene on 2 cores, ``demo`` is ``cpu`` at 160 px with shorter
schedules (``asyncevgs demo``'s 10-minute budget), ``paper`` is the paper's schedule (Stage 1 10k
iterations, Stage 2 30k, full resolution, GPU).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

Method = Literal[
    "3dgs", "bags", "deblurgs", "lsenerf", "ours", "ours-no-pose-opt", "ours-no-reg-r", "ours-no-struct", "ours-no-reg-e"
]
METHODS: tuple[str, ...] = (
    "3dgs",
    "bags",
    "deblurgs",
    "lsenerf",
    "ours",
    "ours-no-pose-opt",
    "ours-no-reg-r",
    "ours-no-struct",
    "ours-no-reg-e",
)
# the ablations: which part of ``ours`` each one turns off
ABLATIONS = {"ours-no-pose-opt": "pose_opt", "ours-no-reg-r": "reg_r", "ours-no-struct": "struct", "ours-no-reg-e": "reg_e"}


def is_event_method(method: str) -> bool:
    """Methods that train on event views (Stage 2's loop): lsenerf, ours and its ablations."""
    return method == "lsenerf" or method.startswith("ours")


def has_stage1(method: str) -> bool:
    """Methods whose Stage 2 needs a frozen Stage 1 model (G_ref): ours and its ablations."""
    return method.startswith("ours")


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
class BagsConfig:
    """The Blur Proposal Network of BAGS (Peng et al. 2024) and its coarse-to-fine schedule (``bags`` only).

    Defaults are BAGS' (its code's kernel sizes, widths, mask weight and lr); the scale steps are set by
    the presets (their schedules are shorter than BAGS' 46k steps)."""

    kernel_sizes: tuple[int, ...] = (5, 9, 17)  # per-pixel blur kernel size (odd) of each scale, coarse to fine
    downscales: tuple[int, ...] = (4, 2, 1)  # training-image downscale of each scale (the last is 1: full training size)
    scale_steps: tuple[int, ...] = (3000, 6000)  # steps at which training moves to the next scale (one fewer than scales)
    warmup_steps: int = 250  # steps before the BPN is used: plain L1 + D-SSIM on the sharp render (first scale)
    embed_dim: int = 32  # per-view learnt embedding
    pos_freqs: int = 4  # sin/cos frequencies of the pixel-position encoding (4 * pos_freqs channels)
    feat_channels: int = 64  # hidden channels of the colour (+ depth) feature CNN
    feat_kernel: int = 5  # conv size of that CNN's first two layers (its last is 3x3)
    feat_out: int = 32  # channels of its output features
    hidden: int = 64  # width of the 1x1-conv trunk (one layer per scale reached)
    use_depth: bool = True  # the CNN also sees the render's expected depth (min-max normalised, detached)
    mask_weight: float = 1e-3  # weight of the mask regulariser mean(m) (keeps the blur where the frame needs it)
    lr: float = 5e-4  # Adam learning rate of the BPN (constant)

    def __post_init__(self) -> None:  # JSON gives lists; tuples keep configs comparable
        self.kernel_sizes = tuple(int(k) for k in self.kernel_sizes)
        self.downscales = tuple(int(d) for d in self.downscales)
        self.scale_steps = tuple(int(s) for s in self.scale_steps)


@dataclass
class LossWeights:
    """Stage 2's loss weights (paper Sec. 4); 0 removes a term (its gradient is exactly zero)."""

    blur: float = 1.0  # L_blur on the RGB views (deblur MLP, N sub-frames)
    struct: float = 0.2  # L_struct: W-weighted SSIM_cs of structure maps, render vs E2V frame
    evs: float = 0.002  # L_evs: log-intensity change vs c x signed event counts, consecutive event views
    reg_r: float = 0.2  # L_reg-r: own-pose render vs its sub-frames and the blurred input, Gaussian-blurred
    reg_e: float = 1.0  # L_reg-e: event-view render vs the frozen Stage 1 model's (G_ref)


@dataclass
class Stage2Config:
    """Event supervision and pose refinement (lsenerf, ours and its ablations)."""

    weights: LossWeights = field(default_factory=LossWeights)
    stage1_steps: int = 10_000  # ours: Stage 1's (deblurgs) schedule; its preset otherwise
    # ours: Stage 1's frames are downscaled to at most this width (0: as Stage 2). G_ref is a colour reference
    # (the paper: "poor structural quality" but reliable colour); Gaussians are resolution-free, so a G_ref
    # trained at a lower resolution still renders at the event views' full size
    stage1_max_width: int = 0
    contrast: float | None = None  # c of L_evs; None: the scene's event_camera.contrast_threshold, 0.2 if unknown
    learn_contrast: bool = False  # optimise c (log-parametrised, Adam) instead of keeping it fixed
    contrast_lr: float = 1e-3  # Adam lr of log c when learnt
    # L_evs linearises the renders (fit to display-encoded RGB frames) as render ** evs_gamma before the log: event
    # pixels see linear light. 2.2: a phone's sRGB-like curve (the simulator's RGB camera); 1: the paper's formula
    evs_gamma: float = 2.2
    evs_eps: float = 1e-6  # the offset of L_evs's log(I + eps) (SPEC's 1e-6)
    pose_opt: bool = True  # refine every RGB and event view's pose (gsplat's 9-D delta)
    # Adam lr of the pose deltas (gsplat simple_trainer's). On room's cpu preset 3.3e-4 (scaled to 900 steps from
    # 30k) cost 0.5 dB against no refinement and raised the RGB rotation error from 0.27 to 0.36 deg
    pose_lr: float = 1e-5
    pose_reg: float = 1e-6  # Adam weight decay of the pose deltas (gsplat's pose_opt_reg)
    # densification's gradient statistics from the RGB views only (False), or also from each event render as a camera
    # of its own (True). gsplat averages a Gaussian's screen-space gradient over the cameras that see it; an event
    # render whose loss is small adds a near-zero sample. On desk (cpu preset, rig poses, L_evs with evs_gamma 2.2)
    # lsenerf then grew 12.3k Gaussians instead of 19.5k and scored 22.12 dB; RGB-only statistics: 24.13 dB (session
    # 19; session 18's row with both old choices: 12.8k, 21.45 dB). ours 25.18 -> 25.52. The paper preset keeps this
    # and evs_gamma too: they depart from the paper's formula on purpose
    densify_from_events: bool = False
    event_pairs_per_step: int = 1  # consecutive event-view pairs per step (2 event renders each, both get every term)
    reg_blur_sigma: float = 2.0  # g of L_reg-r: Gaussian blur sigma in training pixels (the paper leaves it open)
    # L_reg-e compares Gaussian-blurred renders (sigma in training pixels of the event views; 0: as they are, the
    # paper's): G_ref is a colour reference, and a low-resolution one lacks the detail L_struct and L_evs give the
    # model. Desk, cpu preset, one run: sigma 2 gave 25.61 dB against 25.52 (dropping L_reg-e: 25.74)
    reg_e_blur_sigma: float = 0.0
    struct_dilation: int = 0  # W: max-pool dilation kernel (0: none)
    # L_reg-e: G_ref's render of an event view is cached and redrawn at the view's current (refined) pose once
    # it is this many steps old (0: every time). G_ref is frozen, so only pose refinement can change it.
    ref_refresh_every: int = 100


@dataclass
class TrainConfig:
    """Everything one training run uses; dumped as RUN/config.json."""

    # 3dgs: L1 + D-SSIM on the blurred frames; bags: + the blur proposal network (per-pixel kernels and mask on the
    # sharp render); deblurgs: + deblur MLP, L_blur; lsenerf: deblurgs + L_evs on the event views; ours: Stage 1
    # (deblurgs) then Stage 2 (all five losses, pose refinement); ours-no-*: ablations
    method: Method = "3dgs"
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
    bags: BagsConfig = field(default_factory=BagsConfig)
    stage2: Stage2Config = field(default_factory=Stage2Config)
    checkpoint_every: int = 500  # steps between kill-safe checkpoints (also on SIGINT / SIGTERM)
    log_every: int = 10  # steps between log lines (JSONL + TensorBoard)
    num_train_renders: int = 3  # training views rendered into RUN/renders/ at the end
    device: Literal["cpu", "cuda"] = "cpu"  # cuda renders with gsplat; cpu with our numba kernels
    threads: int = 2  # torch CPU threads
    seed: int = 0

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _cpu_strategy(steps: int) -> StrategyConfig:
    # gsplat's schedule (refine 500-15000 every 100, reset every 3000 of 30k) shrunk to a short run
    return StrategyConfig(
        refine_start_iter=max(steps // 15, 20),
        refine_stop_iter=steps * 11 // 15,
        refine_every=50,
        reset_every=int(steps * 0.4),
        cap_max=20_000,
    )


# the cpu preset of ours: Stage 2 steps (one RGB view and one event-view pair each) and Stage 1's (deblurgs)
# steps and width. G_ref's quality matters (room, bench/quality.py: a 400-step full-resolution Stage 1 gave ours
# 20.21 dB, the 1500-step deblurgs baseline as G_ref 20.80, 1500 steps at 160 px 21.01). Stage 2's length matters
# more (session 17, room, same G_ref: 900 steps 21.28 dB, 1500 steps 22.27, 1800 steps 22.03; deblurgs itself
# fell from 21.38 to 20.45 at 3000 steps, so the gain is not the step count alone). On a quiet 2-core AVX-512
# machine Stage 1 takes ~140 s (its step is bound by the Gaussian count, not the pixels: 93 ms at 160 px as at
# 320) and a Stage 2 step ~165 ms, so 1500 + 1500 steps stay within the 8 min at 320x180. lsenerf keeps
# the schedule of deblurgs, the baseline it extends (1500 steps on cpu, 10k on paper).
CPU_STAGE2 = {"steps": 1500, "stage1_steps": 1500, "stage1_max_width": 160}


def _cpu(method: Method) -> TrainConfig:
    # 320x180 (full resolution of the simulator's scenes), a cap of 20k Gaussians and 1500 steps for 3dgs and
    # deblurgs (the same schedule, so that they differ only in the deblur MLP). On 2 cores (AVX-512, quiet machine)
    # 3dgs takes about 40 s on room, deblurgs (5 renders a step) about 2.4 min (the goal: 4 min), see
    # bench/train.py. 3000 steps with a 30k cap scored 19.67 dB on room for 3dgs, 1500 / 20k 19.72.
    steps, s2 = 1500, Stage2Config()
    if method.startswith("ours"):
        steps = CPU_STAGE2["steps"]
        s2 = dataclasses.replace(s2, stage1_steps=CPU_STAGE2["stage1_steps"], stage1_max_width=CPU_STAGE2["stage1_max_width"])
    return _with_method(
        TrainConfig(
            method=method,
            preset="cpu",
            max_steps=steps,
            max_width=320,
            sh_degree_interval=max(steps // 6, 1),
            strategy=_cpu_strategy(steps),
            checkpoint_every=250,
            stage2=s2,
        )
    )


# the demo preset (``asyncevgs demo``): the cpu preset's methods trained at half the simulator's resolution
# (frames downscaled to 160 px wide; test views are compared at that size), with shorter schedules and a 12k
# Gaussian cap, so that the whole chain (simulate -> e2v -> poses -> ours -> 3dgs -> two evaluations) fits
# 10 min on 2 cores. lsenerf keeps the deblurgs schedule, as on cpu. On room (AVX-512): Stage 1 800 / Stage 2 600
# steps gave ours 20.95 dB / 0.715 against 3dgs' 20.24 / 0.648 in 558-627 s end to end (at the budget's edge);
# 600 / 450 was faster (335 s for what reran) but fell to 19.23 / 0.561, below 3dgs: the shrunk densification
# schedule (an opacity reset at step 180 of 450) pruned Stage 2 to 6.5k Gaussians.
DEMO = {"max_width": 160, "steps": 1500, "ours_steps": 600, "stage1_steps": 800, "cap_max": 12_000}


def _demo(method: Method) -> TrainConfig:
    cfg = _cpu(method)
    ours = method.startswith("ours")
    steps = DEMO["ours_steps"] if ours else DEMO["steps"]
    s2 = cfg.stage2
    if ours:
        s2 = dataclasses.replace(s2, stage1_steps=DEMO["stage1_steps"], stage1_max_width=DEMO["max_width"])
    return _with_method(
        dataclasses.replace(
            cfg,
            preset="demo",
            max_steps=steps,
            max_width=DEMO["max_width"],
            sh_degree_interval=max(steps // 6, 1),
            strategy=dataclasses.replace(_cpu_strategy(steps), cap_max=DEMO["cap_max"]),
            stage2=s2,
        )
    )


def _paper(method: Method) -> TrainConfig:
    # Stage 1 10k iterations, Stage 2 30k (paper Sec. 4), gsplat's learning rates and densification
    steps = 30_000 if method.startswith("ours") else 10_000
    return _with_method(
        TrainConfig(
            method=method,
            preset="paper",
            max_steps=steps,
            max_width=0,
            device="cuda",
            checkpoint_every=1000,
            log_every=50,
            stage2=Stage2Config(stage1_steps=10_000),
        )
    )


# bags' BPN per preset: paper keeps BAGS' sizes (kernels 5 / 9 / 17 at 1/4, 1/2 and full resolution, 64-channel
# 5x5 convs, a 64-wide trunk); cpu and demo shrink the CNN (16-channel 3x3 convs, a 16-wide trunk) and the kernels
# to about the simulator's blur (12 px mean at 320 px: 3 / 6 / 12 px at the three scales; demo's 160 px halves
# it). Measured at 320x180 on one core (BPN forward + backward): 13x13 kernels with a 32-wide trunk ~0.45 s,
# 9x9 with a 16-wide one ~0.21 s; a full-size cpu step on a 2.6k-Gaussian 320x180 toy took 0.37-0.45 s, 3dgs'
# 0.06-0.07 and deblurgs' 0.17 (whose 5 renders grow with the Gaussians: 0.25-0.39 s on room). The scales keep BAGS' warm-up (250 steps of 10k) and give each coarse scale a tenth of the
# schedule (BAGS' code: 3k steps each, then a fine scale with its learning-rate schedule restarted).
BAGS_SIZES: dict[str, dict[str, Any]] = {
    "cpu": dict(kernel_sizes=(5, 7, 9), feat_channels=16, feat_kernel=3, feat_out=16, hidden=16, embed_dim=16),
    "demo": dict(kernel_sizes=(3, 5, 7), feat_channels=16, feat_kernel=3, feat_out=16, hidden=16, embed_dim=16),
}


def _with_method(cfg: TrainConfig) -> TrainConfig:
    """What a method name turns off: lsenerf refines no poses (Deblurring-3DGS + L_evs); an ablation
    zeroes its loss weight or turns pose refinement off. bags gets its preset's BPN and scale schedule."""
    if cfg.method == "bags":
        n = cfg.max_steps
        b = BagsConfig(**BAGS_SIZES.get(cfg.preset, {}), scale_steps=(n // 10, n // 5), warmup_steps=n // 40)
        cfg = dataclasses.replace(cfg, bags=b)
    s2 = cfg.stage2
    if cfg.method == "lsenerf":
        s2 = dataclasses.replace(s2, pose_opt=False, weights=dataclasses.replace(s2.weights, struct=0.0, reg_r=0.0, reg_e=0.0))
    off = ABLATIONS.get(cfg.method)
    if off == "pose_opt":
        s2 = dataclasses.replace(s2, pose_opt=False)
    elif off is not None:
        s2 = dataclasses.replace(s2, weights=dataclasses.replace(s2.weights, **{off: 0.0}))
    return dataclasses.replace(cfg, stage2=s2)


def stage1_config(cfg: TrainConfig) -> TrainConfig:
    """ours' Stage 1: its preset's deblurgs run, ``cfg.stage2.stage1_steps`` long (same seed, device,
    resolution, threads and deblur MLP settings; on the cpu and demo presets the densification schedule is
    shrunk to the shorter run)."""
    base = preset(cfg.preset, "deblurgs") if cfg.preset in PRESETS else TrainConfig(method="deblurgs")
    n = cfg.stage2.stage1_steps
    if cfg.preset in ("cpu", "demo"):  # the densification schedule shrunk to Stage 1's length, the preset's cap kept
        strategy = dataclasses.replace(_cpu_strategy(n), cap_max=base.strategy.cap_max)
        base = dataclasses.replace(base, strategy=strategy, sh_degree_interval=max(n // 6, 1))
    return dataclasses.replace(
        base,
        max_steps=n,
        seed=cfg.seed,
        device=cfg.device,
        threads=cfg.threads,
        max_width=cfg.stage2.stage1_max_width or cfg.max_width,
        deblur=cfg.deblur,
    )


PRESETS = {"cpu": _cpu, "demo": _demo, "paper": _paper}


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
    s2 = dict(d.pop("stage2", {}) or {})
    if is_event_method(str(d.get("method", ""))) and s2:
        # written before session 19: L_evs on the renders as they were, event renders in densification
        # (so that --resume of such a run refuses the new defaults instead of switching mid-run)
        s2.setdefault("evs_gamma", 1.0)
        s2.setdefault("evs_eps", 1e-6)
        s2.setdefault("densify_from_events", True)
    weights = LossWeights(**s2.pop("weights", {}))
    return TrainConfig(
        lr=LRConfig(**d.pop("lr")),
        strategy=StrategyConfig(**d.pop("strategy")),
        deblur=DeblurConfig(**d.pop("deblur")),
        bags=BagsConfig(**d.pop("bags", {})),
        stage2=Stage2Config(weights=weights, **s2),
        **d,
    )
