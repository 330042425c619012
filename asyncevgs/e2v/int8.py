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

The update and reset gates run as one convolution of 32 output channels (:func:`stacked_conv`). Every
elementwise step between two convolutions is one numba pass that also writes the next convolution's
u8 codes (``int8_ops``: the sigmoids and the reset product, the tanh and the blend, the residual's
sum and ReLU), each with a pure-torch reference there.
"""

from __future__ import annotations

import platform
from typing import Any

import numpy as np
import torch
from torch import nn

from asyncevgs.e2v.int8_ops import ZP, blend, gates, quant_cat, residual_out
from asyncevgs.e2v.models import FireNet, zero_state
from asyncevgs.errors import InputError

# weights in [-63, 63] (7 bits): CPUs without VNNI (AVX2) multiply u8 x s8 pairs into int16 with saturation
# (vpmaddubsw; 2 x 255 x 127 overflows), which 63 avoids; AVX2 and AVX-512 VNNI then give the same images
W_MAX = 63


def stacked_conv(*convs: nn.Conv2d) -> nn.Conv2d:
    """One convolution whose output channels are those of ``convs`` in turn (same input, kernel and
    geometry): the GRU's update and reset gates as one oneDNN call, 1.2x (AVX-512 VNNI) to 1.3x (AVX2)
    faster than two at 16 output channels."""
    c0 = convs[0]
    out = nn.Conv2d(c0.in_channels, sum(c.out_channels for c in convs), c0.kernel_size, c0.stride, c0.padding, c0.dilation,
                    bias=c0.bias is not None)  # fmt: skip
    with torch.no_grad():
        out.weight.copy_(torch.cat([c.weight for c in convs]))
        if c0.bias is not None:
            out.bias.copy_(torch.cat([c.bias for c in convs]))
    return out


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
            q[g] = (inv, QConv(stacked_conv(gru.update_gate, gru.reset_gate), inv), QConv(gru.out_gate, inv))
        for r in ("R1", "R2"):
            blk, inv2 = getattr(m, r), feat(r)
            q[r] = (QConv(blk.conv1, state, relu=True), inv2, QConv(blk.conv2, inv2))
        self._q, self._state_inv = q, state

    def _due(self) -> bool:
        return self.stats["calls"] % self.check_every == 0

    def _check(self, key: str, x: torch.Tensor) -> None:
        if self._due():
            self.stats["peak"] = max(self.stats["peak"] or 0.0, float((_channel_max(x) / self._top[key]).max()))

    def _gru(self, g: str, q1: torch.Tensor, prev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The ConvGRU on its input's codes ``q1`` (of cat(x, prev)): the new state and its codes."""
        inv, upd_rst, out = self._q[g]  # type: ignore[index]
        update = gates(upd_rst(q1), q1, prev, inv)  # q1 is now the out gate's input
        return blend(out(q1), update, prev, self._state_inv)

    def _res(self, r: str, s: torch.Tensor, qs: torch.Tensor, nxt: tuple[str, torch.Tensor] | None = None):
        """The residual block on the state ``s`` (codes ``qs``): its output, or with ``nxt`` (the next
        GRU's name and state) the codes of cat(output, state) that GRU takes."""
        conv1, inv2, conv2 = self._q[r]  # type: ignore[index]
        y = conv1(qs)
        self._check(r, y)
        c2 = conv2(quant_cat(y, None, inv2))
        if nxt is None:
            return residual_out(c2, s)[0]
        g, prev = nxt
        x, q = residual_out(c2, s, prev, self._q[g][0], keep=self._due())  # type: ignore[index]
        if x is not None:
            self._check(g, x)
        return q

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
        c = self.cfg.base_num_channels
        voxel = voxel.float().contiguous(memory_format=torch.channels_last)
        x = m.head(voxel[:, : m._trunk_in]).contiguous(memory_format=torch.channels_last)
        s1, s2 = states if states is not None else (None, None)
        s1 = zero_state(x, c) if s1 is None else s1
        s2 = zero_state(x, c) if s2 is None else s2
        self._check("G1", x)
        s1, qs1 = self._gru("G1", quant_cat(x, s1, self._q["G1"][0]), s1)
        s2, qs2 = self._gru("G2", self._res("R1", s1, qs1, ("G2", s2)), s2)
        x = self._res("R2", s2, qs2)
        return m.readout(x, voxel), [s1, s2]
