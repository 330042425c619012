"""The named training recipes: every one is offered by the CLI and starts from stages that exist."""

from __future__ import annotations

import dataclasses
import typing

import pytest

from asyncevgs.e2v.training.presets import PRESETS
from asyncevgs.e2v.training.soup import SOUPS
from asyncevgs.e2v.training.train import stages


def test_cli_offers_every_preset() -> None:
    from asyncevgs.e2v.cli import Train

    assert set(typing.get_args(typing.get_type_hints(Train)["preset"])) == set(PRESETS) | set(SOUPS)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_chain_of_stages_ends_in_a_run_from_scratch(name: str) -> None:
    chain = stages(name)
    assert len(chain) == len(set(chain)) and name not in chain
    last = chain[-1] if chain else name
    assert last in PRESETS and PRESETS[last].init is None
    cfg = PRESETS[name]
    if cfg.scenes is not None:  # 3D-scene recipes need scenes to train and validate on
        assert cfg.train_scenes > 0 and cfg.val_scenes > 0
    if cfg.hpf_skip:
        assert cfg.arch == "FireNet" and cfg.data.hpf_inputs


def test_the_round_10_preset_is_round_9s_run_at_width_32() -> None:
    wide, fine = PRESETS["firenet-3d-clean-wide-cpu"], PRESETS["firenet-3d-clean-fine-cpu"]
    assert wide.base_channels == 32 and dataclasses.replace(wide, base_channels=fine.base_channels) == fine
    assert stages("firenet-3d-clean-wide-cpu") == stages("firenet-3d-clean-fine-cpu")
