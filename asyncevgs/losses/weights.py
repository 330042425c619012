"""Stage 2's weighted sum of the five losses.

Terms are passed as callables so that a term whose weight is 0 is never evaluated: its gradient is
then exactly zero (not a 0 x something that could be NaN) and its cost is saved. The ablations
(--no-struct, --no-reg-r, --no-reg-e) set a weight to 0.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from torch import Tensor

from asyncevgs.errors import InputError

PAPER_WEIGHTS = {"blur": 1.0, "struct": 0.2, "evs": 0.002, "reg_r": 0.2, "reg_e": 1.0}  # paper, Sec. 4


def weighted_total(terms: Mapping[str, Callable[[], Tensor]], weights: Mapping[str, float]) -> tuple[Tensor, dict[str, Tensor]]:
    """(sum of weight x term over the terms with a non-zero weight, {name: unweighted value}).

    Every term needs a weight (a missing one is an error, not a silent 0); negative weights are refused."""
    total: Tensor | None = None
    values: dict[str, Tensor] = {}
    for name, fn in terms.items():
        if name not in weights:
            raise InputError(f"loss term {name!r} has no weight (weights: {sorted(weights)})")
        w = float(weights[name])
        if w < 0:
            raise InputError(f"loss weight {name!r} must be >= 0, got {w}")
        if w == 0:
            continue
        v = fn()
        values[name] = v.detach()
        total = w * v if total is None else total + w * v
    if total is None:
        raise InputError("every loss weight is 0: nothing to optimise")
    return total, values
