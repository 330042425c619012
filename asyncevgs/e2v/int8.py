"""FireNet with int8 convolutions for CPUs without native bf16 (``e2v run --precision int8``).

The ConvGRU gates and residual convolutions (97 % of FireNet's multiply-adds at 16 channels) run as
oneDNN u8 x s8 convolutions with float32 outputs (``torch.ops.onednn.qconv_pointwise``, the kernel
PyTorch's own x86 int8 path lowers to); the head, the 1x1 readout and every elementwise step stay
float32. Quantisation is per input channel, folded into the weights, with one zero point (128):

    x_c = s_c (q_c - 128),  conv(W, x) = conv(W', q - 128),  W'[o, c] = W[o, c] s_c,

and W' is quantised per output channel (symmetric int8). The zero point is the value the convolution
pads with, so the borders stay exact. Input scales: the GRU states are in [-1, 1] by construction
(a blend of the previous state and a tanh), so their channels take 1 / 127; the ReLU features are
calibrated on the stream itself: the first ``calib_steps`` calls run float32 and record each
channel's largest value, times ``margin``. A value beyond the range saturates; every
``check_every``-th call measures the features' largest value over their range (:attr:`Int8FireNet.peak`:
above 1 means some values were clamped).

Quantising the inputs is one pass in numba per convolution input (``_quant_cat``), fused with the
GRU's concatenation and its reset product; :func:`quant_cat_reference` is its pure-torch reference.
"""

from __future__ import annotations

import platform
from typing import Any

import numba as nb
import numpy as np
import torch
from torch import nn

from asyncevgs.e2v.models import FireNet, tanh_, zero_state
from asyncevgs.errors import InputError

# weights in [-63, 63] (7 bits): CPUs without VNNI (AVX2) multiply u8 x s8 pairs into int16 with saturation
# (vpmaddubsw; 2 x 255 x 127 overflows), which 63 avoids; AVX2 and AVX-512 VNNI then give the same images
W_MAX = 63
ZP = 128  # the zero point of every quantised input (u8): q = round(x / s) + 128
_JIT = dict(cache=True, error_model="numpy", fastmath=True)


@nb.njit(inline="always", **_JIT)
def _q(v):  # pragma: no cover - compiled
    """One scaled value v = x / s as its u8 code: clamp(round(v) + 128, 0, 255), rounding half up."""
    return np.uint8(min(max(v + (ZP + 0.5), 0.0), 255.0))


@nb.njit(parallel=True, **_JIT)
def _quant_cat(a, b, r, inv, out):  # pragma: no cover - compiled
    """out[p, :C1] = q(a[p]), out[p, C1:] = q(b[p] * r[p]) (r None: q(b[p]); numba compiles the two cases
    apart), q(x) = :func:`_q` of x inv[c]. a [P, C1], b / r [P, C2] (C2 may be 0) float32, inv [C1 + C2]
    float32, out [P, C1 + C2] uint8. Branch- and reduction-free inner loops, so that they vectorise (a
    saturation count here was 4x slower)."""
    P, C1 = a.shape
    C2 = b.shape[1]
    for p in nb.prange(P):
        for c in range(C1):
            out[p, c] = _q(a[p, c] * inv[c])
        for c in range(C2):
            out[p, C1 + c] = _q(b[p, c] * (np.float32(1.0) if r is None else r[p, c]) * inv[C1 + c])


def _rows(t: torch.Tensor) -> np.ndarray:
    """A channels-last float32 / uint8 tensor [B, C, H, W] as the [B H W, C] array it stores (a view)."""
    if not t.is_contiguous(memory_format=torch.channels_last):
        t = t.contiguous(memory_format=torch.channels_last)
    return t.permute(0, 2, 3, 1).reshape(-1, t.shape[1]).numpy()


def quant_cat(a: torch.Tensor, b: torch.Tensor | None, inv: np.ndarray, r: torch.Tensor | None = None) -> torch.Tensor:
    """Quantised ``cat([a, b * r], 1)``: [B, C1 + C2, H, W] uint8, channels-last. a [B, C1, H, W], b / r
    [B, C2, H, W] float32 (b None: ``a`` alone; r None: ``b`` as it is); ``inv`` [C1 + C2]: 1 / scale."""
    B, C1, H, W = a.shape
    C2 = 0 if b is None else b.shape[1]
    out = torch.empty(B, C1 + C2, H, W, dtype=torch.uint8, memory_format=torch.channels_last)
    bb = _rows(b) if b is not None else np.zeros((B * H * W, 0), np.float32)
    _quant_cat(_rows(a), bb, None if r is None else _rows(r), inv, _rows(out))
    return out


def quant_cat_reference(a: torch.Tensor, b: torch.Tensor | None, inv: np.ndarray, r: torch.Tensor | None = None) -> torch.Tensor:
    """Pure-torch :func:`quant_cat` (the test's reference): round half up, then clamp to [0, 255]."""
    x = a if b is None else torch.cat([a, b if r is None else b * r], 1)
    v = x * torch.as_tensor(inv, dtype=torch.float32)[None, :, None, None] + (ZP + 0.5)
    return v.clamp(0, 255).floor().to(torch.uint8)


class QConv:
    """A float32 ``nn.Conv2d`` as a u8 x s8 oneDNN convolution over :func:`quant_cat`'s output, with
    the input scales ``1 / inv`` folded into the weights; returns float32 (``relu``: fused)."""

    def __init__(self, conv: nn.Conv2d, inv: np.ndarray, relu: bool = False):
        if conv.groups != 1 or conv.padding_mode != "zeros" or isinstance(conv.padding, str):
            raise InputError(
                f"int8 convolutions need groups 1 and explicit zero padding, got groups {conv.groups}, "
                f"padding {conv.padding!r} ({conv.padding_mode})"
            )
        w = conv.weight.detach().float() / torch.as_tensor(inv, dtype=torch.float32)[None, :, None, None]
        ws = (w.abs().amax((1, 2, 3)) / W_MAX).clamp_min(1e-12)
        qw = torch.round(w / ws[:, None, None, None]).clamp(-W_MAX, W_MAX).to(torch.int8)
        self.w_scale = ws.contiguous()
        self.w_zp = torch.zeros(len(ws), dtype=torch.long)
        self.bias = None if conv.bias is None else conv.bias.detach().float().contiguous()
        self.geom = [list(conv.stride), list(conv.padding), list(conv.dilation), conv.groups]
        self.attr = "relu" if relu else "none"
        self.packed = torch.ops.onednn.qconv_prepack(qw, self.w_scale, 1.0, ZP, *self.geom, None)

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        s, p, d, g = self.geom
        return torch.ops.onednn.qconv_pointwise(
            q, 1.0, ZP, self.packed, self.w_scale, self.w_zp, self.bias, s, p, d, g, 1.0, 0, torch.float32, self.attr, [], None
        )


def _channel_max(x: torch.Tensor) -> torch.Tensor:
    """Each channel's largest value [C] of x [B, C, H, W]. Channels-last, over its stored image rows
    [B H, W C] and then the W pixels: torch's reduction over (0, 2, 3), or over the rows [B H W, C], of
    such a tensor is 30-40x slower."""
    B, C, H, W = x.shape
    if x.is_contiguous(memory_format=torch.channels_last):
        return x.permute(0, 2, 3, 1).reshape(B * H, W * C).amax(0).reshape(W, C).amax(0).float()
    return x.amax((0, 2, 3)).float()


def int8_available() -> bool:
    """Whether this machine runs oneDNN's int8 convolution: an x86 CPU with AVX2 and a torch built with
    oneDNN (ARM builds have oneDNN too, but this path is tested on x86 only)."""
    from asyncevgs.sysinfo import cpu_flags

    x86 = platform.machine().lower() in ("x86_64", "amd64") and "avx2" in cpu_flags()
    return x86 and bool(torch.backends.mkldnn.is_available()) and hasattr(torch.ops.onednn, "qconv_pointwise")


class Int8FireNet(nn.Module):
    """``FireNet`` (same call: voxel [B, C, H, W], state -> image, state) with int8 gate and residual
    convolutions after ``calib_steps`` float32 calls that calibrate the ReLU features' scales.

    ``stats`` (a dict kept up to date, frames.json's ``int8``): ``calib_steps``, ``margin``, ``calls`` (made
    so far), ``built`` (the int8 convolutions ran) and ``peak``: the largest ReLU feature over its range
    on the checked calls (> 1: some values were clamped; None before the first check)."""

    def __init__(self, model: nn.Module, calib_steps: int = 16, margin: float = 1.5, check_every: int = 8):
        super().__init__()
        if not isinstance(model, FireNet):
            raise InputError(f"--precision int8 runs FireNet networks only, not {type(model).__name__}")
        if model.cfg.kernel_size % 2 != 1:
            raise InputError(f"--precision int8 needs an odd kernel size, got {model.cfg.kernel_size}")
        if not int8_available():
            raise InputError("--precision int8 needs an x86 CPU with AVX2 and a torch with oneDNN; use fp32")
        if calib_steps < 1 or not margin > 0 or check_every < 1:
            raise InputError(
                f"int8 calibration needs calib_steps >= 1, margin > 0, check_every >= 1; got {calib_steps}, {margin}, {check_every}"
            )
        self.model = model.eval()
        self.cfg, self.arch = model.cfg, model.arch
        self.calib_steps, self.margin = int(calib_steps), float(margin)
        self.check_every = int(check_every)
        # calls: forward calls (a mirror ensemble's batch of 4 and its plain copy's batch of 1 alike); built:
        # whether the int8 convolutions ran (a stream of <= calib_steps calls stays float32); peak: None until checked
        self.stats: dict[str, Any] = {"calib_steps": self.calib_steps, "margin": self.margin, "calls": 0, "built": False,
                                      "peak": None}  # fmt: skip
        c = model.cfg.base_num_channels
        # per-channel max of the ReLU features each int8 layer takes: G1 / G2's input x, R1 / R2's conv2 input
        self._amax = {k: torch.zeros(c) for k in ("G1", "R1", "G2", "R2")}
        self._q: dict[str, Any] | None = None
        self._hooks: list = []  # the calibration's forward pre-hooks on the network's layers (removed once built)

    @property
    def num_bins(self) -> int:
        return self.model.num_bins

    def _observe(self, key: str, x: torch.Tensor) -> None:
        torch.maximum(self._amax[key], _channel_max(x), out=self._amax[key])

    def _build(self) -> None:
        m, c = self.model, self.cfg.base_num_channels
        for h in self._hooks:
            h.remove()
        state = np.full(c, 127.0, np.float32)  # GRU states: |h| <= 1

        # a channel silent during calibration gets a twentieth of its layer's range, not a vanishing one
        self._top = {k: torch.maximum(a, 0.05 * a.max()).mul(self.margin).clamp_min(1e-6) for k, a in self._amax.items()}
        self.stats["built"] = True

        def feat(key: str) -> np.ndarray:  # ReLU features: [0, margin * amax] in the 127 steps above the zero point
            return (127.0 / self._top[key].numpy()).astype(np.float32)

        q: dict[str, Any] = {}
        for g in ("G1", "G2"):
            inv, gru = np.concatenate([feat(g), state]), getattr(m, g)
            q[g] = (inv, QConv(gru.update_gate, inv), QConv(gru.reset_gate, inv), QConv(gru.out_gate, inv))
        for r in ("R1", "R2"):
            blk, inv2 = getattr(m, r), feat(r)
            q[r] = (state, QConv(blk.conv1, state, relu=True), inv2, QConv(blk.conv2, inv2))
        self._q = q

    def _check(self, key: str, x: torch.Tensor) -> None:
        if self.stats["calls"] % self.check_every == 0:
            self.stats["peak"] = max(self.stats["peak"] or 0.0, float((_channel_max(x) / self._top[key]).max()))

    def _gru(self, g: str, x: torch.Tensor, prev: torch.Tensor | None) -> torch.Tensor:
        inv, upd, rst, out = self._q[g]  # type: ignore[index]
        if prev is None:
            prev = zero_state(x, self.cfg.base_num_channels)
        self._check(g, x)
        q1 = quant_cat(x, prev, inv)
        update = upd(q1).sigmoid_()
        reset = rst(q1).sigmoid_()
        q2 = quant_cat(x, prev, inv, reset)
        return torch.lerp(prev, tanh_(out(q2)), update)

    def _res(self, r: str, s: torch.Tensor) -> torch.Tensor:
        inv1, conv1, inv2, conv2 = self._q[r]  # type: ignore[index]
        y = conv1(quant_cat(s, None, inv1))
        self._check(r, y)
        q = quant_cat(y, None, inv2)
        return conv2(q).add_(s).relu_()

    def forward(self, voxel: torch.Tensor, states: list | None = None) -> tuple[torch.Tensor, list]:
        if torch.is_grad_enabled():
            raise RuntimeError("Int8FireNet is for inference: call it under torch.no_grad() / inference_mode()")
        m = self.model
        self.stats["calls"] += 1
        if self._q is None and self.stats["calls"] <= self.calib_steps:
            if not self._hooks:  # FireNet's own float32 forward, recording each ReLU feature channel's largest value
                inputs = (("G1", m.G1), ("R1", m.R1.conv2), ("G2", m.G2), ("R2", m.R2.conv2))
                self._hooks = [mod.register_forward_pre_hook(lambda _, args, k=k: self._observe(k, args[0])) for k, mod in inputs]
            return m(voxel, states)
        if self._q is None:
            self._build()
        s1, s2 = states if states is not None else (None, None)
        voxel = voxel.float().contiguous(memory_format=torch.channels_last)
        x = m.head(voxel[:, : m._trunk_in]).contiguous(memory_format=torch.channels_last)
        s1 = self._gru("G1", x, s1)
        x = self._res("R1", s1)
        s2 = self._gru("G2", x, s2)
        x = self._res("R2", s2)
        return m.readout(x, voxel), [s1, s2]
