"""Vectorisable float32 ``exp`` for numba kernels: the rasterizer's Gaussian falloff
(``render.kernels_cpu.exp_neg``) and int8 FireNet's gates (``e2v.int8_ops``).

numba here has no SVML, so ``math.exp`` in a loop is a scalar call that stops LLVM's vectoriser.
These are polynomials and squarings only, with no table lookups or bit casts, so the loops that
call them vectorise. Every function is inlined into its caller (``inline="always"``), where the
caller's fastmath flags apply.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(inline="always")
def exp_half(y):  # pragma: no cover - compiled
    """``exp(y)`` for float32 ``y`` in [-0.5, 0]: a degree-5 near-minimax polynomial (relative error
    1e-8 there)."""
    p = np.float32(0.006473124317816126)
    p = p * y + np.float32(0.040642448749591734)
    p = p * y + np.float32(0.16639898291505012)
    p = p * y + np.float32(0.4999677882169052)
    p = p * y + np.float32(0.9999985558489021)
    return p * y + np.float32(0.9999999892354032)


@nb.njit(inline="always")
def exp_neg16(x):  # pragma: no cover - compiled
    """``exp(-x)`` for float32 ``x >= 0`` as ``exp_half(-x / 32) ** 32``; inputs beyond 16 give
    ``exp(-16)`` ~ 1.1e-7. Relative error ~3e-6 (the squarings multiply the polynomial's by 32)."""
    p = exp_half(-min(x, np.float32(16.0)) * np.float32(0.03125))
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    return p * p


@nb.njit(inline="always")
def sigmoid32(v):  # pragma: no cover - compiled
    """The logistic ``1 / (1 + exp(-v))`` of a float32, from ``e = exp(-|v|)``: ``1 / (1 + e)`` for
    ``v >= 0``, ``e / (1 + e)`` below (absolute error < 1e-6; saturates at ``|v| > 16``)."""
    e = exp_neg16(abs(v))
    s = np.float32(1.0) / (np.float32(1.0) + e)
    return s if v >= np.float32(0.0) else e * s


@nb.njit(inline="always")
def tanh32(v):  # pragma: no cover - compiled
    """``tanh`` of a float32 as ``sign(v) (1 - e) / (1 + e)``, ``e = exp(-2 |v|)`` (absolute error
    ~1e-6; +-(1 - 2.4e-7) beyond ``|v| = 8``)."""
    e = exp_neg16(np.float32(2.0) * abs(v))
    t = (np.float32(1.0) - e) / (np.float32(1.0) + e)
    return t if v >= np.float32(0.0) else -t
