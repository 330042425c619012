"""The network input of each window: the voxel grid, plus high-pass-filter states for models that take them.

Our ``firenet-hpf`` weights see, besides the 5-bin voxel grid of the window, the log-intensity
estimates of per-pixel high-pass filters (``hpf.HighPassFilter`` with a fixed step of 0.2 per event
and the model's cutoffs) at the window's end: a leaky integral of all past events that a 38k-parameter
recurrent network cannot learn to keep itself within a CPU training budget. Released E2VID / FireNet
checkpoints take the voxel grid only (``hpf_inputs`` empty).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from asyncevgs.e2v.balance import PolarityGains
from asyncevgs.e2v.hpf import HighPassFilter
from asyncevgs.e2v.voxel import events_to_voxel
from asyncevgs.events.base import Events

HPF_INPUT_CONTRAST = 0.2  # log step per event of the input filters (the true threshold is unknown)


class ModelInput:
    """Stateful builder: call once per window, in stream order.

    >>> mk = ModelInput(5, (1.0, 10.0), 320, 180, t_init=t_first)
    >>> x = mk(window_events, t_end_us)   # float32 tensor [1, 5 + 2, 180, 320]
    """

    def __init__(
        self,
        num_bins: int,
        hpf_inputs: Sequence[float],
        width: int,
        height: int,
        t_init: int = 0,
        gains: PolarityGains | None = None,
    ):
        self.num_bins = int(num_bins)
        self.width, self.height = int(width), int(height)
        self.gains = gains  # per-pixel polarity weights (balance.py) for the voxel grid and the filters; None: +-1
        self.filters = [HighPassFilter(width, height, float(c), HPF_INPUT_CONTRAST, t_init, gains) for c in hpf_inputs]

    @property
    def channels(self) -> int:
        return self.num_bins + len(self.filters)

    def array(self, events: Events, t_end: int) -> np.ndarray:
        """Input of one window as float32 [channels, H, W]."""
        vox = events_to_voxel(events, self.num_bins, self.width, self.height, gains=self.gains)
        if not self.filters:
            return vox
        extra = []
        for f in self.filters:
            f.update(events)
            extra.append(f.log_estimate(int(t_end)))
        return np.concatenate([vox, np.stack(extra)]).astype(np.float32)

    def advance(self, events: Events) -> None:
        """Feed events to the filter states only (no window): a history before the first window."""
        for f in self.filters:
            f.update(events)

    def __call__(self, events: Events, t_end: int) -> torch.Tensor:
        """Input of one window as a batch of one, float32 tensor [1, channels, H, W]."""
        return torch.from_numpy(self.array(events, t_end))[None]


def model_input_for(
    model: torch.nn.Module, width: int, height: int, t_init: int = 0, gains: PolarityGains | None = None
) -> ModelInput:
    """The input builder a loaded model needs (its ``cfg.hpf_inputs``, if any); ``gains`` as ModelInput's."""
    cfg = getattr(model, "cfg", None)
    return ModelInput(getattr(model, "num_bins", 5), tuple(getattr(cfg, "hpf_inputs", ()) or ()), width, height, t_init, gains)
