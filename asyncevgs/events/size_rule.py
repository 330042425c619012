"""The sensor-size rule of ``asyncevgs.events.size`` on sizes already read (no file is opened here).

Readers (``EventReader._settle_size``) apply it to their header, the size they were given and their
format's default; ``size.resolve_sensor_size`` opens a file and applies it with scene.json too. It lives
apart from ``size.py`` because that one opens files through the readers: readers -> this rule, and
``size`` -> readers and this rule, without a circle. Import it from ``asyncevgs.events.size``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from asyncevgs.errors import InputError

log = logging.getLogger("asyncevgs.events.size")  # the rule's warnings are size.py's

Source = Literal["file", "given", "scene.json", "assumed"]
SOURCES: tuple[Source, ...] = ("file", "given", "scene.json", "assumed")  # precedence, first wins

_SAYS = {
    "file": "the file header says",
    "given": "--width/--height say",
    "scene.json": "scene.json says event_camera",
    "assumed": "the reader's default is",
}
HOW_TO_STATE = "give --width/--height or put event_camera.width/height in scene.json"


class SensorSizeError(InputError):
    """The sensor size is contradictory, malformed or unknown (an InputError like any other)."""


@dataclass(frozen=True)
class SensorSize:
    """A sensor size in pixels and where it came from (one of ``SOURCES``)."""

    width: int
    height: int
    source: Source

    def __iter__(self) -> Iterator[int]:  # ``W, H = size``
        yield self.width
        yield self.height

    def __str__(self) -> str:
        return f"{self.width}x{self.height}"


def _pair(w: Any, h: Any, what: str, path: str | Path | None) -> tuple[int, int] | None:
    """(w, h) as positive ints, or None when neither is given; SensorSizeError otherwise."""
    if w is None and h is None:
        return None
    if w is None or h is None:
        raise SensorSizeError(
            f"{what} gives {'width' if h is None else 'height'} without {'height' if h is None else 'width'}: give both or neither",
            path,
        )
    out = []
    for name, v in (("width", w), ("height", h)):
        if isinstance(v, bool) or not hasattr(v, "__index__"):  # ints, numpy ints; not floats or strings
            raise SensorSizeError(f"{what}: sensor {name} must be a positive integer, got {v!r}", path)
        if int(v) <= 0:
            raise SensorSizeError(f"{what}: sensor {name} must be a positive integer, got {int(v)}", path)
        out.append(int(v))
    return out[0], out[1]


def settle_size(
    path: str | Path | None,
    file: tuple[int, int] | None = None,
    given: tuple[int, int] | None = None,
    scene: tuple[int, int] | None = None,
    assumed: tuple[int, int] | None = None,
    required: bool = True,
    warn: bool = True,
    fmt: str | None = None,
) -> SensorSize | None:
    """The rule of this module on sizes already read: stated sizes must agree, the first stated wins,
    else ``assumed`` (logged when ``warn``), else None, or SensorSizeError when ``required``."""
    stated = []
    for s, wh in (("file", file), ("given", given), ("scene.json", scene)):
        wh = None if wh is None else _pair(*wh, _WHAT[s], path)
        if wh is not None:
            stated.append((s, wh))
    for s, wh in stated[1:]:
        s0, wh0 = stated[0]
        if wh != wh0:
            raise SensorSizeError(
                f"sensor size conflict: {_SAYS[s0]} {wh0[0]}x{wh0[1]} but {_SAYS[s]} {wh[0]}x{wh[1]}; "
                "every source that states the size must agree (correct the wrong one)",
                path,
            )
    if stated:
        s, (w, h) = stated[0]
        return SensorSize(w, h, s)
    if assumed is not None:
        w, h = _pair(*assumed, "reader default", path)
        if warn:
            log.warning("%s: sensor size %dx%d assumed (%s default: the file does not state it); to state it, %s",
                        path, w, h, fmt or "format", HOW_TO_STATE)  # fmt: skip
        return SensorSize(w, h, "assumed")
    if required:
        what = f"the {fmt} file" if fmt else "the file"
        raise SensorSizeError(
            f"sensor size unknown: {what} does not state it and the format has no default; {HOW_TO_STATE}", path
        )
    return None


_WHAT = {"file": "file header", "given": "--width/--height", "scene.json": "scene.json event_camera"}


def scene_json_size(scene_meta: Mapping[str, Any] | None, path: str | Path | None = None) -> tuple[int, int] | None:
    """``event_camera.width/height`` of a scene.json object, or None when it states no size."""
    if not scene_meta:
        return None
    cam = scene_meta.get("event_camera")
    if cam is None:
        return None
    if not isinstance(cam, Mapping):
        raise SensorSizeError(f"scene.json: 'event_camera' must be an object, got {cam!r}", path)
    return _pair(cam.get("width"), cam.get("height"), "scene.json event_camera", path)
