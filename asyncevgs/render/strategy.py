"""gsplat's ``DefaultStrategy`` (3DGS densification) for our renderer, with the 1.5.3 reset bug fixed.

The strategy itself is device-agnostic torch and reads only what our ``rasterization()`` fills in
``meta`` (means2d with ``.grad`` / ``.absgrad``, radii, width, height, n_cameras, gaussian_ids).
gsplat 1.5.3 tests ``step % self.reset_every == 0 & step > 0``, which Python parses as a chained
comparison that is always False, so the opacity reset never fires; :class:`DefaultStrategyFixed`
applies it at the steps upstream (after 1.5.3) does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from gsplat.strategy import DefaultStrategy
from gsplat.strategy.ops import reset_opa


def reset_bug_present() -> bool:
    """True when the installed gsplat's DefaultStrategy never resets opacities (the 1.5.3 bug)."""
    step, every = 3000, 3000
    return not (step % every == 0 & step > 0)  # the expression exactly as 1.5.3 writes it


@dataclass
class DefaultStrategyFixed(DefaultStrategy):
    """``DefaultStrategy`` whose opacity reset fires every ``reset_every`` steps (step > 0).

    The reset (opacities clamped to ``2 * prune_opa`` post-sigmoid, their Adam state zeroed) happens
    only while ``step < refine_stop_iter``, as in upstream gsplat.

    ``cap_max`` (0: none) bounds growth: when duplicating and splitting every Gaussian above
    ``grow_grad2d`` would pass the cap, only those with the highest mean gradients grow (each one
    adds one Gaussian), so a CPU run's cost stays bounded. Pruning is unchanged.
    """

    cap_max: int = 0

    def _grow_gs(self, params, optimizers, state, step):  # type: ignore[override]
        if self.cap_max <= 0:
            return super()._grow_gs(params, optimizers, state, step)
        budget = self.cap_max - len(params["means"])
        if budget <= 0:
            return 0, 0
        grads = state["grad2d"] / state["count"].clamp_min(1)
        high = grads[grads > self.grow_grad2d]
        if len(high) <= budget:
            return super()._grow_gs(params, optimizers, state, step)
        threshold = self.grow_grad2d
        # the budget-th largest gradient becomes the threshold for this refinement only
        self.grow_grad2d = float(torch.topk(high, budget + 1).values[-1])
        try:
            return super()._grow_gs(params, optimizers, state, step)
        finally:
            self.grow_grad2d = threshold

    def step_post_backward(
        self,
        params: dict[str, torch.nn.Parameter] | torch.nn.ParameterDict,
        optimizers: dict[str, torch.optim.Optimizer],
        state: dict[str, Any],
        step: int,
        info: dict[str, Any],
        packed: bool = False,
    ) -> None:
        super().step_post_backward(params, optimizers, state, step, info, packed=packed)
        if step >= self.refine_stop_iter:
            return
        if step % self.reset_every == 0 and step > 0 and reset_bug_present():
            reset_opa(params=params, optimizers=optimizers, state=state, value=self.prune_opa * 2.0)
