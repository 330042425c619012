"""A numba parser for ``t x y p`` text lines (rpg format): exact integer microseconds, no floats.

``t`` is either seconds with a decimal point (digits beyond the 6th are rounded half up) or
integer microseconds; ``x``, ``y`` non-negative integers; ``p`` 0/1 or -1/+1. Blank lines are skipped.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def parse_lines(buf, seconds):
    """buf: uint8 [B] ending at a line end (or the file end). Returns (x, y, t, p, n, bad_line)
    where bad_line is the 0-based line of the first malformed line, or -1."""
    nb = buf.shape[0]
    cap = nb // 8 + 1
    x = np.empty(cap, np.uint16)
    y = np.empty(cap, np.uint16)
    t = np.empty(cap, np.int64)
    p = np.empty(cap, np.int8)
    i = 0
    n = 0
    line = 0
    while i < nb:
        # skip blank space at the line start; an empty line is fine
        while i < nb and (buf[i] == 32 or buf[i] == 9 or buf[i] == 13):
            i += 1
        if i >= nb:
            break
        if buf[i] == 10:
            i += 1
            line += 1
            continue
        vals = np.zeros(4, np.int64)
        ok = True
        for f in range(4):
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
            if f == 0 and seconds:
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
                break
            if i == start:
                ok = False
                break
            vals[f] = -v if neg else v
        # rest of the line must be blank
        while i < nb and (buf[i] == 32 or buf[i] == 9 or buf[i] == 13):
            i += 1
        if not ok or (i < nb and buf[i] != 10) or vals[1] < 0 or vals[2] < 0 or vals[1] > 65535 or vals[2] > 65535:
            return x[:n], y[:n], t[:n], p[:n], n, line
        if n >= cap:
            cap *= 2
            x2 = np.empty(cap, np.uint16)
            y2 = np.empty(cap, np.uint16)
            t2 = np.empty(cap, np.int64)
            p2 = np.empty(cap, np.int8)
            x2[:n] = x[:n]
            y2[:n] = y[:n]
            t2[:n] = t[:n]
            p2[:n] = p[:n]
            x, y, t, p = x2, y2, t2, p2
        x[n] = vals[1]
        y[n] = vals[2]
        t[n] = vals[0]
        p[n] = 1 if vals[3] > 0 else -1
        n += 1
        i += 1
        line += 1
    return x[:n], y[:n], t[:n], p[:n], n, -1
