"""Net2WiderNet (Chen et al. 2016) for FireNet: a wider network that computes the same function.

Every layer of FireNet has the same width C (head, both ConvGRUs, both residual blocks), joined by
element-wise ops (GRU update, residual sums), so one channel map g: [C'] -> [C] serves them all: new
channel j copies old channel g(j) (g(j) = j for j < C, a random old channel beyond), and each weight
that *reads* channel j is divided by the number of copies of g(j). Replicated channels then hold equal
values at every step (the recurrent states start at zero), so the sums they feed are unchanged.
Copies would get equal gradients forever; a little noise on the copies' incoming weights breaks that.
"""

from __future__ import annotations

import torch

from asyncevgs.e2v.models import FireNet, FireNetConfig
from asyncevgs.errors import InputError


def channel_map(old: int, new: int, generator: torch.Generator) -> torch.Tensor:
    """g [new] int64: identity on the first ``old`` channels, uniform random old channels after them."""
    if not 0 < old <= new:
        raise InputError(f"widening needs 0 < old width <= new width, got {old} -> {new}")
    return torch.cat([torch.arange(old), torch.randint(0, old, (new - old,), generator=generator)])


def widen_firenet(model: FireNet, channels: int, generator: torch.Generator | None = None, noise: float = 0.05) -> FireNet:
    """A FireNet of width ``channels`` that computes what ``model`` does (up to ``noise``).

    ``noise``: std of the noise added to the copies' incoming weights, relative to each tensor's std
    (0: the exact same function, up to float rounding; 0.05 is ``TrainConfig.widen_noise``'s default).
    The residual output (``hpf_skip``) is not supported: its gate and skip parameters are not mapped."""
    if not isinstance(model, FireNet):
        raise InputError(f"widening is for FireNet, got {type(model).__name__}")
    if model.cfg.hpf_skip:
        raise InputError("widening a FireNet with hpf_skip is not supported")
    c = model.cfg.base_num_channels
    generator = generator or torch.Generator().manual_seed(0)
    g = channel_map(c, channels, generator)
    counts = torch.bincount(g, minlength=c).to(torch.float32)
    scale = 1.0 / counts[g]  # [C'] divisor of each copy's outgoing share
    cfg = FireNetConfig(**{**model.config_dict(), "base_num_channels": channels})
    wide = FireNet(cfg)
    old = model.state_dict()
    new = {}

    def rows(w: torch.Tensor) -> torch.Tensor:  # output channels copied
        return w[g]

    def cols(w: torch.Tensor, start: int) -> torch.Tensor:  # input channels [start, start + C) read through g
        view = w[:, start + g] * scale.view(1, -1, *([1] * (w.dim() - 2)))
        return torch.cat([w[:, :start], view, w[:, start + c :]], 1)

    for name, w in old.items():
        layer = name.rsplit(".", 1)[0]
        if name.startswith("head."):  # reads the input (not widened), writes C
            new[name] = rows(w)
        elif name.startswith("pred."):  # reads C, writes the image
            new[name] = cols(w, 0) if name.endswith("weight") else w.clone()
        elif layer.startswith(("G1.", "G2.")):  # conv over cat(x [C], h [C]) -> C
            new[name] = rows(cols(cols(w, 0), channels)) if name.endswith("weight") else rows(w)
        elif layer.startswith(("R1.", "R2.")):
            new[name] = rows(cols(w, 0)) if name.endswith("weight") else rows(w)
        else:
            raise InputError(f"widening: unexpected FireNet parameter {name!r}")
    if noise > 0:
        extra = torch.arange(channels) >= c
        for name, w in new.items():
            if name.endswith("weight") and not name.startswith("pred."):
                eps = torch.randn(w.shape, generator=generator, dtype=w.dtype) * (noise * float(w.std()))
                new[name] = w + eps * extra.view(-1, *([1] * (w.dim() - 1))).to(w.dtype)
    wide.load_state_dict(new)
    return wide


def widen_to(
    init: torch.nn.Module, model: torch.nn.Module, generator: torch.Generator, noise: float
) -> tuple[torch.nn.Module, int | None]:
    """Init weights for ``model``: ``init`` widened to its width when both are FireNets and ``init`` is the
    narrower, else ``init`` itself. Returns (weights, the width widened from or None)."""
    if isinstance(init, FireNet) and isinstance(model, FireNet) and init.cfg.base_num_channels < model.cfg.base_num_channels:
        return widen_firenet(init, model.cfg.base_num_channels, generator, noise), init.cfg.base_num_channels
    return init, None


__all__ = ["channel_map", "widen_firenet", "widen_to"]
