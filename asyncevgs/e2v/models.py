"""E2VID (recurrent UNet, Rebecq et al. 2019) and FireNet (Scheerlinck et al. 2020) in plain torch.

Module and parameter names follow the released code (rpg_e2vid ``model/``, event_cnn_minimal) so that
the released state dicts load with ``load_state_dict(strict=True)``:

- E2VIDRecurrent: ``unetrecurrent.head.conv2d.*``, ``unetrecurrent.encoders.i.conv.conv2d.weight`` +
  ``.conv.norm_layer.*``, ``encoders.i.recurrent_block.Gates.*``, ``resblocks.i.{conv1,bn1,conv2,bn2}.*``,
  ``decoders.i.transposed_conv2d.*`` (or ``decoders.i.conv2d.*`` with upsample-conv) + ``norm_layer``,
  ``pred.conv2d.*`` + ``pred.norm_layer``. Convolutions followed by BatchNorm have no bias.
- FireNet: ``head.conv2d.*``, ``G1.{reset_gate,update_gate,out_gate}.*``, ``R1.{conv1,conv2}.*``, ``G2``,
  ``R2``, ``pred.conv2d.*``.

Both take a voxel grid [B, num_bins, H, W] and the previous recurrent state (None at the start) and
return (image [B, 1, H, W], state). E2VID's image is a sigmoid in [0, 1]; FireNet's released model has no
output activation (``final_activation`` chooses; our trained FireNet uses sigmoid).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import nn

from asyncevgs.errors import InputError

Norm = Literal["none", "BN", "IN"]


def _norm_of(norm: str | None) -> str | None:
    if norm in (None, "none", "None", ""):
        return None
    if norm in ("BN", "IN"):
        return norm
    raise InputError(f"unknown norm {norm!r} (BN | IN | none)")


def _activation(name: str | None):
    if name is None:
        return None
    if name == "relu":
        return torch.relu
    if name == "sigmoid":
        return torch.sigmoid
    if name == "tanh":
        return torch.tanh
    raise InputError(f"unknown activation {name!r} (relu | sigmoid | tanh | None)")


_IN_PLACE = {torch.relu: torch.relu_, torch.sigmoid: torch.sigmoid_, torch.tanh: torch.tanh_}


class _NormAct(nn.Module):
    """Shared tail of rpg_e2vid's conv layers: optional ``norm_layer`` (BN / IN) then activation.

    Attribute names are the released checkpoints' (``norm_layer``); subclasses add their conv."""

    def __init__(self, cout: int, activation: str | None, norm: str | None):
        super().__init__()
        self.norm = _norm_of(norm)
        self.act = _activation(activation)
        if self.norm == "BN":
            self.norm_layer = nn.BatchNorm2d(cout)
        elif self.norm == "IN":
            self.norm_layer = nn.InstanceNorm2d(cout, track_running_stats=True)

    def _finish(self, out: torch.Tensor) -> torch.Tensor:
        if self.norm is not None:
            out = self.norm_layer(out)
        if self.act is None:
            return out
        return self.act(out) if torch.is_grad_enabled() else _IN_PLACE[self.act](out)  # same values, no new tensor


class ConvLayer(_NormAct):
    """conv2d -> optional norm_layer -> activation (rpg_e2vid ``ConvLayer``)."""

    def __init__(
        self,
        cin: int,
        cout: int,
        kernel_size: int,
        stride: int = 1,
        padding: int = 0,
        activation: str | None = "relu",
        norm: str | None = None,
    ):
        super().__init__(cout, activation, norm)
        self.conv2d = nn.Conv2d(cin, cout, kernel_size, stride, padding, bias=self.norm != "BN")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._finish(self.conv2d(x))


class TransposedConvLayer(_NormAct):
    """Stride-2 transposed conv (output_padding 1, so H -> 2H) -> norm -> activation."""

    def __init__(
        self, cin: int, cout: int, kernel_size: int, padding: int = 0, activation: str | None = "relu", norm: str | None = None
    ):
        super().__init__(cout, activation, norm)
        self.transposed_conv2d = nn.ConvTranspose2d(
            cin, cout, kernel_size, stride=2, padding=padding, output_padding=1, bias=self.norm != "BN"
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._finish(self.transposed_conv2d(x))


class UpsampleConvLayer(_NormAct):
    """Bilinear x2 upsampling -> conv -> norm -> activation."""

    def __init__(
        self,
        cin: int,
        cout: int,
        kernel_size: int,
        stride: int = 1,
        padding: int = 0,
        activation: str | None = "relu",
        norm: str | None = None,
    ):
        super().__init__(cout, activation, norm)
        self.conv2d = nn.Conv2d(cin, cout, kernel_size, stride, padding, bias=self.norm != "BN")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._finish(self.conv2d(F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)))


def tanh_(t: torch.Tensor) -> torch.Tensor:
    """tanh in place (no autograd): 2 sigmoid(2 t) - 1 in float32, 4 passes that together take a fifth of
    torch.tanh's time on CPU (absolute error ~1e-7); other dtypes (bf16 under autocast) keep tanh_, whose
    error near 0 is relative where this form's would be absolute at bf16's coarse spacing near 1."""
    if t.dtype != torch.float32:
        return t.tanh_()
    return t.mul_(2.0).sigmoid_().mul_(2.0).sub_(1.0)


def zero_state(x: torch.Tensor, channels: int) -> torch.Tensor:
    """A zero recurrent state [B, channels, H, W] in ``x``'s memory format (channels-last inputs keep
    the whole step channels-last: ~1.3x faster convolutions on CPU, ``stream.NetworkReconstructor``)."""
    z = x.new_zeros(x.shape[0], channels, *x.shape[2:])
    cl = x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous()
    return z.contiguous(memory_format=torch.channels_last) if cl else z


class ConvLSTM(nn.Module):
    """Convolutional LSTM; state (hidden, cell), each [B, hidden, H, W]. Gate order i, f, o, g as released."""

    def __init__(self, input_size: int, hidden_size: int, kernel_size: int):
        super().__init__()
        self.hidden_size = hidden_size
        self.Gates = nn.Conv2d(input_size + hidden_size, 4 * hidden_size, kernel_size, padding=kernel_size // 2)

    def forward(self, x: torch.Tensor, prev: tuple[torch.Tensor, torch.Tensor] | None) -> tuple[torch.Tensor, torch.Tensor]:
        if prev is None:
            z = zero_state(x, self.hidden_size)
            prev = (z, z)
        h, c = prev
        i, f, o, g = self.Gates(torch.cat([x, h], 1)).chunk(4, 1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, c


class ConvGRU(nn.Module):
    """Convolutional GRU; state [B, hidden, H, W]."""

    def __init__(self, input_size: int, hidden_size: int, kernel_size: int):
        super().__init__()
        self.hidden_size = hidden_size
        pad = kernel_size // 2
        self.reset_gate = nn.Conv2d(input_size + hidden_size, hidden_size, kernel_size, padding=pad)
        self.update_gate = nn.Conv2d(input_size + hidden_size, hidden_size, kernel_size, padding=pad)
        self.out_gate = nn.Conv2d(input_size + hidden_size, hidden_size, kernel_size, padding=pad)
        for conv in (self.reset_gate, self.update_gate, self.out_gate):  # as released
            nn.init.orthogonal_(conv.weight)
            nn.init.constant_(conv.bias, 0.0)

    def forward(self, x: torch.Tensor, prev: torch.Tensor | None) -> torch.Tensor:
        if prev is None:
            prev = zero_state(x, self.hidden_size)
        stacked = torch.cat([x, prev], 1)
        if not torch.is_grad_enabled():
            return self._forward_inplace(x, prev, stacked)
        update = torch.sigmoid(self.update_gate(stacked))
        reset = torch.sigmoid(self.reset_gate(stacked))
        out = torch.tanh(self.out_gate(torch.cat([x, prev * reset], 1)))
        return prev * (1 - update) + out * update

    def _forward_inplace(self, x: torch.Tensor, prev: torch.Tensor, stacked: torch.Tensor) -> torch.Tensor:
        """The forward without autograd: the same values (to float rounding) with the elementwise steps
        in place, the reset applied inside ``stacked`` (no second cat), tanh as 2 sigmoid(2x) - 1 in
        float32 and the blend as one lerp. 1.3x the speed of a FireNet step at 320x180 on 2 cores: each
        new 15 MB tensor costs its page faults, and torch's float32 tanh is 5x slower than sigmoid."""
        update = self.update_gate(stacked).sigmoid_()
        reset = self.reset_gate(stacked).sigmoid_()
        stacked[:, x.shape[1] :].mul_(reset)  # now cat([x, prev * reset])
        out = tanh_(self.out_gate(stacked))
        if out.dtype != prev.dtype:  # lerp needs one dtype (the autograd path promotes)
            out, update = out.to(prev.dtype), update.to(prev.dtype)
        return torch.lerp(prev, out, update)  # prev * (1 - update) + out * update


class RecurrentConvLayer(nn.Module):
    """ConvLayer followed by a ConvLSTM or ConvGRU (the E2VID encoder)."""

    def __init__(
        self,
        cin: int,
        cout: int,
        kernel_size: int = 3,
        stride: int = 1,
        padding: int = 0,
        recurrent_block_type: str = "convlstm",
        norm: str | None = None,
    ):
        super().__init__()
        if recurrent_block_type not in ("convlstm", "convgru"):
            raise InputError(f"unknown recurrent_block_type {recurrent_block_type!r} (convlstm | convgru)")
        self.lstm = recurrent_block_type == "convlstm"
        self.conv = ConvLayer(cin, cout, kernel_size, stride, padding, "relu", norm)
        self.recurrent_block = (ConvLSTM if self.lstm else ConvGRU)(cout, cout, 3)

    def forward(self, x: torch.Tensor, prev: Any) -> tuple[torch.Tensor, Any]:
        x = self.conv(x)
        state = self.recurrent_block(x, prev)
        return (state[0] if self.lstm else state), state


class ResidualBlock(nn.Module):
    """conv1 -> bn1 -> relu -> conv2 -> bn2 -> + x -> relu (torchvision-style basic block)."""

    def __init__(self, cin: int, cout: int, norm: str | None = None):
        super().__init__()
        self.norm = _norm_of(norm)
        bias = self.norm != "BN"
        self.conv1 = nn.Conv2d(cin, cout, 3, 1, 1, bias=bias)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=bias)
        if self.norm == "BN":
            self.bn1, self.bn2 = nn.BatchNorm2d(cout), nn.BatchNorm2d(cout)
        elif self.norm == "IN":
            self.bn1, self.bn2 = nn.InstanceNorm2d(cout), nn.InstanceNorm2d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv1(x)
        if self.norm is not None:
            out = self.bn1(out)
        grad = torch.is_grad_enabled()  # without autograd the elementwise steps run in place (same values)
        out = torch.relu(out) if grad else out.relu_()
        out = self.conv2(out)
        if self.norm is not None:
            out = self.bn2(out)
        return torch.relu(out + x) if grad else out.add_(x).relu_()


def _cutoffs(values: object) -> tuple[float, ...]:
    """Config field ``hpf_inputs`` as a tuple of floats (checkpoints store a list)."""
    return tuple(float(c) for c in (values or ()))  # type: ignore[union-attr]


@dataclass
class E2VIDConfig:
    """Configuration of the recurrent UNet; the defaults are the released E2VID_lightweight's."""

    num_bins: int = 5  # voxel-grid bins (input channels)
    recurrent_block_type: str = "convlstm"  # convlstm | convgru
    num_encoders: int = 3  # stride-2 recurrent encoders (input padded to a multiple of 2**num_encoders)
    base_num_channels: int = 32  # channels after the head; doubled by each encoder
    num_residual_blocks: int = 2  # at the bottleneck
    norm: str | None = "BN"  # BN | IN | None
    use_upsample_conv: bool = False  # False: transposed-conv decoders (released lightweight model)
    skip_type: str = "sum"  # sum | concat
    # extra input channels: high-pass-filter states at these cutoffs, Hz (inputs.py); () as released
    hpf_inputs: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        self.hpf_inputs = _cutoffs(self.hpf_inputs)


@dataclass
class FireNetConfig:
    """Configuration of FireNet; defaults are the released model's (~38k parameters)."""

    num_bins: int = 5  # voxel-grid bins (input channels)
    base_num_channels: int = 16  # width of every layer
    kernel_size: int = 3  # head and ConvGRU kernels
    final_activation: str | None = None  # None as released; "sigmoid" for our trained weights
    hpf_inputs: tuple[
        float, ...
    ] = ()  # extra input channels: high-pass-filter states at these cutoffs, Hz (inputs.py); () as released
    # residual output on the hpf inputs: the pre-activation image is a per-frame soft choice among the
    # scaled hpf states plus the network's correction (see FireNet); needs hpf_inputs. False as released
    hpf_skip: bool = False
    # with hpf_skip: whether the layers below the output see the hpf states too. False keeps them to the
    # voxel grid: seeing the states, they learnt to rebuild the slow filter themselves on our training
    # data, and that failed on the longer, denser 3D streams (weights/MODEL_CARD.md, round 3)
    trunk_hpf: bool = True

    def __post_init__(self) -> None:
        self.hpf_inputs = _cutoffs(self.hpf_inputs)
        if self.hpf_skip and not self.hpf_inputs:
            raise InputError("FireNet hpf_skip needs hpf_inputs (the states it passes through)")


class UNetRecurrent(nn.Module):
    """The E2VID recurrent UNet body (held as ``unetrecurrent`` by E2VIDRecurrent)."""

    def __init__(self, cfg: E2VIDConfig):
        super().__init__()
        if cfg.skip_type not in ("sum", "concat"):
            raise InputError(f"unknown skip_type {cfg.skip_type!r} (sum | concat)")
        self.cfg = cfg
        base, n = cfg.base_num_channels, cfg.num_encoders
        cat = cfg.skip_type == "concat"
        self.head = ConvLayer(cfg.num_bins + len(cfg.hpf_inputs), base, 5, 1, 2)
        self.encoders = nn.ModuleList(
            RecurrentConvLayer(base * 2**i, base * 2 ** (i + 1), 5, 2, 2, cfg.recurrent_block_type, cfg.norm) for i in range(n)
        )
        top = base * 2**n
        self.resblocks = nn.ModuleList(ResidualBlock(top, top, cfg.norm) for _ in range(cfg.num_residual_blocks))
        self.decoders = nn.ModuleList()
        for size in reversed([base * 2 ** (i + 1) for i in range(n)]):
            cin = 2 * size if cat else size
            if cfg.use_upsample_conv:
                self.decoders.append(UpsampleConvLayer(cin, size // 2, 5, padding=2, norm=cfg.norm))
            else:
                self.decoders.append(TransposedConvLayer(cin, size // 2, 5, padding=2, norm=cfg.norm))
        self.pred = ConvLayer(2 * base if cat else base, 1, 1, activation=None, norm=cfg.norm)

    def _skip(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return a + b if self.cfg.skip_type == "sum" else torch.cat([a, b], 1)

    def forward(self, x: torch.Tensor, states: list | None) -> tuple[torch.Tensor, list]:
        x = self.head(x)
        head = x
        states = states if states is not None else [None] * len(self.encoders)
        blocks, new_states = [], []
        for enc, s in zip(self.encoders, states):
            x, st = enc(x, s)
            blocks.append(x)
            new_states.append(st)
        for rb in self.resblocks:
            x = rb(x)
        for i, dec in enumerate(self.decoders):
            x = dec(self._skip(x, blocks[len(self.encoders) - i - 1]))
        return torch.sigmoid(self.pred(self._skip(x, head))), new_states


class E2VIDRecurrent(nn.Module):
    """E2VID: voxel grid [B, num_bins (+ len(hpf_inputs)), H, W] -> image [B, 1, H, W] in [0, 1], recurrent state.

    H and W may be anything: the input is zero-padded to a multiple of 2**num_encoders and the output
    cropped back, as the released reconstructor does.
    """

    arch = "E2VIDRecurrent"

    def __init__(self, cfg: E2VIDConfig | None = None):
        super().__init__()
        self.cfg = cfg or E2VIDConfig()
        self.unetrecurrent = UNetRecurrent(self.cfg)

    @property
    def num_bins(self) -> int:
        return self.cfg.num_bins

    def forward(self, voxel: torch.Tensor, states: list | None = None) -> tuple[torch.Tensor, list]:
        h, w = voxel.shape[-2:]
        m = 2**self.cfg.num_encoders
        ph, pw = (-h) % m, (-w) % m
        if ph or pw:  # pad right/bottom; the state keeps the padded size, so pad every step the same
            voxel = F.pad(voxel, (0, pw, 0, ph))
        img, states = self.unetrecurrent(voxel, states)
        return img[..., :h, :w], states

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.cfg)


class FireNet(nn.Module):
    """FireNet: voxel grid [B, num_bins (+ len(hpf_inputs)), H, W] -> image [B, 1, H, W], state [2 x [B, C, H, W]].

    With ``hpf_skip`` the image is ``act(sum_k g_k s_k L_k + b + pred(x))``: L_k [B, K, H, W] are the
    K hpf input channels (log intensity), g [B, K] = softmax of ``gate(log(std_k + 0.01))`` with std_k
    the spatial std of L_k over the frame (a per-frame choice of cutoff), s_k and b learnt scalars
    (``skip_scale``, ``skip_bias``). ``pred`` starts at zero, so a fresh model is the filter bank with
    the gate's starting rule, and the network learns a correction on top: the long memory lives in
    the filters, which a small recurrent net trained on short sequences does not keep.
    """

    arch = "FireNet"

    def __init__(self, cfg: FireNetConfig | None = None):
        super().__init__()
        self.cfg = cfg or FireNetConfig()
        c, k = self.cfg.base_num_channels, self.cfg.kernel_size
        self._trunk_in = self.cfg.num_bins + (
            len(self.cfg.hpf_inputs) if self.cfg.trunk_hpf or not self.cfg.hpf_skip else 0
        )  # input channels the layers see
        self.head = ConvLayer(self._trunk_in, c, k, padding=k // 2)
        self.G1 = ConvGRU(c, c, k)
        self.R1 = ResidualBlock(c, c)
        self.G2 = ConvGRU(c, c, k)
        self.R2 = ResidualBlock(c, c)
        self.pred = ConvLayer(c, 1, 1, activation=None)
        self._final = _activation(self.cfg.final_activation)
        if self.cfg.hpf_skip:
            n = len(self.cfg.hpf_inputs)
            # the choice among the filters is made per frame, from the log spatial std of each filter state:
            # whether the slow filter can be trusted is a property of the stream (noise and threshold
            # mismatch inflate its spread), which a gate on learnt features mistook for image content
            self.gate = nn.Linear(n, n)
            self.skip_scale = nn.Parameter(torch.ones(n))
            self.skip_bias = nn.Parameter(torch.zeros(1))
            with torch.no_grad():
                for m in (self.pred.conv2d, self.gate):
                    m.weight.zero_()
                    m.bias.zero_()
                # start with a rule that the training refines: prefer the filter with the smallest spread,
                # logit_k = -4 log std_k, with a head start of 4 log 2 for the slowest (first) filter, i.e.
                # the 1 Hz / 10 Hz pair switches where the slow state spreads twice as wide as the fast one
                # (clean 3D scenes ~1.3-1.5, v2e-noisy ~3; measured on the simulator's presets)
                self.gate.weight.copy_(-4.0 * torch.eye(n))
                self.gate.bias[0] = 4.0 * math.log(2.0)

    @property
    def num_bins(self) -> int:
        return self.cfg.num_bins

    def forward(self, voxel: torch.Tensor, states: list | None = None) -> tuple[torch.Tensor, list]:
        s1, s2 = states if states is not None else (None, None)
        x = self.head(voxel[:, : self._trunk_in])
        s1 = self.G1(x, s1)
        x = self.R1(s1)
        s2 = self.G2(x, s2)
        return self.readout(self.R2(s2), voxel), [s1, s2]

    def readout(self, x: torch.Tensor, voxel: torch.Tensor) -> torch.Tensor:
        """The image [B, 1, H, W] from the last block's features x [B, C, H, W] (and the hpf skip's
        channels of ``voxel``); ``int8.Int8FireNet`` shares it."""
        img = self.pred(x)
        if self.cfg.hpf_skip:
            L = voxel[:, self.cfg.num_bins :]  # [B, K, H, W] hpf log states
            g = torch.softmax(self.gate(torch.log(L.std((2, 3)) + 0.01)), dim=1)[:, :, None, None]
            self.last_correction = img  # [B, 1, H, W], read by the training loss (LossConfig.w_correction)
            img = img + (g * L * self.skip_scale[None, :, None, None]).sum(1, keepdim=True) + self.skip_bias
        return self._final(img) if self._final is not None else img

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.cfg)


E2VModel = E2VIDRecurrent | FireNet


def build_model(arch: str, config: dict[str, Any] | None = None) -> E2VModel:
    """Model from an architecture name and a config dict (unknown keys are ignored, as released code does)."""
    config = dict(config or {})
    if arch in ("E2VIDRecurrent", "E2VID_lightweight"):
        fields = E2VIDConfig.__dataclass_fields__
        return E2VIDRecurrent(E2VIDConfig(**{k: v for k, v in config.items() if k in fields}))
    if arch == "FireNet":
        fields = FireNetConfig.__dataclass_fields__
        return FireNet(FireNetConfig(**{k: v for k, v in config.items() if k in fields}))
    raise InputError(f"unknown model architecture {arch!r} (E2VIDRecurrent | FireNet)")


def num_parameters(model: nn.Module) -> int:
    """Trainable parameter count."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


__all__ = ["E2VIDConfig", "E2VIDRecurrent", "FireNet", "FireNetConfig", "build_model", "num_parameters"]
