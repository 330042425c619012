"""Soup recipes: one command trains the common start, the members, and their average."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from asyncevgs.e2v.checkpoint import average_checkpoints, load_checkpoint
from asyncevgs.e2v.training.presets import PRESETS
from asyncevgs.e2v.training.soup import SOUPS, SoupRecipe
from asyncevgs.e2v.training.train import train_soup
from asyncevgs.errors import InputError


def _state(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path).state_dict()


def _equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_soup_is_the_mean_of_members_from_one_start(tmp_path: Path) -> None:
    log = train_soup(SOUPS["smoke-soup"], tmp_path / "a", progress=False)
    init_sha = log["init"]["sha256"]
    assert log["init"]["trained_here"] and len(log["members"]) == 2
    for i, m in enumerate(log["members"]):
        member_log = json.loads((tmp_path / "a" / f"member{i}" / "train_log.json").read_text())
        assert member_log["init"]["sha256"] == init_sha  # every member starts from the one init stage
    assert (
        log["members"][0]["stop_after"] == 1
        and json.loads((tmp_path / "a" / "member0" / "train_log.json").read_text())["steps_run"] == 1
    )
    mean = average_checkpoints([tmp_path / "a" / f"member{i}" / "model.pt" for i in range(2)]).state_dict()
    assert _equal(_state(tmp_path / "a" / "model.pt"), mean)
    m0, m1 = (_state(tmp_path / "a" / f"member{i}" / "model.pt") for i in range(2))
    assert not _equal(m0, m1)  # the members differ, so the mean is not just a copy
    ckpt = torch.load(tmp_path / "a" / "model.pt", weights_only=True)
    assert [e["preset"] for e in ckpt["average_of"]] == ["smoke-hpf", "smoke-hpf"] and ckpt["val_ssim"] == log["val"][-1]["ssim"]
    assert [e["sha256"] for e in ckpt["average_of"]] == [m["sha256"] for m in log["members"]]
    assert json.loads((tmp_path / "a" / "train_log.json").read_text())["recipe"]["init"] == "smoke-hpf"


def test_soup_from_an_init_checkpoint_equals_the_whole_recipe(tmp_path: Path) -> None:
    train_soup(SOUPS["smoke-soup"], tmp_path / "whole", progress=False)
    log = train_soup(
        SOUPS["smoke-soup"], tmp_path / "part", progress=False, init_checkpoint=tmp_path / "whole" / "init" / "model.pt"
    )
    assert not log["init"]["trained_here"] and not (tmp_path / "part" / "init").exists()
    assert _equal(_state(tmp_path / "whole" / "model.pt"), _state(tmp_path / "part" / "model.pt"))


def test_soup_takes_its_start_from_the_stage_checkpoints(tmp_path: Path) -> None:
    from asyncevgs.e2v.training.train import soup_stages

    whole = train_soup(SOUPS["smoke-soup"], tmp_path / "whole", progress=False)
    log = train_soup(
        SOUPS["smoke-soup"],
        tmp_path / "part",
        progress=False,
        stage_checkpoints={"smoke-hpf": tmp_path / "whole" / "init" / "model.pt"},
    )
    assert not (tmp_path / "part" / "init").exists() and log["init"]["sha256"] == whole["init"]["sha256"]
    assert _equal(_state(tmp_path / "whole" / "model.pt"), _state(tmp_path / "part" / "model.pt"))
    assert soup_stages(SOUPS["firenet-3d-clean-cpu"]) == [
        "firenet-3d-clean-b-cpu",
        "firenet-3d-clean-a-cpu",
        "firenet-3d-cpu",
        "firenet-hpf-cpu",
    ]


def test_bad_recipes_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unknown preset"):
        train_soup(SoupRecipe(init="smoke-hpf", members=(("no-such", None), ("smoke-hpf", None))), tmp_path / "x", progress=False)
    with pytest.raises(InputError, match="another architecture"):
        train_soup(
            SoupRecipe(init="smoke-hpf", members=(("smoke-skip", None), ("smoke-hpf", None))), tmp_path / "z", progress=False
        )
    with pytest.raises(InputError, match="not from the soup's start"):
        train_soup(SoupRecipe(init="smoke", members=(("smoke-skip", None), ("smoke", None))), tmp_path / "z", progress=False)
    with pytest.raises(InputError, match="at least two"):
        train_soup(SoupRecipe(init="smoke-hpf", members=(("smoke-hpf", None),)), tmp_path / "y", progress=False)
    assert not any((tmp_path / d).exists() for d in "xyz")


@pytest.mark.parametrize("name", sorted(SOUPS))
def test_recipes_name_presets_that_start_where_the_soup_does(name: str) -> None:
    recipe = SOUPS[name]
    assert recipe.init in PRESETS and len(recipe.members) >= 2
    for member, stop_after in recipe.members:
        cfg = PRESETS[member]
        assert cfg.init in (None, recipe.init)  # a member's own first stage, if any, is the soup's start
        assert stop_after is None or 0 < stop_after <= cfg.iterations


def test_shipped_clean_network_is_a_soup_of_the_recipes_size() -> None:
    from asyncevgs.e2v.checkpoint import SHIPPED_CLEAN_WEIGHTS

    ckpt = torch.load(SHIPPED_CLEAN_WEIGHTS, weights_only=True)
    assert len(ckpt["average_of"]) == len(SOUPS["firenet-3d-clean-cpu"].members)


def test_cli_refuses_schedule_overrides_for_a_soup(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from asyncevgs.cli import main

    assert main(["e2v", "train", "--preset", "smoke-soup", "--out", str(tmp_path / "o"), "--stop-after", "1"]) == 1
    assert "soup" in capsys.readouterr().err and not (tmp_path / "o").exists()
    w = tmp_path / "w.pt"
    w.write_bytes(b"x")
    assert main(["e2v", "train", "--preset", "smoke-soup", "--out", str(tmp_path / "o"), "--stage-checkpoint", f"smoke={w}"]) == 1
    assert "not a stage" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_a_preset_may_start_from_a_soup(tmp_path: Path) -> None:
    import dataclasses

    from asyncevgs.e2v.training.train import stages, train

    after = dataclasses.replace(PRESETS["smoke-hpf"], init="smoke-soup", lr=1e-3)
    PRESETS["_after_soup"] = after
    try:
        assert stages("_after_soup") == ["smoke-soup", "smoke-hpf"]
        whole = train(after, tmp_path / "whole", progress=False)
        assert (tmp_path / "whole" / "init" / "member1" / "model.pt").is_file()  # the soup was trained first
        soup_file = tmp_path / "whole" / "init" / "model.pt"
        assert whole["init"]["preset"] == "smoke-soup" and whole["init"]["trained_here"]
        # the soup's result given as its stage checkpoint: same start, same weights, nothing retrained
        part = train(after, tmp_path / "part", progress=False, stage_checkpoints={"smoke-soup": soup_file})
        assert not (tmp_path / "part" / "init").exists() and part["init"]["sha256"] == whole["init"]["sha256"]
        assert _equal(_state(tmp_path / "whole" / "model.pt"), _state(tmp_path / "part" / "model.pt"))
    finally:
        del PRESETS["_after_soup"]
