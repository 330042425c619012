"""Training runs end to end (tiny preset) and reproducibly."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch

from asyncevgs.e2v.checkpoint import load_checkpoint
from asyncevgs.e2v.train import PRESETS, sequence_loss, train


def test_smoke_training_reproducible(tmp_path: Path) -> None:
    cfg = PRESETS["smoke"]
    log_a = train(cfg, tmp_path / "a", progress=False)
    log_b = train(cfg, tmp_path / "b", progress=False)
    assert log_a["val"][-1]["ssim"] == log_b["val"][-1]["ssim"]
    sa = load_checkpoint(tmp_path / "a" / "model.pt").state_dict()
    sb = load_checkpoint(tmp_path / "b" / "model.pt").state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert json.loads((tmp_path / "a" / "train_log.json").read_text())["num_parameters"] == log_a["num_parameters"]
    log_c = train(dataclasses.replace(cfg, seed=1), tmp_path / "c", progress=False)
    assert log_c["val"][-1]["ssim"] != log_a["val"][-1]["ssim"]


def test_loss_decreases_on_one_batch() -> None:
    from asyncevgs.e2v.data import SequenceConfig, make_dataset
    from asyncevgs.e2v.train import LossConfig, TrainConfig, build

    cfg = TrainConfig(data=SequenceConfig(width=24, height=24, num_windows=4))
    vox, gt = make_dataset(range(2), cfg.data, progress=False)
    torch.manual_seed(0)
    model = build(cfg)
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    v, g = torch.from_numpy(vox), torch.from_numpy(gt)
    first = None
    for _ in range(25):
        loss = sequence_loss(model, v, g, LossConfig(burn_in=1))
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.9 * first


def test_stop_after_equals_the_full_runs_intermediate(tmp_path: Path) -> None:
    cfg = dataclasses.replace(PRESETS["smoke"], iterations=4, val_every=2)
    train(cfg, tmp_path / "full", progress=False)
    log = json.loads((tmp_path / "full" / "train_log.json").read_text())
    part = train(cfg, tmp_path / "part", progress=False, stop_after=2)
    assert part["steps_run"] == 2 and part["val"][-1]["ssim"] == log["val"][0]["ssim"]


def test_init_stage_and_init_checkpoint_agree(tmp_path: Path) -> None:
    first = dataclasses.replace(PRESETS["smoke"], iterations=2, val_every=2)
    PRESETS["_first"] = first
    try:
        second = dataclasses.replace(first, init="_first", lr=1e-3)
        chained = train(second, tmp_path / "chain", progress=False)
        assert chained["init"]["trained_here"]
        solo = train(second, tmp_path / "solo", progress=False, init_checkpoint=tmp_path / "chain" / "init" / "model.pt")
        assert not solo["init"]["trained_here"] and solo["init"]["sha256"] == chained["init"]["sha256"]
        assert solo["val"][-1]["ssim"] == chained["val"][-1]["ssim"]
        fresh = train(dataclasses.replace(second, init=None), tmp_path / "fresh", progress=False)
        assert fresh["init"] is None and fresh["val"][-1]["ssim"] != chained["val"][-1]["ssim"]
    finally:
        del PRESETS["_first"]
