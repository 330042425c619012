"""A numba parser for ``t x y p`` text lines (rpg format): exact integer microseconds, no floats.

``t`` is either seconds with a decimal point (digits beyond the 6th are rounded half up) or
integer microseconds; ``x``, ``y`` non-negative integers; ``p`` 0/1 or -1/+1. Blank lines are skipped.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def _field(buf, i, nb, seconds):
    """Parse one number from buf[i:]; returns (value, next index, ok)."""
    while i < nb and (buf[i] == 32 or buf[i] == 9):
        i += 1
    neg = False
    if i < nb and (buf[i] == 45 or buf[i] == 43):
        neg = buf[i] == 45
        i += 1
    start = i
    v = 0
    while i < nb and 48 <= buf[i] <= 57:
        v = v * 10 + (buf[i] - 48)
        i += 1
    ok = i > start
    if seconds:
        frac = 0
        digits = 0
        if i < nb and buf[i] == 46:
            i += 1
            while i < nb and 48 <= buf[i] <= 57:
                if digits < 6:
                    frac = frac * 10 + (buf[i] - 48)
                elif digits == 6 and buf[i] >= 53:
                    frac += 1
                digits += 1
                i += 1
        while digits < 6:
            frac *= 10
            digits += 1
        v = v * 1000000 + frac
    elif i < nb and buf[i] == 46:  # a decimal point where an integer belongs
        ok = False
    return (-v if neg else v), i, ok


@numba.njit(cache=True, nogil=True)
def parse_lines(buf, seconds):
    """buf: uint8 [B] ending at a line end (or the file end). Returns (x, y, t, p, n, bad_line)
    where bad_line is the 0-based line of the first malformed line, or -1."""
    nb = buf.shape[0]
    cap = nb // 8 + 1  # a line has at least 8 bytes ("t x y p\n" with one-digit fields)
    x = np.empty(cap, np.uint16)
    y = np.empty(cap, np.uint16)
    t = np.empty(cap, np.int64)
    p = np.empty(cap, np.int8)
    i = 0
    n = 0
    line = 0
    while i < nb:
        while i < nb and (buf[i] == 32 or buf[i] == 9 or buf[i] == 13):
            i += 1
        if i >= nb:
            break
        if buf[i] == 10:  # blank line
            i += 1
            line += 1
            continue
        tv, i, ok0 = _field(buf, i, nb, seconds)
        xv, i, ok1 = _field(buf, i, nb, False)
        yv, i, ok2 = _field(buf, i, nb, False)
        pv, i, ok3 = _field(buf, i, nb, False)
        while i < nb and (buf[i] == 32 or buf[i] == 9 or buf[i] == 13):
            i += 1
        if (
            not (ok0 and ok1 and ok2 and ok3)
            or (i < nb and buf[i] != 10)
            or xv < 0
            or yv < 0
            or xv > 65535
            or yv > 65535
            or n >= cap
        ):
            return x[:n], y[:n], t[:n], p[:n], n, line
        x[n] = xv
        y[n] = yv
        t[n] = tv
        p[n] = 1 if pv > 0 else -1
        n += 1
        i += 1
        line += 1
    return x[:n], y[:n], t[:n], p[:n], n, -1
