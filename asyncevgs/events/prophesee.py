"""Prophesee raw files (EVT 3.0, EVT 2.0, EVT 2.1 incl. the legacy half-swapped layout) and .dat.

A raw file is a text header of ``%`` lines (ending at ``% end`` or at the first line that does not
start with ``%``) followed by little-endian binary words. The encoding is taken from the header:
``% format EVT3;height=720;width=1280`` (Metavision >= 2.x) or, in older files, ``% evt 3.0`` with the
sensor size implied by ``% plugin_name`` / ``% integrator_name`` (gen3 -> 640x480, gen4 / gen41 /
imx636 -> 1280x720); either counts as the file's own size (``asyncevgs.events.size``: a given size
or scene.json must agree with it), and a header with neither leaves the size unknown. All encodings
and .dat are decoded by numba kernels here (EVT 3.0 too: see ``evt3_decode`` for why not the ``evt3``
package).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.events.base import EventReader, Events, Triggers

# bytes read per batch: bounds memory whatever the file size
BATCH_BYTES = 8 << 20

_PLUGIN_SIZES = [  # (substring of plugin / integrator / system name, width, height); first match wins
    ("imx636", 1280, 720),
    ("gen41", 1280, 720),
    ("gen4", 1280, 720),
    ("genx320", 320, 320),
    ("gen31", 640, 480),
    ("gen3", 640, 480),
]


@dataclass
class RawHeader:
    """What a Prophesee raw header says. ``encoding`` is one of EVT3, EVT2, EVT21, EVT21-legacy."""

    encoding: str
    width: int | None
    height: int | None
    data_offset: int  # byte where the binary words start
    fields: dict[str, str] = field(default_factory=dict)


def read_raw_header(path: str | Path, max_bytes: int = 1 << 20) -> RawHeader:
    """Parse the ``%`` header of a raw file. Raises InputError for a missing or unknown encoding."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(max_bytes)
    if not head:
        raise InputError("file is empty", path)
    fields: dict[str, str] = {}
    pos = 0
    while pos < len(head) and head[pos : pos + 1] == b"%":
        nl = head.find(b"\n", pos)
        if nl < 0:
            raise InputError("header line is not terminated (truncated header?)", path, pos)
        line = head[pos + 1 : nl].decode("latin-1").strip()
        pos = nl + 1
        if line == "end":
            break
        key, _, value = line.partition(" ")
        fields[key.strip().lower()] = value.strip()
    if not fields:
        raise InputError("no '%' header: not a Prophesee raw file (or a headerless dump; give the format explicitly)", path)

    fmt = fields.get("format", "")
    name, *opts = [s.strip() for s in fmt.split(";")] if fmt else [""]
    params = dict(o.split("=", 1) for o in opts if "=" in o)
    if not name:
        evt = fields.get("evt", "")
        name = {"3.0": "EVT3", "2.0": "EVT2", "2.1": "EVT21"}.get(evt, "")
        if not name:
            raise InputError(f"header names no event encoding ('% format' / '% evt' missing or unknown: {evt!r})", path)
    name = name.upper()
    if name not in ("EVT3", "EVT2", "EVT21"):
        raise InputError(f"unsupported event encoding {name!r} (supported: EVT3, EVT2, EVT21)", path)
    if name == "EVT21" and (params.get("endianness") or fields.get("endianness", "")).lower() == "legacy":
        name = "EVT21-legacy"

    width = _int_or_none(params.get("width"))
    height = _int_or_none(params.get("height"))
    geo = fields.get("geometry")
    if geo:
        m = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", geo)
        if not m:
            raise InputError(f"malformed '% geometry {geo}'", path)
        gw, gh = int(m.group(1)), int(m.group(2))
        if width is not None and (width, height) != (gw, gh):
            raise InputError(f"header disagrees with itself: format says {width}x{height}, geometry {gw}x{gh}", path)
        width, height = gw, gh
    if width is None:
        hint = " ".join(fields.get(k, "") for k in ("plugin_name", "integrator_name", "system_id", "sensor_generation")).lower()
        for key, w, h in _PLUGIN_SIZES:
            if key in hint.replace(".", ""):
                width, height = w, h
                break
    return RawHeader(name, width, height, pos, fields)


def _int_or_none(s: str | None) -> int | None:
    try:
        return int(s) if s is not None else None
    except ValueError:
        return None


class RawReader(EventReader):
    """Reader for Prophesee ``.raw`` files; the encoding comes from the header."""

    def __init__(self, path: str | Path, width: int | None = None, height: int | None = None):
        super().__init__(path, width, height)
        self.header = read_raw_header(self.path)
        self.format = {"EVT3": "evt3", "EVT2": "evt2", "EVT21": "evt21", "EVT21-legacy": "evt21-legacy"}[self.header.encoding]
        self._settle_size(None if self.header.width is None else (self.header.width, self.header.height))
        self.file_size = os.path.getsize(self.path)
        word = {"EVT3": 2, "EVT2": 4}.get(self.header.encoding, 8)
        self._word = word
        payload = self.file_size - self.header.data_offset
        if payload % word:
            # a torn last word: we say where, then decode what is whole
            self._tail = self.header.data_offset + payload - payload % word
        else:
            self._tail = None

    def _truncation_error(self) -> InputError:
        return InputError(
            f"file is truncated: it ends inside a {self._word}-byte {self.header.encoding} word", self.path, self._tail
        )

    def _iter_raw(self, t_start: int | None = None) -> Iterator[tuple[Events, Triggers]]:
        if self._tail is not None:
            raise self._truncation_error()
        enc = self.header.encoding
        offset = self.header.data_offset
        if enc == "EVT3":
            from asyncevgs.events.evt3_decode import decode_evt3_words, new_state

            state = new_state()
        else:
            state = np.zeros(2, np.int64)  # [time_high (us), wraps]
        with open(self.path, "rb") as f:
            f.seek(offset)
            while True:
                buf = f.read(BATCH_BYTES)
                if not buf:
                    return
                if enc == "EVT3":
                    words = np.frombuffer(buf, dtype="<u2")
                    out = decode_evt3_words(words, state)
                    shift = 12
                elif enc == "EVT2":
                    words = np.frombuffer(buf, dtype="<u4")
                    out = _decode_evt2_family(words, state, False)
                    shift = 28
                else:
                    words = np.frombuffer(buf, dtype="<u8")
                    if enc == "EVT21-legacy":  # IMX636 sent each 64-bit word as two 32-bit halves, high half first
                        words = (words << np.uint64(32)) | (words >> np.uint64(32))
                    out = _decode_evt2_family(words, state, True)
                    shift = 60
                x, y, t, p, tt, tv, tid, bad = out
                if bad >= 0:
                    typ = int(words[bad]) >> shift
                    what = "vector word before any VECT_BASE_X" if enc == "EVT3" and typ in (4, 5) else "word of reserved type"
                    raise InputError(f"corrupt {enc} data: {what} 0x{typ:x}", self.path, offset + bad * self._word)
                offset += len(buf)
                yield Events(x, y, t, p), Triggers(tt, tv, tid)


# index of the set bit of a power of two below 2^32, via a de Bruijn sequence
_DEBRUIJN = np.array(
    [0, 1, 28, 2, 29, 14, 24, 3, 30, 22, 20, 15, 25, 17, 4, 8, 31, 27, 13, 23, 21, 19, 16, 7, 26, 12, 18, 6, 11, 5, 10, 9],
    np.int64,
)


@numba.njit(cache=True, nogil=True, inline="always")
def _popcount32(v):
    v = v - ((v >> 1) & 0x55555555)
    v = (v & 0x33333333) + ((v >> 2) & 0x33333333)
    return (((v + (v >> 4)) & 0x0F0F0F0F) * 0x01010101 & 0xFFFFFFFF) >> 24


@numba.njit(cache=True, nogil=True)
def _decode_evt2_family(words, state, wide):
    """EVT 2.0 (``wide=False``: uint32 words, one event each) and EVT 2.1 (``wide=True``: uint64
    words whose high half has the EVT 2.0 layout with x aligned to 32 and whose low half is a valid
    mask of 32 pixels). Both share the 4-bit type, the 6-bit time LSBs and 28-bit TIME_HIGH."""
    n = words.shape[0]
    if wide:
        cap = 0
        for i in range(n):  # exact output size: popcount of the valid masks of CD words
            w = np.int64(words[i])
            typ = (w >> 60) & 0xF
            if typ == 0 or typ == 1:
                cap += _popcount32(w & 0xFFFFFFFF)
    else:
        cap = n
    x = np.empty(cap, np.uint16)
    y = np.empty(cap, np.uint16)
    t = np.empty(cap, np.int64)
    p = np.empty(cap, np.int8)
    tt = np.empty(n, np.int64)
    tv = np.empty(n, np.int8)
    tid = np.empty(n, np.int8)
    th = state[0]
    k = 0
    m = 0
    bad = -1
    for i in range(n):
        w = np.int64(words[i])
        if wide:
            hi = (w >> 32) & 0xFFFFFFFF
            v = w & 0xFFFFFFFF
        else:
            hi = w
            v = 1
        typ = hi >> 28
        if typ == 0 or typ == 1:
            ts = th | ((hi >> 22) & 0x3F)
            bx = (hi >> 11) & 0x7FF
            yy = hi & 0x7FF
            pol = 1 if typ == 1 else -1
            while v:
                low = v & -v
                x[k] = bx + _DEBRUIJN[((low * 0x077CB531) >> 27) & 31]
                y[k] = yy
                t[k] = ts
                p[k] = pol
                k += 1
                v ^= low
        elif typ == 0x8:
            nth = (hi & 0xFFFFFFF) << 6
            if nth + (1 << 33) < (th & ((1 << 34) - 1)):  # 34-bit time base wrapped (~4.8 h)
                state[1] += 1
            th = nth + (state[1] << 34)
        elif typ == 0xA:
            tt[m] = th | ((hi >> 22) & 0x3F)
            tv[m] = hi & 1
            tid[m] = (hi >> 8) & 0x1F
            m += 1
        elif typ == 0xE or typ == 0xF or (typ == 0xD and not wide):  # others, continued, IMU (EVT 2.0)
            pass
        else:
            bad = i
            break
    state[0] = th
    return x[:k], y[:k], t[:k], p[:k], tt[:m], tv[:m], tid[:m], bad


# ------------------------------------------------------------------------------------------------
# Prophesee .dat (CD events, 8 bytes each: uint32 t_us, uint32 packed x | y << 14 | p << 28)


class DatReader(EventReader):
    """Reader for Prophesee ``.dat`` CD files (``% Width`` / ``% Height`` header, then type and size bytes)."""

    format = "dat"

    def __init__(self, path: str | Path, width: int | None = None, height: int | None = None):
        super().__init__(path, width, height)
        with open(self.path, "rb") as f:
            head = f.read(1 << 16)
        if not head:
            raise InputError("file is empty", self.path)
        fields: dict[str, str] = {}
        pos = 0
        while head[pos : pos + 1] == b"%":
            nl = head.find(b"\n", pos)
            if nl < 0:
                raise InputError("header line is not terminated", self.path, pos)
            key, _, val = head[pos + 1 : nl].decode("latin-1").strip().partition(" ")
            fields[key.lower()] = val.strip()
            pos = nl + 1
        if len(head) < pos + 2:
            raise InputError("file ends before the event type/size bytes", self.path, pos)
        ev_type, ev_size = head[pos], head[pos + 1]
        if ev_size != 8:
            raise InputError(f"unsupported .dat event size {ev_size} (only 8-byte CD events)", self.path, pos + 1)
        if ev_type not in (0, 12):  # 0 = TD (CD), 12 = CD in newer writers
            raise InputError(f"unsupported .dat event type {ev_type} (only CD events)", self.path, pos)
        self._start = pos + 2
        size = os.path.getsize(self.path) - self._start
        if size % 8:
            raise InputError("file is truncated: it ends inside an 8-byte event", self.path, self._start + size - size % 8)
        self.count = size // 8
        w, h = _int_or_none(fields.get("width")), _int_or_none(fields.get("height"))
        self._settle_size(None if w is None and h is None else (w, h))
        self._fields = fields

    def _iter_raw(self, t_start: int | None = None) -> Iterator[tuple[Events, Triggers]]:
        per = BATCH_BYTES // 8
        state = np.zeros(2, np.int64)  # [last 32-bit time, wraps]
        with open(self.path, "rb") as f:
            f.seek(self._start)
            while True:
                raw = np.fromfile(f, dtype="<u4", count=2 * per)
                if len(raw) == 0:
                    return
                yield Events(*_decode_dat(raw, state)), Triggers()


@numba.njit(cache=True, nogil=True)
def _decode_dat(raw, state):
    n = raw.shape[0] // 2
    x = np.empty(n, np.uint16)
    y = np.empty(n, np.uint16)
    t = np.empty(n, np.int64)
    p = np.empty(n, np.int8)
    last = state[0]
    wraps = state[1]
    for i in range(n):
        tt = np.int64(raw[2 * i])
        d = np.int64(raw[2 * i + 1])
        if tt + (1 << 31) < last:  # 32-bit microseconds wrap after 71 minutes
            wraps += 1
        last = tt
        t[i] = tt + (wraps << 32)
        x[i] = d & 0x3FFF
        y[i] = (d >> 14) & 0x3FFF
        p[i] = 1 if (d >> 28) & 1 else -1
    state[0] = last
    state[1] = wraps
    return x, y, t, p
