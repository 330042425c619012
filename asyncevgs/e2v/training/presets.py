"""Training recipes of the E2V networks: the run config (``TrainConfig``, ``LossConfig``) and the named
presets of ``asyncevgs e2v train`` (``train.py`` runs them; ``soup.py`` averages several).

Presets (``weights/MODEL_CARD.md`` has the numbers of each): ``firenet-cpu``: plain FireNet;
``firenet-hpf-cpu``: FireNet with two high-pass-filter input channels; ``firenet-hpf-long-cpu``:
``firenet-hpf-cpu`` followed by a second stage on a larger pool with long hpf histories;
``firenet-skip-cpu``: the residual FireNet (``hpf_skip``) on long sequences trained in chunks;
``firenet-3d-cpu``: ``firenet-hpf-cpu`` fine-tuned on 3D-simulator scenes (``data3d.py``, the shipped
general network); ``firenet-3d-clean-{a,b,c,d}-cpu``: its weights fine-tuned on clean scenes only, the
clean network's stages, trained and averaged in one command by the soup ``firenet-3d-clean-cpu``;
``firenet-3d-clean-fine-cpu``: that soup fine-tuned on clean scenes plus scenes of ``clutter-fine``,
rooms with fine regular structure; ``firenet-3d-clean-wide-cpu``: the same run with the network
widened to 32 channels (``widen.py``); ``smoke*``: tiny runs for the tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from asyncevgs.e2v.training.data import SequenceConfig
from asyncevgs.e2v.training.data3d import SceneSetConfig


@dataclass
class LossConfig:
    """Weights of the loss terms."""

    w_ssim: float = 1.0  # (1 - SSIM) of the brightness-fitted output
    w_abs: float = 0.2  # L1 of the raw output (keeps it in range)
    w_temp: float = 0.5  # L1 of temporal differences against the GT's
    burn_in: int = 2  # first windows of a sequence left out of the loss (no state yet)
    # L1 of the residual FireNet's correction (pre-activation units, hpf_skip models only): a prior that
    # the chosen filter carries the image and the network only mends it
    w_correction: float = 0.0


@dataclass
class TrainConfig:
    """One training run."""

    arch: Literal["FireNet", "E2VIDRecurrent"] = "FireNet"  # model family
    base_channels: int = 16  # FireNet width (E2VID: base_num_channels)
    norm: Literal["BN", "IN"] | None = "BN"  # E2VID only: normalisation of its layers (BN | IN | None; BN as released)
    hpf_skip: bool = False  # FireNet: residual output on the hpf input states (models.FireNet); needs data.hpf_inputs
    trunk_hpf: bool = True  # FireNet with hpf_skip: the layers below the output see the hpf states too
    train_sequences: int = 320  # simulated training pool size
    val_sequences: int = 24  # held-out sequences (held-out pictures / texture seeds)
    data: SequenceConfig = field(
        default_factory=SequenceConfig
    )  # how sequences are simulated (and the model inputs: num_bins, hpf_inputs)
    # 3D-simulator scenes (data3d.py) instead of the planar generator: the pool is train_scenes scenes
    # (seeds seed * 100000..), validation val_scenes others (seeds VAL_SCENE_SEED..); None: planar data
    scenes: SceneSetConfig | None = None
    train_scenes: int = 0  # with scenes: training scenes (each ~ duration_s * gt_hz / seq_windows sequences)
    val_scenes: int = 0  # with scenes: held-out validation scenes
    # with scenes: a second family of training scenes (e.g. another preset) added to the pool, mix_train_scenes
    # of them (seeds seed * 100000.. as well); validation stays on the first family
    mix_scenes: SceneSetConfig | None = None
    mix_train_scenes: int = 0
    iterations: int = 900  # optimiser steps
    batch: int = 8  # sequences per step
    # > 0: truncated back-propagation through time: each step runs the next `chunk` windows of the
    # batch's sequences, carrying the recurrent state (cut from the graph) over from the previous step;
    # a new batch is drawn when its sequences end. 0: each step runs whole sequences
    chunk: int = 0
    lr: float = 2e-3  # Adam peak learning rate (cosine decay to 5 %)
    warmup: int = 30  # linear warm-up steps
    loss: LossConfig = field(default_factory=LossConfig)
    val_every: int = 100  # steps between held-out evaluations
    threads: int = 1  # torch CPU threads and data-simulation processes (the machines are shared)
    # where the network trains: cuda needs a CUDA build of torch and a GPU (the data pool stays in host memory,
    # each batch moves per step); only cpu runs are bit-for-bit repeatable
    device: Literal["cpu", "cuda"] = "cpu"
    seed: int = 0  # seeds data, initialisation and batches
    init: str | None = None  # preset trained first (same seed, same command) whose weights start this run
    init_modules: tuple[str, ...] = ()  # top-level modules taken from the init weights (() = all); the rest keep their fresh init
    # FireNet init weights narrower than base_channels are widened to it first (widen.py, Net2WiderNet: the
    # same function); the copied channels' incoming weights get this much noise (relative std) to part them
    widen_noise: float = 0.05


_TRUNK = ("head", "G1", "R1", "G2", "R2")  # FireNet layers below the output
VAL_SCENE_SEED = 900_000  # first seed of the 3D validation scenes (training scenes use seed * 100000 + i, seed < 9)


def _clean_stage(train_scenes: int, iterations: int, lr: float, val_every: int, init: str) -> TrainConfig:
    """A stage of the clean network's recipe: firenet-3d-cpu's setup on clean clutter scenes only."""
    return TrainConfig(
        data=SequenceConfig(hpf_inputs=(1.0, 10.0)),
        scenes=SceneSetConfig(seq_windows=256, noise="clean"),
        train_scenes=train_scenes,
        val_scenes=4,
        iterations=iterations,
        batch=4,
        chunk=16,
        lr=lr,
        warmup=0,
        val_every=val_every,
        init=init,
    )


_FINE = replace(  # round 9's run (see PRESETS)
    _clean_stage(48, 1000, 1e-4, 250, "firenet-3d-clean-cpu"),
    mix_scenes=SceneSetConfig(preset="clutter-fine", seq_windows=256, noise="clean"),
    mix_train_scenes=32,
)

PRESETS: dict[str, TrainConfig] = {
    "firenet-cpu": TrainConfig(),  # plain FireNet (voxel grid only), ~35 min on one CPU core
    "firenet-hpf-cpu": TrainConfig(data=SequenceConfig(hpf_inputs=(1.0, 10.0)), iterations=700),  # + 2 hpf input channels
    # second stage (issue 4, round 2): continues firenet-hpf-cpu's weights on twice the pool, half of it
    # with long event histories in the hpf inputs (pre-roll), 600 more steps at half the peak lr
    "firenet-hpf-long-cpu": TrainConfig(
        train_sequences=640,
        data=SequenceConfig(hpf_inputs=(1.0, 10.0), preroll_fraction=0.5),
        iterations=600,
        lr=1e-3,
        warmup=20,
        init="firenet-hpf-cpu",
    ),
    # round 3 (issue 4, not shipped): the residual FireNet (hpf_skip: it starts as the filter bank with
    # the gate's spread rule and learns a correction), fresh, on long sequences: 128 windows (hand shake for
    # 3D-like event rates) trained by truncated back-propagation through time in pieces of 16 windows, 3/4
    # of them after a pre-roll of random length (the filters must be up to a second old, as in a
    # recording, while 128 dense windows span only ~0.1-0.3 s)
    "firenet-skip-cpu": TrainConfig(
        hpf_skip=True,
        trunk_hpf=False,
        train_sequences=256,
        val_sequences=16,
        chunk=16,
        iterations=640,
        lr=2e-3,
        warmup=30,
        loss=LossConfig(w_correction=0.05),
        data=SequenceConfig(
            hpf_inputs=(1.0, 10.0),
            num_windows=128,
            events_per_pixel=(0.1, 0.6),
            shake_px=(4.0, 20.0),
            preroll_fraction=0.75,
            preroll_start="random",
        ),
    ),
    # round 4 (issue 4, the shipped weights): firenet-hpf-cpu's weights fine-tuned on 3D-simulator
    # scenes of the random clutter preset (none of the benchmark presets): 48 scenes of 1 s at 96x54,
    # half clean, one window per 1 ms GT interval, 256-window sequences (the filters carry the scene's
    # history before them) trained in pieces of 16 windows
    "firenet-3d-cpu": TrainConfig(
        data=SequenceConfig(hpf_inputs=(1.0, 10.0)),
        scenes=SceneSetConfig(seq_windows=256),
        train_scenes=48,
        val_scenes=4,
        iterations=800,
        batch=4,
        chunk=16,
        lr=5e-4,
        warmup=0,
        val_every=200,
        init="firenet-hpf-cpu",
    ),
    # the same for the residual FireNet (hpf_skip) on firenet-hpf-cpu's trunk (round 4, not shipped:
    # better on clean 3D scenes, worse on noisy ones and on the planar generator; MODEL_CARD.md)
    "firenet-3d-skip-cpu": TrainConfig(
        hpf_skip=True,
        data=SequenceConfig(hpf_inputs=(1.0, 10.0)),
        scenes=SceneSetConfig(seq_windows=256),
        train_scenes=48,
        val_scenes=4,
        iterations=800,
        batch=4,
        chunk=16,
        lr=5e-4,
        warmup=0,
        val_every=200,
        init="firenet-hpf-cpu",
        init_modules=_TRUNK,
    ),
    # round 5 (issue 4, not shipped): an E2VID-class recurrent UNet (3 stride-2 encoders, base width 8,
    # 671k parameters, no normalisation) with the two hpf input channels, from scratch on the same scenes
    "e2vid8-3d-cpu": TrainConfig(
        arch="E2VIDRecurrent",
        base_channels=8,
        norm=None,
        data=SequenceConfig(hpf_inputs=(1.0, 10.0)),
        scenes=SceneSetConfig(seq_windows=256),
        train_scenes=48,
        val_scenes=4,
        iterations=1200,
        batch=4,
        chunk=16,
        lr=1e-3,
        warmup=30,
        val_every=300,
    ),
    # round 6 (issue 4, the shipped clean network, weights/firenet_asyncevgs_clean.pt): the round-4 weights
    # fine-tuned on the clean clutter scenes only (the even seeds as in round 4, the odd ones simulated
    # clean): stage a 1200 steps at lr 3e-4, stage b 1200 more at 2e-4; from b two runs, c on 96 scenes
    # (a 4000-step schedule at 2e-4, taken after 2000: --stop-after 2000) and d on the 48 (a 2000-step
    # schedule at 1.5e-4, taken after 1000: --stop-after 1000); the shipped file is the mean of their
    # weights (e2v average). Sharper on noise-free streams,
    # poor on noisy ones: e2v run picks it per stream with the noise gate (gate.py)
    "firenet-3d-clean-a-cpu": _clean_stage(48, 1200, 3e-4, 400, "firenet-3d-cpu"),
    "firenet-3d-clean-b-cpu": _clean_stage(48, 1200, 2e-4, 600, "firenet-3d-clean-a-cpu"),
    "firenet-3d-clean-c-cpu": _clean_stage(96, 4000, 2e-4, 1000, "firenet-3d-clean-b-cpu"),
    "firenet-3d-clean-d-cpu": _clean_stage(48, 2000, 1.5e-4, 1000, "firenet-3d-clean-b-cpu"),
    # round 9 (issue 4): the soup firenet-3d-clean-cpu (round 6) fine-tuned 1000 steps at 1e-4 on its 48 clean
    # clutter scenes plus 32 clean scenes of clutter-fine (the same rooms with racks of thin boxes, grids of
    # panels and slatted screens: regular fine detail, which clutter rarely shows and the clean network smoothed)
    "firenet-3d-clean-fine-cpu": _FINE,
    # round 10 (issue 4): the same run with the network widened 16 -> 32 channels (Net2WiderNet from the soup,
    # widen.py: it starts as the shipped clean network); does capacity help where data did not?
    "firenet-3d-clean-wide-cpu": replace(_FINE, base_channels=32),
    "smoke": TrainConfig(
        train_sequences=4,
        val_sequences=2,
        data=SequenceConfig(width=32, height=32, num_windows=5),
        iterations=3,
        batch=2,
        val_every=2,
        warmup=1,
        loss=LossConfig(burn_in=1),
    ),
    "smoke-hpf": TrainConfig(
        train_sequences=4,
        val_sequences=2,
        data=SequenceConfig(width=32, height=32, num_windows=5, hpf_inputs=(1.0, 10.0)),
        iterations=2,
        batch=2,
        val_every=2,
        warmup=1,
        loss=LossConfig(burn_in=1),
    ),
    "smoke-skip": TrainConfig(
        hpf_skip=True,
        train_sequences=4,
        val_sequences=2,
        batch=2,
        val_every=2,
        warmup=1,
        iterations=3,
        chunk=3,
        loss=LossConfig(burn_in=1),
        data=SequenceConfig(width=32, height=32, num_windows=6, hpf_inputs=(1.0, 10.0), shake_px=(2.0, 5.0)),
        init="smoke-hpf",
        init_modules=_TRUNK,
    ),
    "smoke-3d": TrainConfig(
        data=SequenceConfig(hpf_inputs=(1.0, 10.0)),
        scenes=SceneSetConfig(width=24, height=16, duration_s=0.05, gt_hz=200.0, seq_windows=4, texture_size=32),
        train_scenes=2,
        val_scenes=1,
        iterations=2,
        batch=2,
        chunk=2,
        warmup=1,
        val_every=2,
        loss=LossConfig(burn_in=1),
    ),
}
