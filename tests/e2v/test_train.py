"""Training runs end to end (tiny preset) and reproducibly."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from asyncevgs.e2v.checkpoint import load_checkpoint
from asyncevgs.e2v.training.loop import sequence_loss
from asyncevgs.e2v.training.presets import PRESETS
from asyncevgs.e2v.training.train import train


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


def test_a_missing_training_device_is_a_clear_error_before_any_work(tmp_path: Path) -> None:
    from asyncevgs.errors import InputError

    with pytest.raises(InputError, match="unknown training device"):
        train(dataclasses.replace(PRESETS["smoke"], device="tpu"), tmp_path / "x", progress=False)  # type: ignore[arg-type]
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="no CUDA GPU"):
            train(
                dataclasses.replace(PRESETS["smoke-skip"], device="cuda"), tmp_path / "y", progress=False
            )  # a chain: refused before its first stage
        from asyncevgs.cli import main

        for preset in ("smoke", "smoke-soup"):  # the CLI passes --device to presets and to every run of a soup
            assert main(["e2v", "train", "--preset", preset, "--device", "cuda", "--out", str(tmp_path / "y")]) == 1
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


@pytest.mark.gpu
def test_training_on_cuda_follows_the_cpu_run(tmp_path: Path) -> None:
    cfg = dataclasses.replace(PRESETS["smoke-hpf"], iterations=4, val_every=2)
    cpu = train(cfg, tmp_path / "cpu", progress=False)
    gpu = train(dataclasses.replace(cfg, device="cuda"), tmp_path / "gpu", progress=False)
    assert [v["ssim"] for v in gpu["val"]] == pytest.approx([v["ssim"] for v in cpu["val"]], abs=2e-3)
    sd = load_checkpoint(tmp_path / "gpu" / "model.pt").state_dict()  # saved on the CPU, loadable here
    assert all(t.device.type == "cpu" for t in sd.values())


def test_loss_decreases_on_one_batch() -> None:
    from asyncevgs.e2v.training.data import SequenceConfig, make_dataset
    from asyncevgs.e2v.training.loop import build
    from asyncevgs.e2v.training.presets import LossConfig, TrainConfig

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


def test_stage_checkpoint_ends_the_chain_where_it_is_given(tmp_path: Path) -> None:
    from asyncevgs.e2v.training.train import stages

    first = dataclasses.replace(PRESETS["smoke"], iterations=2, val_every=2)
    PRESETS["_first"] = first
    PRESETS["_second"] = dataclasses.replace(first, init="_first", lr=1e-3)
    try:
        third = dataclasses.replace(first, init="_second", lr=5e-4)
        whole = train(third, tmp_path / "whole", progress=False)
        assert (tmp_path / "whole" / "init" / "init" / "model.pt").is_file()
        given = {"_first": tmp_path / "whole" / "init" / "init" / "model.pt"}
        part = train(third, tmp_path / "part", progress=False, stage_checkpoints=given)
        assert not (tmp_path / "part" / "init" / "init").exists() and (tmp_path / "part" / "init" / "model.pt").is_file()
        assert part["val"][-1]["ssim"] == whole["val"][-1]["ssim"]
        sw = load_checkpoint(tmp_path / "whole" / "model.pt").state_dict()
        sp = load_checkpoint(tmp_path / "part" / "model.pt").state_dict()
        assert all(torch.equal(sw[k], sp[k]) for k in sw)
        PRESETS["_third"] = third
        assert stages("_third") == ["_second", "_first"]
    finally:
        for k in ("_first", "_second", "_third"):
            PRESETS.pop(k, None)


def test_stage_chains_and_their_parsing(tmp_path: Path) -> None:
    import pytest

    from asyncevgs.e2v.training.train import parse_stage_checkpoints, stages
    from asyncevgs.errors import InputError

    assert stages("firenet-3d-clean-b-cpu") == ["firenet-3d-clean-a-cpu", "firenet-3d-cpu", "firenet-hpf-cpu"]
    assert stages("smoke") == []
    f = tmp_path / "w.pt"
    f.write_bytes(b"x")
    assert parse_stage_checkpoints([f"firenet-3d-cpu={f}"], stages("firenet-3d-clean-a-cpu")) == {"firenet-3d-cpu": f}
    for bad, msg in (
        (f"firenet-3d-cpu{f}", "NAME=PATH"),
        (f"firenet-cpu={f}", "not a stage"),
        ("firenet-3d-cpu=/no/such.pt", "not found"),
    ):
        with pytest.raises(InputError, match=msg):
            parse_stage_checkpoints([bad], stages("firenet-3d-clean-a-cpu"))


def test_init_modules_take_the_trunk_only() -> None:
    import pytest

    from asyncevgs.e2v.training.loop import _load_init, build
    from asyncevgs.e2v.training.presets import _TRUNK
    from asyncevgs.errors import InputError

    torch.manual_seed(0)
    src = build(PRESETS["smoke-hpf"])
    dst = build(PRESETS["smoke-skip"])
    _load_init(dst, src.state_dict(), _TRUNK, "src.pt")
    own, given = dst.state_dict(), src.state_dict()
    assert all(torch.equal(own[k], given[k]) for k in given if k.split(".")[0] in _TRUNK)
    assert not dst.pred.conv2d.weight.any() and torch.equal(
        dst.gate.weight, build(PRESETS["smoke-skip"]).gate.weight
    )  # output layers keep their start
    plain = build(PRESETS["smoke"])  # 5 input channels: the head does not fit
    with pytest.raises(InputError, match="do not fit"):
        _load_init(dst, plain.state_dict(), _TRUNK, "plain.pt")


def test_smoke_skip_preset_chains_its_first_stage(tmp_path: Path) -> None:
    log = train(PRESETS["smoke-skip"], tmp_path / "s", progress=False)
    assert log["init"]["trained_here"] and log["init"]["modules"] == list(PRESETS["smoke-skip"].init_modules)
    assert load_checkpoint(tmp_path / "s" / "model.pt").cfg.hpf_skip


def test_chunk_loss_pieces_add_up_to_the_whole_sequence() -> None:
    from asyncevgs.e2v.training.data import SequenceConfig, make_dataset
    from asyncevgs.e2v.training.loop import build, chunk_loss
    from asyncevgs.e2v.training.presets import LossConfig, TrainConfig

    cfg = TrainConfig(hpf_skip=True, data=SequenceConfig(width=20, height=20, num_windows=6, hpf_inputs=(1.0, 10.0)))
    vox, gt = make_dataset(range(2), cfg.data, progress=False)
    torch.manual_seed(0)
    model = build(cfg)
    with torch.no_grad():
        model.pred.conv2d.weight.normal_(0, 0.1)  # a non-trivial correction, so the carried state matters
    v, g = torch.from_numpy(vox), torch.from_numpy(gt)
    lc = LossConfig(burn_in=1)
    with torch.no_grad():
        whole, _, _ = chunk_loss(model, v, g, lc)
        a, state, prev = chunk_loss(model, v[:, :4], g[:, :4], lc)
        b, _, _ = chunk_loss(model, v[:, 4:], g[:, 4:], lc, state, prev, burn_in=0)
        cold, _, _ = chunk_loss(model, v[:, 4:], g[:, 4:], lc, burn_in=0)  # without the carried state
    assert torch.allclose(whole * 5, a * 3 + b * 2, rtol=1e-5)
    assert not torch.allclose(whole * 5, a * 3 + cold * 2, rtol=1e-5)


def test_chunk_of_the_whole_length_is_plain_training(tmp_path: Path) -> None:
    cfg = PRESETS["smoke"]
    plain = train(cfg, tmp_path / "a", progress=False)
    whole = train(dataclasses.replace(cfg, chunk=cfg.data.num_windows), tmp_path / "b", progress=False)
    assert plain["val"][-1]["ssim"] == whole["val"][-1]["ssim"]
    pieces = train(dataclasses.replace(cfg, chunk=2), tmp_path / "c", progress=False)
    assert pieces["val"][-1]["ssim"] != plain["val"][-1]["ssim"]


def test_e2vid_with_hpf_inputs_trains(tmp_path: Path) -> None:
    from asyncevgs.e2v.models import E2VIDRecurrent
    from asyncevgs.e2v.training.data import SequenceConfig

    cfg = dataclasses.replace(
        PRESETS["smoke"],
        arch="E2VIDRecurrent",
        base_channels=4,
        norm=None,
        data=SequenceConfig(width=32, height=32, num_windows=5, hpf_inputs=(1.0,)),
    )
    log = train(cfg, tmp_path / "u", progress=False)
    m = load_checkpoint(tmp_path / "u" / "model.pt")
    assert isinstance(m, E2VIDRecurrent) and m.cfg.hpf_inputs == (1.0,) and m.cfg.base_num_channels == 4
    assert 0 < log["val"][-1]["ssim"] < 1
    assert PRESETS["e2vid8-3d-cpu"].arch == "E2VIDRecurrent" and PRESETS["e2vid8-3d-cpu"].data.hpf_inputs == (1.0, 10.0)


def test_mix_scenes_add_a_second_scene_family_to_the_pool(tmp_path: Path) -> None:
    import pytest

    from asyncevgs.e2v.training.data3d import SceneSetConfig
    from asyncevgs.e2v.training.train import stages
    from asyncevgs.errors import InputError

    base = dataclasses.replace(PRESETS["smoke-3d"], train_scenes=1, iterations=1, val_every=1)
    plain = train(base, tmp_path / "plain", progress=False, scene_cache=tmp_path / "cache")
    mixed_cfg = dataclasses.replace(base, mix_scenes=dataclasses.replace(base.scenes, preset="clutter-fine"), mix_train_scenes=1)
    mixed = train(mixed_cfg, tmp_path / "mixed", progress=False, scene_cache=tmp_path / "cache")
    assert mixed["pool_sequences"] == 2 * plain["pool_sequences"]
    assert any(p.name.startswith("clutter-fine_0_") for p in (tmp_path / "cache").iterdir())
    sp, sm = (load_checkpoint(tmp_path / n / "model.pt").state_dict() for n in ("plain", "mixed"))
    assert not all(torch.equal(sp[k], sm[k]) for k in sp)  # the second family reached the batches
    for bad in (
        dataclasses.replace(mixed_cfg, mix_train_scenes=0),
        dataclasses.replace(mixed_cfg, mix_scenes=SceneSetConfig(preset="clutter-fine")),
    ):
        with pytest.raises(InputError, match="mix_scenes"):
            train(bad, tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad").exists()
    # the round-9 preset starts from the shipped clean soup, whose stages follow
    assert stages("firenet-3d-clean-fine-cpu")[:2] == ["firenet-3d-clean-cpu", "firenet-3d-clean-b-cpu"]
