"""The elementwise steps of int8 FireNet (``int8.Int8FireNet``) as numba kernels, each with its
pure-torch reference (``*_reference``, what the tests compare against).

Every tensor here is float32 or uint8 and channels-last, seen as the [B H W, C] rows it stores
(:func:`rows`). Each kernel is one parallel pass over the pixels that reads a step's float32 outputs
and writes the u8 codes the next convolution takes, so that the float32 sigmoids, the blend and the
quantisation of a step do not each walk the 15 MB tensors of a 320x180 batch of 4 again:

- :func:`quant_cat`: the codes of ``cat([a, b * r], 1)`` (a convolution's input);
- :func:`gates`: after the GRU's stacked update / reset convolution, the update gate ``sigmoid(z)``,
  and the codes of ``cat([x, prev * sigmoid(r)])`` (the out gate's input) written over those of
  ``cat([x, prev])``;
- :func:`blend`: the GRU's new state ``prev + z (tanh(o) - prev)`` and its codes;
- :func:`residual_out`: a residual block's ``relu(c + s)``, and the codes of ``cat([that, next
  state])`` for the next GRU.

A code is ``q(x) = clamp(round_half_up(x inv_c) + 128, 0, 255)`` with ``inv_c`` one over channel c's
scale (:data:`ZP` the zero point). The sigmoid and tanh are ``fastexp``'s polynomials (absolute error
~1e-6, against quantisation steps of 1 / 127 of the range).
"""

from __future__ import annotations

import numba as nb
import numpy as np
import torch

from asyncevgs.fastexp import sigmoid32, tanh32

ZP = 128  # the zero point of every quantised input (u8): q = round(x / s) + 128
_JIT = dict(cache=True, error_model="numpy", fastmath=True)
_CL = torch.channels_last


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


@nb.njit(parallel=True, **_JIT)
def _gates(zr, q, prev, inv, z):  # pragma: no cover - compiled
    """zr [P, 2C] the update and reset pre-activations, q [P, C1 + C] the codes of cat(x, prev), prev
    [P, C], inv [C1 + C]: z [P, C] = sigmoid(zr[:, :C]), and q[:, C1:] becomes q(prev sigmoid(zr[:, C:]))
    in place (q is then the codes of cat(x, prev * reset)). One loop over the channels: a second one
    that copied x's codes halved the speed."""
    P, C = prev.shape
    C1 = q.shape[1] - C
    for p in nb.prange(P):
        for c in range(C):
            z[p, c] = sigmoid32(zr[p, c])
            q[p, C1 + c] = _q(prev[p, c] * sigmoid32(zr[p, C + c]) * inv[C1 + c])


@nb.njit(parallel=True, **_JIT)
def _blend(o, z, prev, inv, h, qh):  # pragma: no cover - compiled
    """o [P, C] the out gate's pre-activation, z / prev [P, C]: h [P, C] = prev + z (tanh(o) - prev) and
    qh [P, C] = q(h inv)."""
    P, C = prev.shape
    for p in nb.prange(P):
        for c in range(C):
            v = prev[p, c] + z[p, c] * (tanh32(o[p, c]) - prev[p, c])
            h[p, c] = v
            qh[p, c] = _q(v * inv[c])


@nb.njit(parallel=True, **_JIT)
def _residual_out(c2, s, x, nxt, inv, q):  # pragma: no cover - compiled
    """c2 / s [P, C]: v = relu(c2 + s), written to x [P, C] (x None: not written); with q (None: not
    written) q [P, C + C2] = q(v inv[:C]) then q(nxt inv[C:]) for nxt [P, C2]."""
    P, C = s.shape
    for p in nb.prange(P):
        if q is not None:
            for c in range(nxt.shape[1]):
                q[p, C + c] = _q(nxt[p, c] * inv[C + c])
        for c in range(C):
            v = max(c2[p, c] + s[p, c], np.float32(0.0))
            if x is not None:
                x[p, c] = v
            if q is not None:
                q[p, c] = _q(v * inv[c])


def rows(t: torch.Tensor) -> np.ndarray:
    """A channels-last float32 / uint8 tensor [B, C, H, W] as the [B H W, C] array it stores (a view;
    other layouts are copied to channels-last first)."""
    if not t.is_contiguous(memory_format=_CL):
        t = t.contiguous(memory_format=_CL)
    return t.permute(0, 2, 3, 1).reshape(-1, t.shape[1]).numpy()


def _empty(like: torch.Tensor, channels: int, dtype: torch.dtype) -> torch.Tensor:
    B, _, H, W = like.shape
    return torch.empty(B, channels, H, W, dtype=dtype, memory_format=_CL)


def _f32(inv: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(inv, dtype=np.float32)


def quant_cat(a: torch.Tensor, b: torch.Tensor | None, inv: np.ndarray, r: torch.Tensor | None = None) -> torch.Tensor:
    """Quantised ``cat([a, b * r], 1)``: [B, C1 + C2, H, W] uint8, channels-last. a [B, C1, H, W], b / r
    [B, C2, H, W] float32 (b None: ``a`` alone; r None: ``b`` as it is); ``inv`` [C1 + C2]: 1 / scale."""
    out = _empty(a, a.shape[1] + (0 if b is None else b.shape[1]), torch.uint8)
    ra = rows(a)  # once: a layout other than channels-last is copied here
    bb = rows(b) if b is not None else np.zeros((ra.shape[0], 0), np.float32)
    _quant_cat(ra, bb, None if r is None else rows(r), _f32(inv), rows(out))
    return out


def gates(zr: torch.Tensor, q: torch.Tensor, prev: torch.Tensor, inv: np.ndarray) -> torch.Tensor:
    """The GRU's gates from its stacked update / reset convolution ``zr`` [B, 2C, H, W] over ``q`` =
    ``quant_cat(x, prev, inv)``: returns the update gate ``sigmoid(zr[:, :C])`` [B, C, H, W] float32, and
    turns ``q`` in place into the out gate's input, ``quant_cat(x, prev, inv, sigmoid(zr[:, C:]))``."""
    z = _empty(prev, prev.shape[1], torch.float32)
    if not q.is_contiguous(memory_format=_CL):
        raise ValueError("gates: q must be channels-last (it is written in place)")
    _gates(rows(zr), rows(q), rows(prev), _f32(inv), rows(z))
    return z


def blend(o: torch.Tensor, z: torch.Tensor, prev: torch.Tensor, inv: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """The GRU's new state ``prev + z (tanh(o) - prev)`` [B, C, H, W] float32 and its codes at ``inv`` [C]."""
    h, qh = _empty(prev, prev.shape[1], torch.float32), _empty(prev, prev.shape[1], torch.uint8)
    _blend(rows(o), rows(z), rows(prev), _f32(inv), rows(h), rows(qh))
    return h, qh


def residual_out(
    c2: torch.Tensor, s: torch.Tensor, nxt: torch.Tensor | None = None, inv: np.ndarray | None = None, keep: bool = True
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """A residual block's output ``relu(c2 + s)`` [B, C, H, W] float32 (None unless ``keep``) and, with
    ``nxt`` [B, C2, H, W], the codes of ``cat([relu(c2 + s), nxt])`` at ``inv`` [C + C2] (else None)."""
    x = _empty(s, s.shape[1], torch.float32) if keep else None
    q = None if nxt is None else _empty(s, s.shape[1] + nxt.shape[1], torch.uint8)
    if x is None and q is None:
        raise ValueError("residual_out: nothing to write (keep=False and no next state)")
    if q is not None and inv is None:
        raise ValueError("residual_out: the next state's codes need inv")
    xr, nr = (None if x is None else rows(x)), (None if nxt is None else rows(nxt))
    _residual_out(rows(c2), rows(s), xr, nr, None if q is None else _f32(inv), None if q is None else rows(q))
    return x, q


# ---- the pure-torch references -------------------------------------------------------------------


def quant_cat_reference(a: torch.Tensor, b: torch.Tensor | None, inv: np.ndarray, r: torch.Tensor | None = None) -> torch.Tensor:
    """Pure-torch :func:`quant_cat` (the test's reference): round half up, then clamp to [0, 255]."""
    x = a if b is None else torch.cat([a, b if r is None else b * r], 1)
    v = x * torch.as_tensor(inv, dtype=torch.float32)[None, :, None, None] + (ZP + 0.5)
    return v.clamp(0, 255).floor().to(torch.uint8)


def gates_reference(zr, q, prev, inv):
    """Pure-torch :func:`gates`: the update gate and the new codes (``q`` itself is left alone)."""
    C, C1 = prev.shape[1], q.shape[1] - prev.shape[1]
    reset = torch.sigmoid(zr[:, C:])
    return torch.sigmoid(zr[:, :C]), torch.cat([q[:, :C1], quant_cat_reference(prev * reset, None, inv[C1:])], 1)


def blend_reference(o, z, prev, inv):
    """Pure-torch :func:`blend`."""
    h = prev + z * (torch.tanh(o) - prev)
    return h, quant_cat_reference(h, None, inv)


def residual_out_reference(c2, s, nxt=None, inv=None):
    """Pure-torch :func:`residual_out` (both outputs)."""
    x = (c2 + s).relu()
    return x, None if nxt is None else quant_cat_reference(x, nxt, inv)
