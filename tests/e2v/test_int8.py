"""int8 inference (``e2v/int8.py``): the quantiser against its torch reference, the oneDNN convolution
against the float convolution of its quantised operands, the network against float32 FireNet, and
``e2v run --precision int8``."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from asyncevgs.e2v import int8 as q8
from asyncevgs.e2v import int8_ops as q8o
from asyncevgs.e2v.evaluate import reconstruct_as_run
from asyncevgs.e2v.models import E2VIDConfig, E2VIDRecurrent, FireNet, FireNetConfig
from asyncevgs.e2v.run import E2VRunConfig
from asyncevgs.e2v.training.data import SequenceConfig, make_sequence
from asyncevgs.errors import InputError

pytestmark = pytest.mark.skipif(not q8.int8_available(), reason="this torch has no oneDNN int8 convolution")
CL = torch.channels_last


def _inv(c: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(20.0, 130.0, c).astype(np.float32)


@pytest.mark.parametrize("layout", ["channels_last", "contiguous"])
def test_quant_cat_matches_its_reference(layout: str) -> None:
    """Round half up, clamp to [0, 255] (values beyond the range included), the concatenation and the
    reset product fused: equal to the torch reference (fastmath may move a value sitting on a rounding
    boundary by one step)."""
    g = torch.Generator().manual_seed(0)
    a, b, r = (torch.randn(2, c, 9, 13, generator=g) * 3 for c in (5, 16, 16))
    r = r.sigmoid()
    if layout == "channels_last":
        a, b, r = (t.contiguous(memory_format=CL) for t in (a, b, r))
    for args in ((a, None, _inv(5, 1), None), (a, b, _inv(21, 2), None), (a, b, _inv(21, 3), r)):
        got, want = q8o.quant_cat(*args), q8o.quant_cat_reference(*args)
        assert got.shape == want.shape and got.dtype == torch.uint8 and got.is_contiguous(memory_format=CL)
        d = (got.int() - want.int()).abs()
        assert d.max() <= 1 and (d > 0).float().mean() < 1e-3
        assert (want == 0).any() and (want == 255).any()  # the test reaches both clamps


def _conv(cin: int, cout: int, k: int, seed: int) -> torch.nn.Conv2d:
    torch.manual_seed(seed)
    return torch.nn.Conv2d(cin, cout, k, padding=k // 2).eval()


@pytest.mark.parametrize("relu", [False, True])
def test_qconv_is_the_float_convolution_of_its_quantised_operands(relu: bool) -> None:
    conv = _conv(32, 16, 3, 0)
    inv = _inv(32, 4)
    x = (torch.rand(2, 32, 15, 21) * 2 - 1) * torch.as_tensor(100.0 / inv)[None, :, None, None]  # inside the range
    x = x.contiguous(memory_format=CL)
    qc = q8.QConv(conv, inv, relu=relu)
    qx = q8o.quant_cat(x, None, inv)
    with torch.no_grad():
        y = qc(qx)
        # the reference: weights W' = W / inv per input channel, quantised per output channel to W_MAX steps,
        # against the integer inputs q - 128, in float64 (the int32 sums are exact)
        w = conv.weight.double() / torch.as_tensor(inv, dtype=torch.float64)[None, :, None, None]
        ws = w.abs().amax((1, 2, 3)) / q8.W_MAX
        qw = torch.round(w / ws[:, None, None, None]).clamp(-q8.W_MAX, q8.W_MAX)
        ref = torch.nn.functional.conv2d(qx.double() - q8.ZP, qw * ws[:, None, None, None], conv.bias.double(), padding=1)
        ref = ref.relu() if relu else ref
        flt = conv(x)
        flt = flt.relu() if relu else flt
    assert y.dtype == torch.float32 and y.shape == flt.shape
    scale = float(flt.abs().max())
    assert float((y.double() - ref).abs().max()) < 1e-5 * scale  # oneDNN computes exactly that
    assert float((y - flt).abs().max()) < 0.05 * scale  # ... which is close to the float convolution
    if relu:
        assert (y >= 0).all()


@pytest.mark.skipif(
    not {"avx512_vnni", "avx_vnni"} & __import__("asyncevgs.sysinfo").sysinfo.cpu_flags(),
    reason="the CPU has no VNNI: both runs would use the same saturating kernel",
)
def test_weights_fit_avx2_without_vnni() -> None:
    """CPUs without VNNI (AVX2) sum u8 x s8 pairs into int16 with saturation: with weights in [-63, 63] the
    convolution gives the same numbers with oneDNN capped at AVX2 as on this CPU (with 127 it did not)."""
    code = (
        "import numpy as np, torch, sys\n"
        "from asyncevgs.e2v import int8 as q8, int8_ops as q8o\n"
        "torch.manual_seed(0)\n"
        "c = torch.nn.Conv2d(32, 16, 3, padding=1).eval()\n"
        "inv = np.full(32, 127.0, np.float32)\n"
        "x = (torch.rand(1, 32, 24, 24) * 2 - 1).contiguous(memory_format=torch.channels_last)\n"
        "with torch.no_grad():\n"
        "    y = q8.QConv(c, inv)(q8o.quant_cat(x, None, inv))\n"
        "sys.stdout.write('\\n' + y.numpy().tobytes().hex() + '\\n')\n"
    )
    outs = {}
    for isa in ("", "AVX2"):
        env = {k: v for k, v in os.environ.items() if k not in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA")}
        env["ONEDNN_VERBOSE"] = "1"  # oneDNN names the kernel it ran: the cap must have taken effect
        if isa:
            env["ONEDNN_MAX_CPU_ISA"] = isa
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
        assert r.returncode == 0, r.stderr[-2000:]
        lines = r.stdout.splitlines()
        kernels = [ln for ln in lines if ln.startswith("onednn_verbose") and ",convolution," in ln and ",exec," in ln]
        assert kernels and all(("avx2" in k) == (isa == "AVX2") for k in kernels), kernels
        outs[isa] = np.frombuffer(bytes.fromhex(_last_hex(lines)), np.float32)
    assert outs[""].size == 16 * 24 * 24
    np.testing.assert_allclose(outs["AVX2"], outs[""], rtol=0, atol=1e-5)


def _last_hex(lines: list[str]) -> str:
    return [ln for ln in lines if ln and not ln.startswith("onednn_verbose")][-1]


def _voxels(n: int, seed: int) -> list[torch.Tensor]:
    """Voxel-like inputs [1, 7, 24, 32]: sparse signed counts and two smooth log channels."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        v = torch.randn(1, 5, 24, 32, generator=g) * (torch.rand(1, 5, 24, 32, generator=g) < 0.2)
        log = torch.randn(1, 2, 3, 4, generator=g).repeat_interleave(8, 2).repeat_interleave(8, 3)
        out.append(torch.cat([v, log], 1).contiguous(memory_format=CL))
    return out


def _firenet() -> FireNet:
    torch.manual_seed(3)
    m = FireNet(FireNetConfig(final_activation="sigmoid", hpf_inputs=(1.0, 10.0), trunk_hpf=True))
    with torch.no_grad():
        for p in m.parameters():
            p.mul_(2.0)  # a livelier net than the init: its ReLU features and gates move
    return m.eval().to(memory_format=CL)


def test_int8_firenet_calibrates_in_float32_then_follows_it() -> None:
    fp = _firenet()
    q = q8.Int8FireNet(_firenet(), calib_steps=3, check_every=1)
    xs = _voxels(12, 0)
    sf = sq = None
    errs = []
    with torch.inference_mode():
        for i, x in enumerate(xs):
            pf, sf = fp(x, sf)
            pq, sq = q(x, sq)
            if i < 3:  # calibration: the float32 network itself
                assert torch.equal(pf, pq) and all(torch.equal(a, b) for a, b in zip(sf, sq))
            else:
                errs.append(float((pf - pq).abs().max()))
                assert all(float(s.abs().max()) <= 1.0 for s in sq)  # the states the scales assume
    assert q.stats["calls"] == 12 and q.stats["built"] and q.stats["peak"] > 0.0
    assert 0.0 < max(errs) < 0.03  # int8 did run, and follows the float32 images


def test_int8_refuses_what_it_cannot_run() -> None:
    with pytest.raises(InputError, match="FireNet"):
        q8.Int8FireNet(E2VIDRecurrent(E2VIDConfig()))
    with pytest.raises(InputError, match="calib_steps"):
        q8.Int8FireNet(_firenet(), calib_steps=0)
    q = q8.Int8FireNet(_firenet(), calib_steps=1)
    with pytest.raises(RuntimeError, match="inference"):
        q(_voxels(1, 1)[0], None)  # autograd on


def test_run_int8_follows_fp32_and_auto_picks_it_on_x86(monkeypatch, tmp_path) -> None:
    from asyncevgs.e2v import run as e2v_run
    from asyncevgs.e2v.checkpoint import save_checkpoint

    seq = make_sequence(5, SequenceConfig(width=40, height=30, num_windows=40, noise="clean"), "heldout")
    times = seq.t_end_us[[19, 39]]
    cfg = E2VRunConfig(network="clean", events_per_window=60)
    fp32 = reconstruct_as_run(seq.events, 40, 30, times, 0.2, dataclasses.replace(cfg, precision="fp32"))
    i8 = reconstruct_as_run(seq.events, 40, 30, times, 0.2, dataclasses.replace(cfg, precision="int8"))
    assert i8.meta["precision"] == "int8" and i8.meta["ensemble"] == "flips"
    assert i8.meta["int8"]["calls"] > i8.meta["int8"]["calib_steps"]  # past the calibration
    assert not np.array_equal(i8.images, fp32.images)
    assert np.abs(i8.images - fp32.images).max() < 0.05
    # auto: int8 where oneDNN has it (native bf16 or not), else bf16 where native, else fp32
    for native, avail, want in ((True, True, "int8"), (False, True, "int8"), (True, False, "bf16"), (False, False, "fp32")):
        monkeypatch.setattr("asyncevgs.sysinfo.has_native_bf16", lambda n=native: n)
        monkeypatch.setattr("asyncevgs.e2v.int8.int8_available", lambda a=avail: a)
        assert e2v_run.resolve_precision("auto") == want
    # auto's int8 falls back to bf16 where native, else fp32, for E2VID; asked for by name it is refused
    monkeypatch.setattr("asyncevgs.e2v.int8.int8_available", lambda: True)
    ck = tmp_path / "e2vid.pt"
    save_checkpoint(ck, E2VIDRecurrent(E2VIDConfig(base_num_channels=8, num_encoders=2, num_residual_blocks=1)))
    e = dataclasses.replace(cfg, method="checkpoint", checkpoint=ck)
    for native, want in ((False, "fp32"), (True, "bf16")):
        monkeypatch.setattr("asyncevgs.sysinfo.has_native_bf16", lambda n=native: n)
        auto = reconstruct_as_run(seq.events, 40, 30, times, 0.2, dataclasses.replace(e, precision="auto"))
        assert auto.meta["precision"] == want and "int8" not in auto.meta
    with pytest.raises(InputError, match="FireNet"):
        reconstruct_as_run(seq.events, 40, 30, times, 0.2, dataclasses.replace(e, precision="int8"))


def test_fastexp_functions_match_float64() -> None:
    """sigmoid32 / tanh32 / exp_neg16 (the int8 kernels' and, for exp_half, the rasterizer's polynomial)
    against numpy in float64 over the range the gates see and beyond their clamps."""
    import numba as nb

    from asyncevgs.fastexp import exp_neg16, sigmoid32, tanh32

    @nb.njit(fastmath=True)
    def apply(v, s, t, e):
        for i in range(v.size):
            s[i] = sigmoid32(v[i])
            t[i] = tanh32(v[i])
            e[i] = exp_neg16(abs(v[i]))

    v = np.concatenate([np.linspace(-30, 30, 200_001), [0.0, -0.0, 1e-30, -1e-30]]).astype(np.float32)
    s, t, e = (np.empty_like(v) for _ in range(3))
    apply(v, s, t, e)
    x = v.astype(np.float64)
    assert np.abs(s - 1 / (1 + np.exp(-x))).max() < 1e-6
    assert np.abs(t - np.tanh(x)).max() < 2e-6
    inside = np.abs(x) <= 16
    rel = np.abs(e[inside] / np.exp(-np.abs(x[inside])) - 1)
    assert rel.max() < 1e-5
    assert np.ptp(e[~inside]) == 0 and abs(e[~inside][0] / np.exp(-16.0) - 1) < 1e-5  # clamped beyond 16
    assert np.all(np.diff(s[:-4]) >= 0) and s[0] >= 0 and s[-5] <= 1  # monotone, in [0, 1]


def _cl(*shape: int, seed: int, scale: float = 1.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(*shape, generator=g) * scale).contiguous(memory_format=CL)


def _codes_close(got: torch.Tensor, want: torch.Tensor) -> None:
    assert got.dtype == torch.uint8 and got.shape == want.shape and got.is_contiguous(memory_format=CL)
    d = (got.int() - want.int()).abs()
    assert d.max() <= 1 and (d > 0).float().mean() < 1e-3  # a value on a rounding boundary may move one step


def test_fused_int8_kernels_match_their_references() -> None:
    """gates / blend / residual_out against the torch compositions they replace: outputs, codes, and
    (gates) the in-place rewrite of only the state's half of the codes."""
    B, C1, C, H, W = 2, 16, 16, 9, 13
    inv = _inv(C1 + C, 5)
    x, prev = _cl(B, C1, H, W, seed=1).relu(), _cl(B, C, H, W, seed=2).tanh()
    zr = _cl(B, 2 * C, H, W, seed=3, scale=4.0)
    q = q8o.quant_cat(x, prev, inv)
    q_before = q.clone()
    z_want, q2_want = q8o.gates_reference(zr, q_before, prev, inv)
    z = q8o.gates(zr, q, prev, inv)
    assert float((z - z_want).abs().max()) < 2e-6
    _codes_close(q, q2_want)
    assert torch.equal(q[:, :C1], q_before[:, :C1]) and not torch.equal(q[:, C1:], q_before[:, C1:])

    o = _cl(B, C, H, W, seed=4, scale=3.0)
    h, qh = q8o.blend(o, z, prev, inv[C1:])
    h_want, qh_want = q8o.blend_reference(o, z, prev, inv[C1:])
    assert float((h - h_want).abs().max()) < 3e-6 and float(h.abs().max()) <= 1.0
    _codes_close(qh, qh_want)

    c2, s, nxt = _cl(B, C, H, W, seed=5), _cl(B, C, H, W, seed=6), _cl(B, C, H, W, seed=7).tanh()
    x_want, q_want = q8o.residual_out_reference(c2, s, nxt, inv)
    for keep in (True, False):
        xo, qo = q8o.residual_out(c2, s, nxt, inv, keep=keep)
        _codes_close(qo, q_want)
        assert (xo is None) if not keep else torch.allclose(xo, x_want, atol=1e-6, rtol=0)
    xo, qo = q8o.residual_out(c2, s)  # the last block: its output only
    assert qo is None and torch.allclose(xo, x_want, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="nothing to write"):
        q8o.residual_out(c2, s, keep=False)
    with pytest.raises(ValueError, match="need inv"):
        q8o.residual_out(c2, s, nxt)


def test_stacked_conv_is_its_parts() -> None:
    a, b = _conv(32, 16, 3, 1), _conv(32, 16, 3, 2)
    st = q8.stacked_conv(a, b)
    x = torch.randn(1, 32, 11, 7)
    with torch.no_grad():
        torch.testing.assert_close(st(x), torch.cat([a(x), b(x)], 1), rtol=0, atol=1e-5)
