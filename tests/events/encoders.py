"""Independent, deliberately plain encoders used by the tests to make files in the formats that the
package only reads (EVT 2.0, EVT 2.1 both layouts, .dat, rpg text, DSEC HDF5). Written from the format
documents, not from the package's decoders."""

from __future__ import annotations

import numpy as np


def raw_header(fmt: str, width: int | None, height: int | None, extra: str = "") -> bytes:
    lines = ["% date 2026-12-13"]
    if width is not None:
        lines.append(f"% format {fmt};height={height};width={width}")
    lines.append(extra) if extra else None
    lines.append("% end")
    return ("\n".join(l for l in lines if l) + "\n").encode()


def encode_evt2(x, y, t, p, trig=()) -> bytes:
    """One TIME_HIGH word whenever t >> 6 changes, then a CD word per event."""
    words = []
    cur = None
    items = [(int(tt), 0, i) for i, tt in enumerate(t)] + [(int(tt), 1, i) for i, (tt, _, _) in enumerate(trig)]
    items.sort()
    for tt, kind, i in items:
        if tt >> 6 != cur:
            cur = tt >> 6
            words.append((0x8 << 28) | (cur & 0xFFFFFFF))
        if kind == 0:
            typ = 0x1 if p[i] > 0 else 0x0
            words.append((typ << 28) | ((tt & 0x3F) << 22) | (int(x[i]) << 11) | int(y[i]))
        else:
            _, v, ch = trig[i]
            words.append((0xA << 28) | ((tt & 0x3F) << 22) | (ch << 8) | v)
    return np.array(words, "<u4").tobytes()


def encode_evt21(x, y, t, p, legacy: bool = False) -> bytes:
    """Groups events sharing (t, y, polarity, x // 32) into one vector word."""
    words = []
    cur = None
    i, n = 0, len(t)
    while i < n:
        tt = int(t[i])
        if tt >> 6 != cur:
            cur = tt >> 6
            words.append(((0x8 << 28) | (cur & 0xFFFFFFF)) << 32)
        base = int(x[i]) & ~31
        mask = 0
        j = i
        while (
            j < n
            and int(t[j]) == tt
            and y[j] == y[i]
            and p[j] == p[i]
            and (int(x[j]) & ~31) == base
            and not mask >> (int(x[j]) - base) & 1
        ):
            mask |= 1 << (int(x[j]) - base)
            j += 1
        typ = 0x1 if p[i] > 0 else 0x0
        hi = (typ << 28) | ((tt & 0x3F) << 22) | (base << 11) | int(y[i])
        words.append((hi << 32) | mask)
        i = j
    w = np.array(words, np.uint64)
    if legacy:
        w = (w << np.uint64(32)) | (w >> np.uint64(32))
    return w.astype("<u8").tobytes()


def encode_dat(x, y, t, p, width: int, height: int) -> bytes:
    head = f"% Data file containing CD events.\n% Version 2\n% Width {width}\n% Height {height}\n".encode()
    rec = np.zeros(len(t), dtype=[("t", "<u4"), ("d", "<u4")])
    rec["t"] = np.asarray(t, np.int64) & 0xFFFFFFFF
    rec["d"] = np.asarray(x, np.uint32) | (np.asarray(y, np.uint32) << 14) | ((np.asarray(p) > 0).astype(np.uint32) << 28)
    return head + bytes([0, 8]) + rec.tobytes()


def encode_rpg_text(x, y, t, p, width: int, height: int, seconds: bool = True) -> bytes:
    lines = [f"{width} {height}"]
    for xi, yi, ti, pi in zip(x, y, t, p):
        ts = f"{ti / 1e6:.6f}" if seconds else str(int(ti))
        lines.append(f"{ts} {int(xi)} {int(yi)} {1 if pi > 0 else 0}")
    return ("\n".join(lines) + "\n").encode()


def write_dsec(path, x, y, t, p, t_offset: int, size: tuple[int, int] | None = None):
    """A DSEC events.h5 (its documentation's layout): ``events/{x,y,t,p}`` with ``t`` stored as
    ``t - t_offset`` (uint32) and ``p`` 0/1, the scalar ``t_offset``, and ``ms_to_idx`` with
    ``ms_to_idx[k]`` the index of the first event whose *stored* time is >= 1000 k. ``size``: the
    optional ``width``/``height`` root attributes."""
    import h5py

    stored = np.asarray(t, np.int64) - t_offset
    if len(stored) and stored[0] < 0:
        raise ValueError("DSEC stores t - t_offset as uint32: t_offset must not exceed the first time")
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g["x"], g["y"] = np.asarray(x, np.uint16), np.asarray(y, np.uint16)
        g["t"] = stored.astype(np.uint32)
        g["p"] = (np.asarray(p) > 0).astype(np.uint8)
        f["t_offset"] = np.int64(t_offset)
        last_ms = int(stored[-1]) // 1000 if len(stored) else -1
        f["ms_to_idx"] = np.searchsorted(stored, 1000 * np.arange(last_ms + 1), side="left").astype(np.uint64)
        if size is not None:
            f.attrs["width"], f.attrs["height"] = size
    return path


def random_events(n: int, width: int, height: int, seed: int = 0, t0: int = 1000, rate_us: float = 3.0):
    """Sorted random events with many equal timestamps (as real sensors produce)."""
    rng = np.random.default_rng(seed)
    t = t0 + np.cumsum(rng.poisson(rate_us, n)).astype(np.int64)
    x = rng.integers(0, width, n).astype(np.uint16)
    y = rng.integers(0, height, n).astype(np.uint16)
    p = np.where(rng.random(n) < 0.5, 1, -1).astype(np.int8)
    return x, y, t, p
