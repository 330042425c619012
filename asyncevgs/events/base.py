"""Event containers and the one reader interface every format implements.

Events follow CONVENTIONS.md: ``x, y`` uint16, ``t`` int64 microseconds (event clock), ``p`` int8 in
{-1, +1}, sorted by ``t``. Windows are half-open ``[t0, t1)``.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from asyncevgs.errors import InputError


def signed_polarity(p: np.ndarray) -> np.ndarray:
    """Any polarity encoding (0/1, bool, -1/+1) -> int8 {-1, +1}; positive means ON."""
    return (np.asarray(p) > 0).view(np.int8) * np.int8(2) - np.int8(1)


@dataclass
class Events:
    """A batch of CD events, struct-of-arrays. All arrays have shape [N]."""

    x: np.ndarray  # uint16 column
    y: np.ndarray  # uint16 row
    t: np.ndarray  # int64 microseconds, non-decreasing
    p: np.ndarray  # int8, +1 ON / -1 OFF

    def __post_init__(self) -> None:
        self.x = np.asarray(self.x, dtype=np.uint16)
        self.y = np.asarray(self.y, dtype=np.uint16)
        self.t = np.asarray(self.t, dtype=np.int64)
        self.p = np.asarray(self.p, dtype=np.int8)
        n = len(self.t)
        if not (len(self.x) == len(self.y) == len(self.p) == n):
            raise InputError(f"event arrays differ in length: x {len(self.x)}, y {len(self.y)}, t {n}, p {len(self.p)}")

    def __len__(self) -> int:
        return len(self.t)

    def __getitem__(self, idx: slice | np.ndarray) -> Events:
        return Events(self.x[idx], self.y[idx], self.t[idx], self.p[idx])

    @staticmethod
    def empty() -> Events:
        return Events(np.zeros(0, np.uint16), np.zeros(0, np.uint16), np.zeros(0, np.int64), np.zeros(0, np.int8))

    @staticmethod
    def concatenate(parts: list[Events]) -> Events:
        if not parts:
            return Events.empty()
        return Events(
            np.concatenate([e.x for e in parts]),
            np.concatenate([e.y for e in parts]),
            np.concatenate([e.t for e in parts]),
            np.concatenate([e.p for e in parts]),
        )

    @staticmethod
    def joined(parts: list[Events]) -> Events:
        """:meth:`concatenate`, but a single part is returned as it is, so that slices of the result stay
        views of it (the window cutters: copying the rest of a 1 M-event chunk for every window moved
        ~26 GB, 2.4 s, over the large E2V bench scene). For readers only: nothing is copied."""
        return parts[0] if len(parts) == 1 else Events.concatenate(parts)

    def window(self, t0: int, t1: int) -> Events:
        """Events with ``t0 <= t < t1`` (needs sorted ``t``)."""
        i0, i1 = np.searchsorted(self.t, [t0, t1], side="left")
        return self[int(i0) : int(i1)]


@dataclass
class Triggers:
    """External trigger edges, shape [M] each: ``t`` int64 us, ``value`` int8 (edge 1 rising / 0 falling), ``id`` int8 channel."""

    t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    value: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.int64)
        self.value = np.asarray(self.value, dtype=np.int8)
        self.id = np.asarray(self.id, dtype=np.int8)

    def __len__(self) -> int:
        return len(self.t)

    @staticmethod
    def concatenate(parts: list[Triggers]) -> Triggers:
        if not parts:
            return Triggers()
        return Triggers(
            np.concatenate([p.t for p in parts]), np.concatenate([p.value for p in parts]), np.concatenate([p.id for p in parts])
        )


class EventReader(abc.ABC):
    """One interface over every event file format.

    Subclasses implement ``_iter_raw`` (decoded batches in file order, any size), set ``format`` and,
    where the format knows it without a full scan, ``count``, and call ``_settle_size`` with the size
    their header states (and their format's default, if it has one). Everything else (chunking by
    count or time, time slices, validation of order and coordinates) is shared.

    The sensor size follows ``asyncevgs.events.size``: a size given to the constructor must agree
    with the header's (else InputError); ``width``/``height`` are the header's, else the given one,
    else the format's default, else None, and ``size_source`` says which ("file", "given",
    "assumed" or None). Stages resolve sizes with ``resolve_sensor_size``, which adds scene.json.
    """

    format: str = "unknown"

    def __init__(self, path: str | Path, width: int | None = None, height: int | None = None):
        self.path = Path(path)
        self.width: int | None = width
        self.height: int | None = height
        # "file" | "given" | "assumed" | None (unknown), set by _settle_size
        self.size_source: str | None = None if width is None and height is None else "given"
        self.count: int | None = None  # total CD events, when known without a scan
        self.check_order = True  # False only for tools that repair order (convert --sort)
        self._triggers: list[Triggers] = []
        self._scanned = False  # a full pass completed, so _triggers is complete

    # --- to implement -------------------------------------------------------------------------
    @abc.abstractmethod
    def _iter_raw(self, t_start: int | None = None) -> Iterator[tuple[Events, Triggers]]:
        """Yield (events, triggers) batches in file order. ``t_start`` is a hint: a reader with an
        index may skip batches that end before it (the caller still filters)."""

    # --- shared -------------------------------------------------------------------------------
    def _settle_size(self, stated: tuple[int, int] | None, default: tuple[int, int] | None = None) -> None:
        """Apply the size rule (``asyncevgs.events.size``, its part in ``size_rule``) to the header's size ``stated``, the size
        given to the constructor and the format's ``default``. Raises InputError on a conflict."""
        from asyncevgs.events.size_rule import settle_size

        given = None if self.width is None and self.height is None else (self.width, self.height)
        s = settle_size(self.path, stated, given, None, default, required=False, warn=False, fmt=self.format)
        self.width, self.height = (None, None) if s is None else (s.width, s.height)
        self.size_source = None if s is None else s.source

    def _checked(self, t_start: int | None = None) -> Iterator[Events]:
        """Batches with order and bounds validated; triggers collected on the side."""
        last_t = None
        seen = 0
        self._triggers = []
        self._scanned = False
        for ev, tr in self._iter_raw(t_start):
            if len(tr):
                self._triggers.append(tr)
            if len(ev) == 0:
                continue
            self._validate(ev, seen, last_t)
            last_t = int(ev.t[-1])
            seen += len(ev)
            yield ev
        self._scanned = t_start is None

    def _validate(self, ev: Events, seen: int, last_t: int | None) -> None:
        from asyncevgs.events._check import BAD_ORDER, BAD_X, OK, first_violation

        kind, i = first_violation(
            ev.x,
            ev.y,
            ev.t,
            self.width or 0,
            self.height or 0,
            -(1 << 62) if last_t is None else last_t,
            self.check_order,
        )
        if kind == OK:
            return
        if kind == BAD_ORDER:
            prev = last_t if i == 0 else int(ev.t[i - 1])
            raise InputError(
                f"timestamps decrease at event {seen + i} ({prev} us -> {int(ev.t[i])} us); "
                "'asyncevgs events convert --sort' writes a sorted copy",
                self.path,
            )
        axis, val = ("x", int(ev.x[i])) if kind == BAD_X else ("y", int(ev.y[i]))
        raise InputError(f"event {seen + i} has {axis}={val} outside the {self.width}x{self.height} sensor", self.path)

    def chunks(
        self, n: int | None = None, dt_us: int | None = None, t0: int | None = None, t1: int | None = None
    ) -> Iterator[Events]:
        """Iterate events in batches of exactly ``n`` events (last one shorter) or in consecutive
        windows of ``dt_us`` microseconds aligned at ``t0`` (default: first event), optionally limited to
        ``[t0, t1)``. With neither ``n`` nor ``dt_us``, batches are the decoder's natural size."""
        if n is not None and dt_us is not None:
            raise InputError("chunks(): give n or dt_us, not both")
        if n is not None and n <= 0 or dt_us is not None and dt_us <= 0:
            raise InputError("chunks(): n and dt_us must be positive")
        src = self._bounded(t0, t1)
        if n is not None:
            yield from rechunk_by_count(src, n)
        elif dt_us is not None:
            yield from rechunk_by_time(src, dt_us, t0, t1)
        else:
            yield from src

    def _bounded(self, t0: int | None, t1: int | None) -> Iterator[Events]:
        for ev in self._checked(t0):
            if t0 is not None and int(ev.t[-1]) < t0:
                continue
            lo = 0 if t0 is None or int(ev.t[0]) >= t0 else int(np.searchsorted(ev.t, t0))
            if t1 is not None and int(ev.t[-1]) >= t1:
                hi = int(np.searchsorted(ev.t, t1))
                if hi > lo:
                    yield ev[lo:hi]
                return  # sorted stream: nothing later can fall inside the window
            yield ev[lo:] if lo else ev

    def time_slice(self, t0: int, t1: int) -> Events:
        """All events with ``t0 <= t < t1``; stops decoding after ``t1`` (sorted streams)."""
        return Events.concatenate(list(self.chunks(t0=t0, t1=t1)))

    def load(self) -> Events:
        """The whole file in memory (for small files)."""
        return Events.concatenate(list(self._checked()))

    def triggers(self) -> Triggers:
        """External triggers seen during the last full pass (runs one if needed)."""
        if not self._scanned:
            for _ in self._checked():
                pass
        return Triggers.concatenate(self._triggers)

    def __enter__(self) -> EventReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release file handles (formats that keep one open override this)."""


def rechunk_by_count(src: Iterator[Events], n: int) -> Iterator[Events]:
    """Sorted batches of any size -> batches of exactly ``n`` events (the last one shorter)."""
    buf: list[Events] = []
    have = 0
    for ev in src:
        if len(ev) == 0:
            continue
        buf.append(ev)
        have += len(ev)
        while have >= n:
            cat = Events.joined(buf)
            yield cat[:n]
            rest = cat[n:]
            buf, have = ([rest] if len(rest) else []), len(rest)
    if have:
        yield Events.concatenate(buf)


def rechunk_by_time(src: Iterator[Events], dt_us: int, t0: int | None = None, t1: int | None = None) -> Iterator[Events]:
    """Sorted batches -> consecutive windows [start + k dt, start + (k+1) dt), start = ``t0`` or the first
    event; empty windows are yielded as empty batches. Without ``t1`` the last, partial window is
    yielded only if it holds events; with ``t1`` windows run up to ``t1``."""
    buf: list[Events] = []
    start = t0
    for ev in src:
        if len(ev) == 0:
            continue
        if start is None:
            start = int(ev.t[0])
        buf.append(ev)
        while int(ev.t[-1]) >= start + dt_us:
            cat = Events.joined(buf)
            k = int(np.searchsorted(cat.t, start + dt_us))
            yield cat[:k]
            buf = [cat[k:]]
            start += dt_us
    if start is not None:
        cat = Events.concatenate(buf)
        if t1 is not None:
            while start < t1:
                k = int(np.searchsorted(cat.t, min(start + dt_us, t1)))
                yield cat[:k]
                cat = cat[k:]
                start += dt_us
        elif len(cat):
            yield cat
