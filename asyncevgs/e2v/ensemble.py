"""Mirror ensemble of a recurrent E2V network: the mean over the four flips of the stream.

The networks train on randomly flipped and turned sequences, so each mirrored copy of a stream is an
equally good input; their errors differ, and the mean of the four outputs (mapped back) is sharper:
+0.007 SSIM for the clean network on held-out 3D scenes (``weights/MODEL_CARD.md``) for four times the
network's cost (the input is built once). The mean over the group {id, flip x, flip y, both} makes
the ensemble itself mirror-equivariant. Each copy keeps its own recurrent state (a batch of four).

The copies can also run on some windows only (``stream.sparse_steps``: the windows just before a
written frame): :meth:`FlipEnsemble.plain` runs the unflipped copy alone and returns its state, and a
call of the ensemble with such a one-copy state starts the mirrored copies from the mirror images of
it (the state the mirrored stream would have if the network were exactly mirror-equivariant).
"""

from __future__ import annotations

from typing import Any

import torch

FLIPS: tuple[tuple[int, ...], ...] = ((), (-1,), (-2,), (-2, -1))  # dims of [B, C, H, W] flipped per copy


def _map_state(state: Any, fn) -> Any:
    """``fn`` applied to every tensor of a recurrent state (nested lists / tuples of tensors, or None)."""
    if state is None:
        return None
    if torch.is_tensor(state):
        return fn(state)
    return type(state)(_map_state(s, fn) for s in state)


def _state_batch(state: Any) -> int | None:
    """Batch size of a recurrent state (its first tensor's), None when it holds none."""
    if state is None:
        return None
    if torch.is_tensor(state):
        return int(state.shape[0])
    for s in state:
        b = _state_batch(s)
        if b is not None:
            return b
    return None


class FlipEnsemble(torch.nn.Module):
    """Wraps a model ``(x [B, C, H, W], state) -> (pred [B, 1, H, W], state)``; same call signature.

    The state it returns holds the copies' states stacked in the batch ([4 B, ...] per tensor); pass
    it back unchanged. A state of batch B (from :meth:`plain`) starts the mirrored copies from its
    mirror images. ``cfg`` / ``num_bins`` / ``arch`` are the wrapped model's (input builders read them).
    """

    def __init__(self, model: torch.nn.Module):
        super().__init__()
        self.model = model
        self.cfg = getattr(model, "cfg", None)
        self.num_bins = getattr(model, "num_bins", 5)
        self.arch = getattr(model, "arch", None)

    @staticmethod
    def _check(x: torch.Tensor) -> int:
        if x.ndim != 4:
            from asyncevgs.errors import InputError

            raise InputError(f"FlipEnsemble input must be [B, C, H, W], got shape {tuple(x.shape)}")
        return int(x.shape[0])

    def forward(self, x: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        b = self._check(x)
        if _state_batch(state) == b:  # the unflipped copy's state alone: mirror it for the other copies
            state = _map_state(state, lambda s: torch.cat([torch.flip(s, f) if f else s for f in FLIPS]))
        xs = torch.cat([torch.flip(x, f) if f else x for f in FLIPS])
        pred, state = self.model(xs, state)
        outs = [torch.flip(p, f) if f else p for p, f in zip(pred.split(b), FLIPS)]
        return torch.stack(outs).mean(0), state

    def plain(self, x: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        """The unflipped copy alone (a quarter of the cost): its prediction and its state (batch B).
        An ensemble state (batch 4 B) is cut to that copy's part, which the other copies never touch."""
        b = self._check(x)
        if _state_batch(state) == 4 * b:
            state = _map_state(state, lambda s: s[:b])
        return self.model(x, state)


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    """The network a :class:`FlipEnsemble` wraps; any other model as it is."""
    return model.model if isinstance(model, FlipEnsemble) else model
