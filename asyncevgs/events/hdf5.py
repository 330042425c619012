"""HDF5 event files: DSEC's layout (read) and our own layout (read and write).

Our layout (``attrs["asyncevgs_format"] == "events"``, version 1)::

    /events/x  uint16 [N]      /events/y  uint16 [N]
    /events/t  int64  [N]  absolute microseconds in the event clock
    /events/p  int8   [N]  +1 / -1
    /events/ms_to_idx uint64 [M]  index of the first event with t >= t_origin_us + 1000 k
    (x, y, t, p are Blosc/LZ4-compressed, chunks of 2^20 events)
    /triggers/{t int64, value int8, id int8}   (optional)
    root attrs: asyncevgs_format="events", version=1, width, height, t_origin_us

DSEC (``events/{x,y,t,p}`` with ``t`` relative to the scalar ``t_offset``, ``p`` 0/1, ``ms_to_idx``
at the root): DSEC's own files do not store the sensor size; root attributes ``width``/``height``,
where present, state it (source "file"). Without them DSEC's 640x480 is the format's default, used
only when neither ``--width/--height`` nor scene.json states a size (source "assumed"; see
``asyncevgs.events.size``). Compressed DSEC files use Blosc, which ``hdf5plugin`` registers on import.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.events.base import EventReader, Events, Triggers, signed_polarity

CHUNK = 1 << 20  # events per read batch and per HDF5 chunk
# what h5py raises for damaged files, depending on where the damage is
_H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError)
DSEC_SIZE = (640, 480)


def _h5():
    import h5py
    import hdf5plugin  # noqa: F401  (registers Blosc & co. for DSEC files)

    return h5py


class H5Reader(EventReader):
    """Reader for our HDF5 layout and DSEC's; time slices use ``ms_to_idx`` to seek."""

    def __init__(self, path: str | Path, width: int | None = None, height: int | None = None):
        super().__init__(path, width, height)
        h5py = _h5()
        try:
            self._f = h5py.File(self.path, "r")
        except _H5_ERRORS as e:
            raise InputError(f"not a readable HDF5 file ({e})", self.path) from None
        try:
            self._read_layout()
        except InputError:
            self.close()
            raise
        except _H5_ERRORS as e:
            self.close()
            raise InputError(f"damaged HDF5 file ({type(e).__name__}: {e})", self.path) from None

    def _read_layout(self) -> None:
        f = self._f
        if "events" not in f or not all(k in f["events"] for k in "xytp"):
            raise InputError("HDF5 file has no events/x, events/y, events/t, events/p datasets", self.path)
        ev = f["events"]
        n = {k: ev[k].shape[0] for k in "xytp"}
        if len(set(n.values())) != 1:
            raise InputError(f"events datasets differ in length: {n}", self.path)
        self.count = n["t"]
        if f.attrs.get("asyncevgs_format") == "events":
            self.format = "h5"
            self._t_offset = 0
            self._ms = ev["ms_to_idx"] if "ms_to_idx" in ev else None
            self._t_origin = int(f.attrs.get("t_origin_us", 0))
            self._settle_size(self._root_size())
        else:
            self.format = "dsec-h5"
            self._t_offset = int(f["t_offset"][()]) if "t_offset" in f else 0
            self._ms = f["ms_to_idx"] if "ms_to_idx" in f else None
            self._t_origin = self._t_offset
            self._settle_size(self._root_size(), DSEC_SIZE)

    def _root_size(self) -> tuple[int, int] | None:
        """The ``width``/``height`` root attributes (None when both are absent; half a size is an error)."""
        a = self._f.attrs
        w, h = a.get("width"), a.get("height")
        if w is None and h is None:
            return None
        if w is None or h is None:
            raise InputError("HDF5 root attributes give only one of width / height", self.path)
        try:
            return int(np.asarray(w).reshape(())), int(np.asarray(h).reshape(()))
        except (TypeError, ValueError):
            raise InputError(f"HDF5 root attributes width / height are not integers ({w!r}, {h!r})", self.path) from None

    def close(self) -> None:
        f = getattr(self, "_f", None)
        if f is not None:
            f.close()
            self._f = None

    def _start_index(self, t_start: int | None) -> int:
        if t_start is None or self._ms is None or len(self._ms) == 0:
            return 0
        k = (t_start - self._t_origin) // 1000
        if k <= 0:
            return 0
        k = min(int(k), len(self._ms) - 1)
        i = int(self._ms[k])
        # the index only speeds the seek up: where it points past an event at or after t_start (a
        # damaged index or t_origin_us / t_offset), decode from the start instead of losing events
        if not 0 <= i <= self.count or i > 0 and int(self._f["events"]["t"][i - 1]) + self._t_offset >= t_start:
            return 0
        return i

    def _iter_raw(self, t_start: int | None = None) -> Iterator[tuple[Events, Triggers]]:
        if self._f is None:
            raise InputError("reader is closed", self.path)
        ev = self._f["events"]
        dsec = self.format == "dsec-h5"
        try:
            start = self._start_index(t_start)
            for i in range(start, self.count, CHUNK):
                j = min(i + CHUNK, self.count)
                t = ev["t"][i:j].astype(np.int64) + self._t_offset
                p = ev["p"][i:j]
                p = signed_polarity(p) if dsec or p.dtype != np.int8 else p
                yield Events(ev["x"][i:j], ev["y"][i:j], t, p), Triggers()
            if "triggers" in self._f and start == 0:
                tr = self._f["triggers"]
                yield Events.empty(), Triggers(tr["t"][:], tr["value"][:], tr["id"][:])
        except _H5_ERRORS as e:  # truncated or corrupt chunk
            raise InputError(f"HDF5 read failed ({type(e).__name__}: {e})", self.path) from None


class H5Writer:
    """Streaming writer of our HDF5 layout; use as a context manager, ``append`` sorted batches.

    Batches are buffered and written in whole chunks of ``CHUNK`` events (x, y, t, p of one chunk
    after another; the last, shorter chunk on ``close``), so the file's bytes depend only on the
    events, not on how they were split into batches.
    """

    def __init__(self, path: str | Path, width: int, height: int, t_origin_us: int | None = None):
        h5py = _h5()
        self.path = Path(path)
        self.width, self.height = int(width), int(height)
        self._f = h5py.File(self.path, "w")
        self._f.attrs.update(asyncevgs_format="events", version=1, width=self.width, height=self.height)
        g = self._f.create_group("events")
        import hdf5plugin

        # Blosc/LZ4 with byte shuffle: ~4-10x smaller for sorted times and clustered coordinates,
        # decoded at GB/s; any HDF5 reader with hdf5plugin (or the Blosc filter) reads it
        comp = hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE)
        self._ds = {
            k: g.create_dataset(k, shape=(0,), maxshape=(None,), dtype=dt, chunks=(CHUNK,), **comp)
            for k, dt in (("x", "u2"), ("y", "u2"), ("t", "i8"), ("p", "i1"))
        }
        self._n = 0  # events appended
        self._buf: list[Events] = []  # appended but not yet written (fewer than CHUNK after each append)
        self._written = 0
        self._origin = t_origin_us
        self._ms: list[np.ndarray] = []
        self._ms_next = 0  # next millisecond index to fill
        self._last_t: int | None = None
        self._triggers: list[Triggers] = []

    def append(self, ev: Events, triggers: Triggers | None = None) -> None:
        if triggers is not None and len(triggers):
            self._triggers.append(triggers)
        if len(ev) == 0:
            return
        if self._origin is None:
            self._origin = int(ev.t[0]) // 1000 * 1000
        if self._last_t is not None and int(ev.t[0]) < self._last_t or len(ev) > 1 and int(np.diff(ev.t).min()) < 0:
            raise InputError("events must be appended in time order", self.path)
        n0, n1 = self._n, self._n + len(ev)
        self._buf.append(Events(*(getattr(ev, k).copy() for k in "xytp")))  # the caller may reuse its arrays
        # ms_to_idx[k] = first index with t >= origin + 1000 k, for every k up to this batch's last ms
        last_ms = (int(ev.t[-1]) - self._origin) // 1000
        if last_ms >= self._ms_next:
            ks = np.arange(self._ms_next, last_ms + 1, dtype=np.int64)
            self._ms.append(n0 + np.searchsorted(ev.t, self._origin + 1000 * ks, side="left").astype(np.uint64))
            self._ms_next = last_ms + 1
        self._n = n1
        self._last_t = int(ev.t[-1])
        if self._n - self._written >= CHUNK:
            self._flush(final=False)

    def _flush(self, final: bool) -> None:
        """Write the buffered events in whole chunks (and, when ``final``, the shorter rest)."""
        ev = Events.concatenate(self._buf)
        end = len(ev) if final else len(ev) // CHUNK * CHUNK
        for i in range(0, end, CHUNK):
            part, n0 = ev[i : min(i + CHUNK, end)], self._written
            for k in "xytp":
                self._ds[k].resize((n0 + len(part),))
                self._ds[k][n0:] = getattr(part, k)
            self._written += len(part)
        self._buf = [ev[end:]] if end < len(ev) else []

    def close(self) -> None:
        if self._f is None:
            return
        self._flush(final=True)
        ms = np.concatenate(self._ms + [np.array([self._n], np.uint64)]) if self._n else np.zeros(0, np.uint64)
        self._f["events"].create_dataset("ms_to_idx", data=ms.astype(np.uint64))
        self._f.attrs["t_origin_us"] = int(self._origin or 0)
        if self._triggers:
            tr = Triggers.concatenate(self._triggers)
            order = np.argsort(tr.t, kind="stable")
            g = self._f.create_group("triggers")
            g["t"], g["value"], g["id"] = tr.t[order], tr.value[order], tr.id[order]
        self._f.close()
        self._f = None
