"""Event writers: our HDF5 layout (``.h5``) and Prophesee EVT 3.0 raw (``.raw``), and conversion of any
readable file to them (``convert_events``, ``asyncevgs events convert``).

Both stream (bounded memory) and write atomically: the file appears under its name only when
``close()`` succeeds.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.events.base import Events, Triggers
from asyncevgs.events.open import open_events
from asyncevgs.events.size import resolve_sensor_size
from asyncevgs.fileio import temp_beside

WriteFormat = Literal["h5", "evt3"]


def _format_for(path: Path, fmt: WriteFormat | None) -> WriteFormat:
    if fmt is not None:
        if fmt not in ("h5", "evt3"):
            raise InputError(f"cannot write format {fmt!r} (writable: h5, evt3)", path)
        return fmt
    ext = path.suffix.lower()
    if ext in (".h5", ".hdf5"):
        return "h5"
    if ext == ".raw":
        return "evt3"
    raise InputError(f"cannot infer the output format from {ext!r}: use .h5 or .raw, or give fmt", path)


class EventWriter:
    """Streaming writer: ``with EventWriter(path, w, h) as w: w.append(events)``.

    Batches must come in time order. Coordinates are checked against the sensor size.
    """

    def __init__(self, path: str | Path, width: int, height: int, fmt: WriteFormat | None = None):
        self.path = Path(path)
        self.fmt = _format_for(self.path, fmt)
        if self.fmt == "evt3" and (width > 2048 or height > 2048):
            raise InputError(f"EVT 3.0 addresses at most 2048x2048 pixels, not {width}x{height}", self.path)
        self.width, self.height = int(width), int(height)
        self._tmp = temp_beside(self.path)
        self.count = 0
        self._last_t: int | None = None
        if self.fmt == "h5":
            from asyncevgs.events.hdf5 import H5Writer

            self._h5 = H5Writer(self._tmp, width, height)
        else:
            from asyncevgs.events.evt3_encode import evt3_header

            self._fh = open(self._tmp, "wb")
            self._fh.write(evt3_header(width, height))
            self._state = np.array([-1, -1, -1], np.int64)
            self._pending = Triggers()  # triggers later than the last event written, held for merging

    def append(self, events: Events, triggers: Triggers | None = None) -> None:
        """Add a batch (sorted by t, continuing after the previous batch)."""
        if len(events):
            if int(events.x.max()) >= self.width or int(events.y.max()) >= self.height:
                raise InputError(f"event coordinates outside the {self.width}x{self.height} sensor", self.path)
            if int(events.t[0]) < 0:
                raise InputError("negative timestamps cannot be written", self.path)
            if self.fmt == "evt3" and int(events.t[-1]) >= (1 << 36):
                raise InputError("EVT 3.0 output needs times below 2^36 us (~19 h): subtract an offset first", self.path)
            d = np.diff(events.t)
            if (self._last_t is not None and int(events.t[0]) < self._last_t) or (len(d) and int(d.min()) < 0):
                raise InputError("events must be written in time order", self.path)
            self._last_t = int(events.t[-1])
        self.count += len(events)
        if self.fmt == "h5":
            self._h5.append(events, triggers)
            return
        tr = Triggers.concatenate([self._pending] + ([triggers] if triggers is not None else []))
        if len(tr) and np.any(np.diff(tr.t) < 0):
            raise InputError("triggers must be written in time order", self.path)
        if self._last_t is not None and len(tr):
            # EVT 3.0 interleaves triggers with events by time: later ones wait for later events
            k = int(np.searchsorted(tr.t, self._last_t, side="right"))
            tr, self._pending = Triggers(tr.t[:k], tr.value[:k], tr.id[:k]), Triggers(tr.t[k:], tr.value[k:], tr.id[k:])
        else:
            self._pending = Triggers()
        self._encode(events, tr)

    def _encode(self, events: Events, tr: Triggers) -> None:
        from asyncevgs.events.evt3_encode import encode_evt3_words

        words = encode_evt3_words(events.x, events.y, events.t, events.p, tr.t, tr.value, tr.id, self._state)
        self._fh.write(words.astype("<u2").tobytes())

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self.fmt == "h5":
            self._h5.close()
        else:
            if len(self._pending):
                self._encode(Events.empty(), self._pending)
            self._fh.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop the partial file (called on errors)."""
        if self.fmt == "h5":
            try:
                self._h5._f and self._h5._f.close()
            except Exception:
                pass
        else:
            self._fh.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> EventWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_events(
    path: str | Path,
    events: Events,
    width: int,
    height: int,
    *,
    fmt: WriteFormat | None = None,
    triggers: Triggers | None = None,
) -> None:
    """Write a whole in-memory stream to ``path`` (format from the suffix unless ``fmt``)."""
    with EventWriter(path, width, height, fmt) as w:
        w.append(events, triggers)


def convert_events(
    src: str | Path,
    dst: str | Path,
    fmt: WriteFormat | None = None,
    width: int | None = None,
    height: int | None = None,
    sort: bool = False,
    progress: bool = False,
) -> int:
    """Copy ``src`` (any readable format) to ``dst`` (our HDF5 or EVT 3.0). Returns the event count.

    ``sort=True`` repairs a stream whose timestamps decrease: it holds the whole stream in memory
    (13 bytes per event) and sorts it stably by time. Without it the copy streams in bounded memory.
    The sensor size (written into ``dst``'s header) is ``resolve_sensor_size(src, None, width, height)``:
    a ``width``/``height`` that contradicts ``src``'s header, or a size nothing states, is an InputError.
    """
    from tqdm import tqdm

    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise InputError("output would overwrite the input", dst)
    size = resolve_sensor_size(src, None, width, height)
    with open_events(src, size.width, size.height) as r:
        n = 0
        with EventWriter(dst, r.width, r.height, fmt) as w:
            if sort:
                r.check_order = False
                ev = r.load()
                order = np.argsort(ev.t, kind="stable")
                ev = ev[order]
                tr = r.triggers()
                w.append(ev, _sorted(tr))
                return len(ev)
            bar = tqdm(unit="ev", unit_scale=True, desc="convert", disable=not progress, leave=False)
            taken = 0
            for ev in r.chunks():
                new = r._triggers[taken:]  # triggers decoded with this batch
                taken = len(r._triggers)
                w.append(ev, _sorted(Triggers.concatenate(new)) if new else None)
                n += len(ev)
                bar.update(len(ev))
            bar.close()
            new = r._triggers[taken:]
            if new:
                w.append(Events.empty(), _sorted(Triggers.concatenate(new)))
    return n


def _sorted(tr: Triggers) -> Triggers:
    o = np.argsort(tr.t, kind="stable")
    return Triggers(tr.t[o], tr.value[o], tr.id[o])
