"""One fused pass over a decoded batch: sensor bounds and time order (numba, no temporaries)."""

from __future__ import annotations

import numba

OK, BAD_X, BAD_Y, BAD_ORDER = 0, 1, 2, 3


@numba.njit(cache=True, nogil=True)
def first_violation(x, y, t, width, height, last_t, check_order):
    """(kind, index) of the first event outside [0, width) x [0, height) or earlier than its
    predecessor (``last_t``: the previous batch's last time, or a very negative number).
    width/height <= 0 skip the bound checks."""
    prev = last_t
    for i in range(t.shape[0]):
        if width > 0 and x[i] >= width:
            return BAD_X, i
        if height > 0 and y[i] >= height:
            return BAD_Y, i
        if check_order and t[i] < prev:
            return BAD_ORDER, i
        prev = t[i]
    return OK, -1
