"""Mirror ensemble of a recurrent E2V network: the mean over the four flips of the stream.

The networks train on randomly flipped and turned sequences, so each mirrored copy of a stream is an
equally good input; their errors differ, and the mean of the four outputs (mapped back) is sharper:
+0.007 SSIM for the clean network on held-out 3D scenes (``weights/MODEL_CARD.md``) for four times the
network's cost (the input is built once). The mean over the group {id, flip x, flip y, both} makes
the ensemble itself mirror-equivariant. Each copy keeps its own recurrent state (a batch of four).
"""

from __future__ import annotations

from typing import Any

import torch

FLIPS: tuple[tuple[int, ...], ...] = ((), (-1,), (-2,), (-2, -1))  # dims of [B, C, H, W] flipped per copy


class FlipEnsemble(torch.nn.Module):
    """Wraps a model ``(x [B, C, H, W], state) -> (pred [B, 1, H, W], state)``; same call signature.

    The state it returns holds the copies' states stacked in the batch ([4 B, ...] per tensor); pass
    it back unchanged. ``cfg`` / ``num_bins`` / ``arch`` are the wrapped model's (input builders read them).
    """

    def __init__(self, model: torch.nn.Module):
        super().__init__()
        self.model = model
        self.cfg = getattr(model, "cfg", None)
        self.num_bins = getattr(model, "num_bins", 5)
        self.arch = getattr(model, "arch", None)

    def forward(self, x: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        if x.ndim != 4:
            from asyncevgs.errors import InputError

            raise InputError(f"FlipEnsemble input must be [B, C, H, W], got shape {tuple(x.shape)}")
        b = x.shape[0]
        xs = torch.cat([torch.flip(x, f) if f else x for f in FLIPS])
        pred, state = self.model(xs, state)
        outs = [torch.flip(p, f) if f else p for p, f in zip(pred.split(b), FLIPS)]
        return torch.stack(outs).mean(0), state
