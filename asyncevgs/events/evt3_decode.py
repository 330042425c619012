"""EVT 3.0 decoder (numba), stateful across batches.

Why our own and not the ``evt3`` package: evt3 0.4.1 counts a 24-bit wrap only when TIME_HIGH steps
from ~4095 to 0, so a stream whose TIME_HIGH jumps across the wrap (a gap with no TIME_HIGH words)
decodes with times going backwards. Here a wrap is any backward TIME_HIGH step of more than half
the period (as Metavision does); small backward TIME_LOW steps are not wraps. The test suite checks
this decoder against ``evt3`` and the published checksums of the real recordings.

Word types (4 MSBs): 0 ADDR_Y, 2 ADDR_X, 3 VECT_BASE_X, 4 VECT_12, 5 VECT_8, 6 TIME_LOW, 7 CONTINUED_4,
8 TIME_HIGH, A EXT_TRIGGER, E OTHERS, F CONTINUED_12. Types 1, 9, B, C, D are reserved.
"""

from __future__ import annotations

import numba
import numpy as np

# state slots
S_TH, S_LOOPS, S_TL, S_Y, S_BASE_X, S_POL, S_SEEN_TH = range(7)
STATE_SIZE = 7
PERIOD_TH = 4096  # TIME_HIGH values per wrap; one TIME_HIGH unit is 4096 us


def new_state() -> np.ndarray:
    s = np.zeros(STATE_SIZE, np.int64)
    s[S_TH] = -1
    return s


@numba.njit(cache=True, nogil=True)
def _grow(a, k, need):
    out = np.empty(max(2 * a.shape[0], k + need), a.dtype)
    out[:k] = a[:k]
    return out


@numba.njit(cache=True, nogil=True)
def decode_evt3_words(words, state):
    """Decode uint16 words; returns (x, y, t, p, trig_t, trig_value, trig_id, bad_index).

    ``bad_index`` is the index of the first reserved-type word, or of a vector word before any
    VECT_BASE_X (decoding stops there), or -1.
    Events before the first TIME_HIGH word get time from TIME_LOW alone, as sensors start that way.
    """
    # one pass: sized for one event per word, grown in the rare case that vectors overflow it
    cap = words.shape[0] + 16
    x = np.empty(cap, np.uint16)
    y = np.empty(cap, np.uint16)
    t = np.empty(cap, np.int64)
    p = np.empty(cap, np.int8)
    tcap = 16
    tt = np.empty(tcap, np.int64)
    tv = np.empty(tcap, np.int8)
    tid = np.empty(tcap, np.int8)
    th = state[0]
    loops = state[1]
    tl = state[2]
    cy = state[3]
    bx = state[4]
    pol = state[5]
    base_t = (0 if th < 0 else th + loops * PERIOD_TH) << 12
    k = 0
    j = 0
    bad = -1
    for i in range(words.shape[0]):
        w = np.int64(words[i])
        typ = w >> 12
        if typ == 0x0:
            cy = w & 0x7FF
        elif typ == 0x2:
            x[k] = w & 0x7FF
            y[k] = cy
            t[k] = base_t | tl
            p[k] = 1 if (w >> 11) & 1 else -1
            k += 1
        elif typ == 0x3:
            bx = w & 0x7FF
            pol = 1 if (w >> 11) & 1 else -1
        elif typ == 0x4 or typ == 0x5:
            if pol == 0:  # no VECT_BASE_X yet: no polarity (nor base x) to give these events
                bad = i
                break
            nb = 12 if typ == 0x4 else 8
            v = w & ((1 << nb) - 1)
            if k + nb > x.shape[0]:
                x = _grow(x, k, nb)
                y = _grow(y, k, nb)
                t = _grow(t, k, nb)
                p = _grow(p, k, nb)
            b = 0
            while v:
                if v & 1:
                    x[k] = bx + b
                    y[k] = cy
                    t[k] = base_t | tl
                    p[k] = pol
                    k += 1
                v >>= 1
                b += 1
            bx += nb
        elif typ == 0x6:
            tl = w & 0xFFF
        elif typ == 0x8:
            nth = w & 0xFFF
            if th >= 0 and nth < th and th - nth > PERIOD_TH // 2:
                loops += 1
            th = nth
            base_t = (th + loops * PERIOD_TH) << 12
        elif typ == 0xA:
            if j >= tt.shape[0]:
                tt = _grow(tt, j, 1)
                tv = _grow(tv, j, 1)
                tid = _grow(tid, j, 1)
            tt[j] = base_t | tl
            tv[j] = w & 1
            tid[j] = (w >> 8) & 0xF
            j += 1
        elif typ == 0x7 or typ == 0xE or typ == 0xF:
            pass
        else:
            bad = i
            break
    state[0] = th
    state[1] = loops
    state[2] = tl
    state[3] = cy
    state[4] = bx
    state[5] = pol
    return x[:k], y[:k], t[:k], p[:k], tt[:j], tv[:j], tid[:j], bad
