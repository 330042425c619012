"""The mirror ensemble: the mean of four separately run flipped copies, mirror-equivariant, same call."""

from __future__ import annotations

import pytest
import torch

from asyncevgs.e2v.ensemble import FLIPS, FlipEnsemble
from asyncevgs.e2v.models import FireNet, FireNetConfig
from asyncevgs.errors import InputError


@pytest.fixture()
def net() -> FireNet:
    torch.manual_seed(0)
    return FireNet(FireNetConfig(final_activation="sigmoid", hpf_inputs=(1.0, 10.0))).eval()


def _seq(seed: int = 1) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(2, 7, 12, 20, generator=g) for _ in range(3)]


def test_ensemble_is_the_mean_of_the_flipped_copies(net: FireNet) -> None:
    ens = FlipEnsemble(net)
    assert ens.cfg is net.cfg and ens.num_bins == net.num_bins
    state = None
    states: list = [None] * len(FLIPS)
    with torch.no_grad():
        for x in _seq():
            out, state = ens(x, state)
            ref = []
            for i, f in enumerate(FLIPS):
                p, states[i] = net(torch.flip(x, f) if f else x, states[i])
                ref.append(torch.flip(p, f) if f else p)
            torch.testing.assert_close(out, torch.stack(ref).mean(0), rtol=1e-5, atol=1e-6)
    assert out.shape == (2, 1, 12, 20)


@pytest.mark.parametrize("dims", [(-1,), (-2,), (-2, -1)])
def test_ensemble_is_mirror_equivariant(net: FireNet, dims: tuple[int, ...]) -> None:
    ens = FlipEnsemble(net)
    a = b = None
    with torch.no_grad():
        for x in _seq(2):
            pa, a = ens(x, a)
            pb, b = ens(torch.flip(x, dims), b)
            torch.testing.assert_close(torch.flip(pb, dims), pa, rtol=1e-5, atol=1e-6)
    # the plain network is not: the ensemble is doing something
    with torch.no_grad():
        x = _seq(3)[0]
        assert not torch.allclose(torch.flip(net(torch.flip(x, dims), None)[0], dims), net(x, None)[0], atol=1e-4)


def test_ensemble_rejects_bad_shapes(net: FireNet) -> None:
    with pytest.raises(InputError):
        FlipEnsemble(net)(torch.zeros(7, 12, 20))
