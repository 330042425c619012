"""EVT 3.0 encoder: our events -> Prophesee raw words, decodable by any EVT 3.0 reader.

Each event is written as (TIME_HIGH if changed) (TIME_LOW if changed) (ADDR_Y if changed) ADDR_X,
without vectorisation: larger than a sensor's own output but simple and exactly invertible.
The 24-bit EVT 3.0 time base wraps every 16.78 s. As a sensor does, we write every TIME_HIGH value
(one word per 4096 us, also through gaps without events), so every decoder, including ones that only
recognise a wrap as a 4095 -> 0 step, recovers absolute microsecond times. Streams must therefore
start reasonably close to 0 (MAX_T_US).
"""

from __future__ import annotations

import numba
import numpy as np

MAX_T_US = 1 << 36  # ~19 h: beyond this the filler TIME_HIGH words alone would be > 30 MB


@numba.njit(cache=True, nogil=True)
def encode_evt3_words(x, y, t, p, trig_t, trig_v, trig_id, state):
    """Encode sorted events (and triggers, merged by time) into uint16 words.

    state: int64[3] = [absolute TIME_HIGH index last written (-1 = none), last TIME_LOW, last y]; updated
    in place so that successive calls continue one stream. Returns the words.
    """
    n = t.shape[0]
    m = trig_t.shape[0]
    out = np.empty(4 * (n + m) + 64, np.uint16)
    k = 0
    cur_th = state[0]
    cur_tl = state[1]
    cur_y = state[2]
    i = 0
    j = 0
    while i < n or j < m:
        take_trig = j < m and (i >= n or trig_t[j] <= t[i])
        tt = trig_t[j] if take_trig else t[i]
        th = tt >> 12
        tl = tt & 0xFFF
        if th != cur_th:
            if cur_th < 0:
                cur_th = 0
                if k + 1 >= out.shape[0]:
                    out = _grow(out, k)
                out[k] = np.uint16(0x8000)
                k += 1
            while th - cur_th > 1:
                cur_th += 1
                if k + 1 >= out.shape[0]:
                    out = _grow(out, k)
                out[k] = np.uint16(0x8000 | (cur_th & 0xFFF))
                k += 1
            cur_th = th
            if k + 1 >= out.shape[0]:
                out = _grow(out, k)
            out[k] = np.uint16(0x8000 | (th & 0xFFF))
            k += 1
            cur_tl = -1
        if k + 4 >= out.shape[0]:
            out = _grow(out, k)
        if tl != cur_tl:
            out[k] = np.uint16(0x6000 | tl)
            k += 1
            cur_tl = tl
        if take_trig:
            out[k] = np.uint16(0xA000 | ((trig_id[j] & 0xF) << 8) | (trig_v[j] & 1))
            k += 1
            j += 1
        else:
            if y[i] != cur_y:
                out[k] = np.uint16(y[i] & 0x7FF)
                k += 1
                cur_y = y[i]
            out[k] = np.uint16(0x2000 | ((1 if p[i] > 0 else 0) << 11) | (x[i] & 0x7FF))
            k += 1
            i += 1
    state[0] = cur_th
    state[1] = cur_tl
    state[2] = cur_y
    return out[:k]


@numba.njit(cache=True, nogil=True)
def _grow(out, k):
    new = np.empty(out.shape[0] * 2 + 64, np.uint16)
    new[:k] = out[:k]
    return new


def evt3_header(width: int, height: int) -> bytes:
    """The text header Metavision writes for EVT 3.0 (format, geometry, and the legacy evt line)."""
    return (
        f"% evt 3.0\n% format EVT3;height={height};width={width}\n% geometry {width}x{height}\n"
        "% integrator_name asyncevgs\n% end\n"
    ).encode()
