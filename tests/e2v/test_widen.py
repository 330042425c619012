"""Net2WiderNet for FireNet: the wider network computes the same images, and training starts from it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from asyncevgs.e2v.models import E2VIDConfig, E2VIDRecurrent, FireNet, FireNetConfig
from asyncevgs.e2v.training.presets import PRESETS
from asyncevgs.e2v.training.train import train
from asyncevgs.e2v.training.widen import channel_map, widen_firenet
from asyncevgs.errors import InputError


def _run(model: FireNet, x: torch.Tensor, steps: int = 6) -> torch.Tensor:
    """Images of ``steps`` recurrent steps on scaled copies of x: [steps, B, 1, H, W]."""
    state, out = None, []
    with torch.no_grad():
        for t in range(steps):
            img, state = model(x * (0.2 + 0.3 * t), state)
            out.append(img)
    return torch.stack(out)


def _small(seed: int = 0, width: int = 4) -> FireNet:
    torch.manual_seed(seed)
    model = FireNet(FireNetConfig(base_num_channels=width, final_activation="sigmoid", hpf_inputs=(1.0, 10.0))).eval()
    with torch.no_grad():  # the released init leaves biases at zero; random ones test their copying too
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return model


def test_widened_network_computes_the_same_images() -> None:
    model = _small()
    x = torch.randn(2, 7, 12, 10)
    wide = widen_firenet(model, 9, torch.Generator().manual_seed(3), noise=0.0).eval()
    assert wide.cfg.base_num_channels == 9 and wide.head.conv2d.weight.shape[0] == 9
    assert wide.cfg.hpf_inputs == model.cfg.hpf_inputs and wide.cfg.final_activation == "sigmoid"
    torch.testing.assert_close(_run(wide, x), _run(model, x), atol=1e-5, rtol=0)
    # noise moves the function a little and makes the copies differ from their originals
    noisy = widen_firenet(model, 9, torch.Generator().manual_seed(3), noise=0.05).eval()
    d = (_run(noisy, x) - _run(model, x)).abs().max()
    assert 0 < d < 0.02
    g = channel_map(4, 9, torch.Generator().manual_seed(3))
    w = noisy.head.conv2d.weight
    assert not torch.equal(w[4], w[int(g[4])]) and torch.equal(w[:4], model.head.conv2d.weight)
    # the same width is a copy
    torch.testing.assert_close(_run(widen_firenet(model, 4, noise=0.0), x), _run(model, x), atol=1e-6, rtol=0)


def test_channel_map_and_bad_requests() -> None:
    g = channel_map(3, 8, torch.Generator().manual_seed(0))
    assert g[:3].tolist() == [0, 1, 2] and g.shape == (8,) and int(g.max()) < 3
    with pytest.raises(InputError, match="width"):
        channel_map(4, 3, torch.Generator())
    with pytest.raises(InputError, match="FireNet"):
        widen_firenet(E2VIDRecurrent(E2VIDConfig(base_num_channels=4, num_encoders=1, norm=None)), 8)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="hpf_skip"):
        widen_firenet(FireNet(FireNetConfig(base_num_channels=4, hpf_inputs=(1.0,), hpf_skip=True)), 8)


def test_training_widens_narrower_init_weights(tmp_path: Path) -> None:
    narrow = dataclasses.replace(PRESETS["smoke-hpf"], base_channels=4, iterations=2, val_every=2)
    first = train(narrow, tmp_path / "narrow", progress=False)
    wide = dataclasses.replace(narrow, base_channels=6, widen_noise=0.0)
    log = train(wide, tmp_path / "wide", progress=False, init_checkpoint=tmp_path / "narrow" / "model.pt")
    assert log["init"]["widened_from"] == 4 and log["num_parameters"] > first["num_parameters"]
    assert log["val_start"]["ssim"] == pytest.approx(first["val"][-1]["ssim"], abs=1e-5)  # it starts where the narrow run ended
    same = train(
        dataclasses.replace(narrow, iterations=2),
        tmp_path / "same",
        progress=False,
        init_checkpoint=tmp_path / "narrow" / "model.pt",
    )
    assert same["init"]["widened_from"] is None
