"""Small or interchange formats: rpg text (plain or zipped), .npz, AEDAT4.

rpg text: first line ``W H`` (sensor size), then one event per line ``t x y p``; ``t`` in seconds when
the first line's time has a decimal point (as in the rpg datasets), else integer microseconds; ``p``
0/1 or -1/+1. Parsed by a numba kernel into exact integer microseconds.
.npz: arrays ``x, y, t, p`` (``t`` in microseconds), optional scalars ``width, height``.
AEDAT4 (iniVation): decoded by the ``aedat`` package; the sensor size comes from the stream info.
"""

from __future__ import annotations

import io
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.events._text import parse_lines
from asyncevgs.events.base import EventReader, Events, Triggers, signed_polarity

TEXT_BLOCK = 8 << 20  # bytes of text parsed per batch
# what a damaged zip archive makes the standard library raise
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError, RuntimeError, ValueError)


class TextReader(EventReader):
    """rpg-style text events, ``.txt`` or a ``.zip`` holding one ``.txt``."""

    format = "txt"

    def __init__(self, path: str | Path, width: int | None = None, height: int | None = None):
        super().__init__(path, width, height)
        self._zipped = zipfile.is_zipfile(self.path)
        try:
            if self._zipped:
                self.format = "txt-zip"
                with zipfile.ZipFile(self.path) as z:
                    names = [n for n in z.namelist() if n.endswith(".txt")]
                if len(names) != 1:
                    raise InputError(f"zip archive must hold exactly one .txt event file, it holds {len(names)}", self.path)
                self._member = names[0]
            with self._open() as f:
                first = f.readline()
        except _ZIP_ERRORS as e:
            raise InputError(f"damaged archive or unreadable text ({type(e).__name__}: {e})", self.path) from None
        if not first.strip():
            raise InputError("file is empty (expected a first line 'W H')", self.path)
        parts = first.split()
        if len(parts) == 2 and all(p.isdigit() for p in parts):
            self._settle_size((int(parts[0]), int(parts[1])))
            self._skip_first = True
        else:
            self._skip_first = False  # no size line: events from the first line on
            self._settle_size(None)

    def _open(self) -> io.BufferedIOBase:
        if self._zipped:
            return zipfile.ZipFile(self.path).open(self._member)
        return open(self.path, "rb")

    def _iter_raw(self, t_start: int | None = None) -> Iterator[tuple[Events, Triggers]]:
        try:
            yield from self._iter_text()
        except _ZIP_ERRORS as e:
            raise InputError(f"damaged archive or unreadable text ({type(e).__name__}: {e})", self.path) from None

    def _iter_text(self) -> Iterator[tuple[Events, Triggers]]:
        seconds: bool | None = None
        offset = 0
        line_no = 1
        with self._open() as f:
            if self._skip_first:
                offset += len(f.readline())
                line_no += 1
            rest = b""
            while True:
                block = f.read(TEXT_BLOCK)
                data = rest + block
                if not data:
                    return
                if block:
                    cut = data.rfind(b"\n") + 1
                    if cut == 0:
                        rest = data
                        continue
                    data, rest = data[:cut], data[cut:]
                else:
                    rest = b""
                if seconds is None:
                    head = data[: data.find(b"\n")] if b"\n" in data else data
                    seconds = b"." in head.split()[0] if head.split() else False
                x, y, t, p, n, bad = parse_lines(np.frombuffer(data, np.uint8), seconds)
                if bad >= 0:
                    raise InputError(f"line {line_no + bad}: expected 't x y p' (4 numbers)", self.path, offset)
                offset += len(data)
                line_no += data.count(b"\n")
                yield Events(x, y, t, p), Triggers()
                if not block:
                    return


class NpzReader(EventReader):
    """``.npz`` with ``x, y, t, p`` (t in microseconds) and optional ``width``, ``height``."""

    format = "npz"

    def __init__(self, path: str | Path, width: int | None = None, height: int | None = None):
        super().__init__(path, width, height)
        try:
            z = np.load(self.path, allow_pickle=False)
        except Exception as e:  # zipfile.BadZipFile, ValueError, OSError, EOFError ...
            raise InputError(f"not a readable .npz file ({type(e).__name__}: {e})", self.path) from None
        with z:
            missing = [k for k in "xytp" if k not in z.files]
            if missing:
                raise InputError(f".npz lacks arrays {missing} (needs x, y, t, p)", self.path)
            try:
                arrs = {k: np.asarray(z[k]).reshape(-1) for k in "xytp"}
                stated = (int(z["width"]), int(z["height"])) if "width" in z.files and "height" in z.files else None
            except Exception as e:
                raise InputError(f"corrupt .npz member ({type(e).__name__}: {e})", self.path) from None
        self._settle_size(stated)
        for k in "xy":
            a = arrs[k]
            if a.size and (a.min() < 0 or a.max() > 65535):
                raise InputError(f"{k} out of uint16 range", self.path)
        p = arrs["p"]
        try:
            self._ev = Events(arrs["x"], arrs["y"], arrs["t"], signed_polarity(p))
        except (ValueError, TypeError) as e:
            raise InputError(f"malformed arrays ({e})", self.path) from None
        self.count = len(self._ev)

    def _iter_raw(self, t_start: int | None = None) -> Iterator[tuple[Events, Triggers]]:
        step = 1 << 20
        for i in range(0, max(len(self._ev), 1), step):
            yield self._ev[i : i + step], Triggers()


class Aedat4Reader(EventReader):
    """iniVation AEDAT4 event streams (first event stream of the file), via the ``aedat`` package."""

    format = "aedat4"

    def __init__(self, path: str | Path, width: int | None = None, height: int | None = None):
        super().__init__(path, width, height)
        import aedat

        try:
            dec = aedat.Decoder(str(self.path))
            streams = dec.id_to_stream()
        except Exception as e:  # the Rust decoder raises plain exceptions for bad files
            raise InputError(f"not a readable AEDAT4 file ({e})", self.path) from None
        ev_streams = [(i, s) for i, s in streams.items() if s.get("type") == "events"]
        if not ev_streams:
            raise InputError("AEDAT4 file has no event stream", self.path)
        self._stream, info = ev_streams[0]
        self._settle_size((int(info["width"]), int(info["height"])))

    def _iter_raw(self, t_start: int | None = None) -> Iterator[tuple[Events, Triggers]]:
        import aedat

        try:
            for pk in aedat.Decoder(str(self.path)):
                if pk.get("stream_id") != self._stream or "events" not in pk:
                    continue
                e = pk["events"]
                yield Events(e["x"], e["y"], e["t"].astype(np.int64), signed_polarity(e["on"])), Triggers()
        except InputError:
            raise
        except Exception as e:
            raise InputError(f"AEDAT4 decoding failed ({e})", self.path) from None
