"""Models and checkpoint loading: key names and shapes of the released checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from asyncevgs.e2v.checkpoint import load_checkpoint, model_from_checkpoint_dict, save_checkpoint
from asyncevgs.e2v.models import E2VIDConfig, E2VIDRecurrent, FireNet, FireNetConfig, build_model, num_parameters
from asyncevgs.errors import InputError

BN = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")


def official_e2vid_lightweight() -> dict[str, tuple[int, ...]]:
    """Keys and shapes of E2VID_lightweight.pth.tar's state dict, written out from SPEC's naming
    (3 ConvLSTM encoders, base 32, 2 resblocks, transposed-conv decoders, BN, no bias before BN)."""
    p = "unetrecurrent."
    k: dict[str, tuple[int, ...]] = {p + "head.conv2d.weight": (32, 5, 5, 5), p + "head.conv2d.bias": (32,)}
    for i, (ci, co) in enumerate([(32, 64), (64, 128), (128, 256)]):
        k[p + f"encoders.{i}.conv.conv2d.weight"] = (co, ci, 5, 5)
        for b in BN:
            k[p + f"encoders.{i}.conv.norm_layer.{b}"] = () if b == "num_batches_tracked" else (co,)
        k[p + f"encoders.{i}.recurrent_block.Gates.weight"] = (4 * co, 2 * co, 3, 3)
        k[p + f"encoders.{i}.recurrent_block.Gates.bias"] = (4 * co,)
    for i in range(2):
        for c in ("conv1", "conv2"):
            k[p + f"resblocks.{i}.{c}.weight"] = (256, 256, 3, 3)
        for bn in ("bn1", "bn2"):
            for b in BN:
                k[p + f"resblocks.{i}.{bn}.{b}"] = () if b == "num_batches_tracked" else (256,)
    for i, (ci, co) in enumerate([(256, 128), (128, 64), (64, 32)]):
        k[p + f"decoders.{i}.transposed_conv2d.weight"] = (ci, co, 5, 5)
        for b in BN:
            k[p + f"decoders.{i}.norm_layer.{b}"] = () if b == "num_batches_tracked" else (co,)
    k[p + "pred.conv2d.weight"] = (1, 32, 1, 1)
    for b in BN:
        k[p + f"pred.norm_layer.{b}"] = () if b == "num_batches_tracked" else (1,)
    return k


def official_firenet() -> dict[str, tuple[int, ...]]:
    k: dict[str, tuple[int, ...]] = {"head.conv2d.weight": (16, 5, 3, 3), "head.conv2d.bias": (16,)}
    for g in ("G1", "G2"):
        for gate in ("reset_gate", "update_gate", "out_gate"):
            k[f"{g}.{gate}.weight"] = (16, 32, 3, 3)
            k[f"{g}.{gate}.bias"] = (16,)
    for r in ("R1", "R2"):
        for c in ("conv1", "conv2"):
            k[f"{r}.{c}.weight"] = (16, 16, 3, 3)
            k[f"{r}.{c}.bias"] = (16,)
    k["pred.conv2d.weight"] = (1, 16, 1, 1)
    k["pred.conv2d.bias"] = (1,)
    return k


def _fake_sd(spec: dict[str, tuple[int, ...]], seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for name, shape in spec.items():
        if name.endswith("num_batches_tracked"):
            sd[name] = torch.tensor(7)
        elif name.endswith("running_var"):
            sd[name] = torch.rand(shape, generator=g) + 0.5
        else:
            sd[name] = 0.05 * torch.randn(shape, generator=g)
    return sd


def test_e2vid_state_dict_keys_and_shapes() -> None:
    sd = E2VIDRecurrent(E2VIDConfig()).state_dict()
    assert {k: tuple(v.shape) for k, v in sd.items()} == official_e2vid_lightweight()


def test_firenet_state_dict_keys_and_parameter_count() -> None:
    m = FireNet()
    assert {k: tuple(v.shape) for k, v in m.state_dict().items()} == official_firenet()
    assert num_parameters(m) == sum(torch.Size(s).numel() for s in official_firenet().values())
    assert 35_000 < num_parameters(m) < 40_000  # "~38k"


def test_load_released_layout(tmp_path: Path) -> None:
    sd = _fake_sd(official_e2vid_lightweight())
    cfg = {"num_bins": 5, "recurrent_block_type": "convlstm", "num_encoders": 3, "base_num_channels": 32,
           "num_residual_blocks": 2, "use_upsample_conv": False, "norm": "BN", "skip_type": "sum"}  # fmt: skip
    path = tmp_path / "E2VID_lightweight.pth.tar"
    torch.save({"arch": "E2VIDRecurrent", "model": cfg, "state_dict": sd}, path)
    model = load_checkpoint(path)
    assert isinstance(model, E2VIDRecurrent) and not model.training
    for k, v in model.state_dict().items():
        assert torch.equal(v, sd[k]), k
    x = torch.randn(1, 5, 37, 50)  # not a multiple of 8: padded and cropped
    img, states = model(x, None)
    assert img.shape == (1, 1, 37, 50) and 0 <= img.min() and img.max() <= 1
    img2, _ = model(x, states)
    assert not torch.equal(img, img2)  # the state matters


def test_load_firenet_bare_and_wrapped(tmp_path: Path) -> None:
    sd = _fake_sd(official_firenet(), 1)
    torch.save(sd, tmp_path / "bare.pth")
    m1 = load_checkpoint(tmp_path / "bare.pth")
    torch.save(
        {
            "arch": "FireNet",
            "config": {"arch": {"type": "FireNet", "args": {"unet_kwargs": {"num_bins": 5}}}},
            "state_dict": {"module." + k: v for k, v in sd.items()},
        },
        tmp_path / "ecm.pth",
    )
    m2 = load_checkpoint(tmp_path / "ecm.pth")
    x = torch.randn(2, 5, 20, 24)
    assert torch.equal(m1(x)[0], m2(x)[0])


def test_mismatched_and_unknown_checkpoints(tmp_path: Path) -> None:
    sd = _fake_sd(official_firenet())
    bad = dict(sd)
    bad.pop("G2.out_gate.bias")
    with pytest.raises(InputError, match="missing"):
        model_from_checkpoint_dict({"arch": "FireNet", "model": {}, "state_dict": bad})
    wrong = dict(sd)
    wrong["pred.conv2d.weight"] = torch.zeros(1, 8, 1, 1)
    with pytest.raises(InputError, match="wrong shape"):
        model_from_checkpoint_dict({"arch": "FireNet", "state_dict": wrong})
    with pytest.raises(InputError, match="unknown model architecture"):
        model_from_checkpoint_dict({"arch": "SPADE", "state_dict": sd})
    with pytest.raises(InputError, match="architecture"):
        model_from_checkpoint_dict({"state_dict": {"foo.weight": torch.zeros(1)}})
    with pytest.raises(InputError, match="not found"):
        load_checkpoint(tmp_path / "nope.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="weights_only"):
        load_checkpoint(tmp_path / "junk.pth")


class _Evil:  # an arbitrary object: weights_only must refuse to unpickle it
    def __reduce__(self):
        return (print, ("unpickled!",))


def test_weights_only_refuses_objects(tmp_path: Path) -> None:
    path = tmp_path / "evil.pth"
    torch.save({"arch": "FireNet", "config": _Evil(), "state_dict": _fake_sd(official_firenet())}, path)
    with pytest.raises(InputError, match="weights_only"):
        load_checkpoint(path)


def test_save_roundtrip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    m = build_model("FireNet", {"final_activation": "sigmoid"})
    save_checkpoint(tmp_path / "m.pt", m, {"note": "x"})
    m2 = load_checkpoint(tmp_path / "m.pt")
    assert isinstance(m2, FireNet) and m2.cfg == FireNetConfig(final_activation="sigmoid")
    x = torch.randn(1, 5, 16, 16)
    out, _ = m2(x)
    assert torch.equal(m.eval()(x)[0], out) and out.min() >= 0 and out.max() <= 1


def test_firenet_with_hpf_inputs(tmp_path: Path) -> None:
    from asyncevgs.e2v.inputs import model_input_for
    from asyncevgs.events.base import Events

    torch.manual_seed(0)
    m = FireNet(FireNetConfig(final_activation="sigmoid", hpf_inputs=(1.0, 10.0)))
    save_checkpoint(tmp_path / "h.pt", m)
    m2 = load_checkpoint(tmp_path / "h.pt")
    assert m2.cfg.hpf_inputs == (1.0, 10.0)
    mk = model_input_for(m2, 12, 10)
    ev = Events([1, 2, 3], [0, 5, 9], [10, 20, 30], [1, -1, 1])
    x = mk(ev, 31)
    assert x.shape == (1, 7, 10, 12)
    assert x[0, 5, 0, 1] == pytest.approx(0.2, rel=1e-3) and x[0, 6, 5, 2] < 0  # filter states of the events
    assert model_input_for(FireNet(), 12, 10)(ev, 31).shape == (1, 5, 10, 12)
    out, _ = m2(x)
    assert out.shape == (1, 1, 10, 12)


def test_e2vid_with_hpf_inputs(tmp_path: Path) -> None:
    from asyncevgs.e2v.inputs import model_input_for
    from asyncevgs.events.base import Events

    torch.manual_seed(0)
    m = E2VIDRecurrent(E2VIDConfig(base_num_channels=4, norm=None, hpf_inputs=(1.0, 10.0)))
    assert m.unetrecurrent.head.conv2d.weight.shape[1] == 7  # voxel bins + one channel per filter
    save_checkpoint(tmp_path / "u.pt", m)
    m2 = load_checkpoint(tmp_path / "u.pt")
    assert isinstance(m2, E2VIDRecurrent) and m2.cfg.hpf_inputs == (1.0, 10.0) and m2.cfg.norm is None
    ev = Events([1, 2, 3], [0, 5, 9], [10, 20, 30], [1, -1, 1])
    x = model_input_for(m2, 12, 10)(ev, 31)
    assert x.shape == (1, 7, 10, 12)
    out, _ = m2(x)
    assert out.shape == (1, 1, 10, 12) and torch.equal(out, m.eval()(x)[0])
    # the released layout is untouched: a 5-channel head without hpf_inputs
    assert E2VIDRecurrent(E2VIDConfig()).unetrecurrent.head.conv2d.weight.shape[1] == 5


def test_firenet_hpf_skip_starts_as_the_slow_filter(tmp_path: Path) -> None:
    torch.manual_seed(0)
    m = FireNet(FireNetConfig(final_activation="sigmoid", hpf_inputs=(1.0, 10.0), hpf_skip=True))
    x = torch.randn(2, 7, 12, 10, dtype=torch.float32)
    x[0, 5] *= 3  # frame 0: the slow state spreads 3x wider (noisy stream): the fast filter is chosen
    out, state = m(x)
    # the gate's starting rule: logit_k = -4 log(std L_k + 0.01) (+ 4 log 2 for the slow filter), per frame
    sd = x[:, 5:].std((2, 3))
    w = torch.softmax(-4 * torch.log(sd + 0.01) + torch.tensor([4 * float(np.log(2.0)), 0.0]), 1)[:, :, None, None]
    ref = torch.sigmoid(w[:, 0:1] * x[:, 5:6] + w[:, 1:2] * x[:, 6:7])  # zero correction: the filters pass through
    assert torch.allclose(out, ref, atol=1e-6) and w[0, 0] < 0.3 < 0.7 < w[1, 0]
    # the second window still passes the filters through: the zero output layers ignore the state
    out2, _ = m(x.flip(-1), state)
    assert torch.allclose(out2, ref.flip(-1), atol=1e-6)
    # trainable: the gate and correction get gradients, and a checkpoint round trip keeps them
    out.sum().backward()
    assert m.gate.weight.grad.abs().sum() > 0 and m.pred.conv2d.weight.grad.abs().sum() > 0 and m.skip_scale.grad is not None
    with torch.no_grad():
        m.pred.conv2d.weight.normal_()
    save_checkpoint(tmp_path / "s.pt", m)
    m2 = load_checkpoint(tmp_path / "s.pt")
    assert m2.cfg.hpf_skip and torch.equal(m2(x)[0], m.eval()(x)[0])
    assert not any(
        k.startswith(("gate", "skip")) for k in FireNet(FireNetConfig(hpf_inputs=(1.0,))).state_dict()
    )  # released layout untouched


def test_firenet_hpf_skip_needs_hpf_inputs() -> None:
    with pytest.raises(InputError, match="hpf_skip needs hpf_inputs"):
        FireNetConfig(hpf_skip=True)


def test_average_checkpoints_cli(tmp_path) -> None:
    """``e2v average``: the parameter-wise mean of two checkpoints; mismatched ones are refused."""
    from asyncevgs.cli import main

    cfg = FireNetConfig(final_activation="sigmoid", hpf_inputs=(1.0, 10.0))
    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        paths.append(tmp_path / f"m{seed}.pt")
        save_checkpoint(paths[-1], FireNet(cfg))
    out = tmp_path / "mean.pt"
    assert main(["e2v", "average", str(paths[0]), str(paths[1]), "--out", str(out)]) == 0
    a, b, m = (load_checkpoint(p).state_dict() for p in (*paths, out))
    for k in a:
        torch.testing.assert_close(m[k], (a[k] + b[k]) / 2)
    k = next(iter(a))
    assert not torch.equal(a[k], b[k])  # two different inputs: the mean is neither
    save_checkpoint(tmp_path / "other.pt", FireNet(FireNetConfig()))
    assert main(["e2v", "average", str(paths[0]), str(tmp_path / "other.pt"), "--out", str(tmp_path / "x.pt")]) == 1
    assert main(["e2v", "average", str(paths[0]), "--out", str(tmp_path / "y.pt")]) == 1
    assert not (tmp_path / "x.pt").exists() and not (tmp_path / "y.pt").exists()


@pytest.mark.parametrize(
    "make",
    [
        (lambda: FireNet(FireNetConfig(hpf_inputs=(1.0,))), 3.0),  # weights large enough that the gates saturate
        (lambda: E2VIDRecurrent(E2VIDConfig(recurrent_block_type="convgru", norm="BN")), 1.0),
        (lambda: E2VIDRecurrent(E2VIDConfig(recurrent_block_type="convlstm")), 1.0),
    ],
    ids=["firenet", "e2vid-convgru-bn", "e2vid-convlstm"],
)
def test_inplace_inference_path_matches_autograd_path(make) -> None:
    """Without autograd the layers run their elementwise steps in place (ConvGRU: reset inside the
    stacked input, tanh as 2 sigmoid(2x) - 1, one lerp): the same images and states over a sequence
    as the autograd path, and neither the input nor the state passed in is changed."""
    make, gain = make
    torch.manual_seed(0)
    model = make().eval()
    for p in model.parameters():
        p.data.mul_(gain)
    xs = [torch.randn(2, model.num_bins + len(model.cfg.hpf_inputs), 32, 48) for _ in range(4)]
    s_grad = s_fast = None
    for x in xs:
        p_grad, s_grad = model(x, s_grad)  # grad mode: the reference path
        assert p_grad.requires_grad
        before_x = x.clone()
        before_s = [t.clone() for t in torch.utils._pytree.tree_leaves(s_fast)] if s_fast is not None else None
        with torch.no_grad():
            p_fast, s_new = model(x, s_fast)
        assert torch.equal(x, before_x)
        if before_s is not None:  # the state handed in stays as it was
            for a, b in zip(torch.utils._pytree.tree_leaves(s_fast), before_s):
                assert torch.equal(a, b)
        s_fast = s_new
        assert _rel_err(p_fast, p_grad) < 1e-5
    for a, b in zip(torch.utils._pytree.tree_leaves(s_fast), torch.utils._pytree.tree_leaves(s_grad)):
        assert _rel_err(a, b) < 1e-5


def _rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| over max |b| (float rounding of values that grow with the weights)"""
    assert b.abs().max() > 0
    return float((a - b.detach()).abs().max() / b.detach().abs().max())
