"""One owner for an event camera's sensor size: every stage asks ``resolve_sensor_size``.

The rule: a size may be stated by

1. the event file's own header (``"file"``): raw ``% format ...;width=;height=`` / ``% geometry`` (or a
   ``% plugin_name`` naming the sensor), .dat ``% Width/% Height``, our HDF5's and a DSEC file's
   ``width``/``height`` root attributes, the rpg text ``W H`` line, .npz ``width``/``height``, AEDAT4
   stream info;
2. an explicit ``--width/--height`` option (``"given"``);
3. ``scene.json``'s ``event_camera.width/height`` (``"scene.json"``).

Every source that states a size must agree: a disagreement is an ``InputError``
(:class:`SensorSizeError`) naming both sizes and where each came from. The size is the first stated
one in that order. Only when none states a size does a reader's default apply (``"assumed"``:
DSEC's 640x480, the only format with one); it is logged as a warning that says how to state the size.
When nothing states a size and the format has no default (raw files without geometry, .dat without
``% Width``, rpg text without the ``W H`` line, .npz without ``width``/``height``), the size is
unknown: an error saying to give ``--width/--height`` or put ``event_camera.width/height`` in
scene.json. Half a size (a width without a height) and non-positive sizes are errors everywhere.

Readers apply the same rule to what they see (header, given size, default) and record where their
size came from in ``EventReader.size_source``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from asyncevgs.errors import InputError

if TYPE_CHECKING:
    from asyncevgs.scene import Scene

log = logging.getLogger(__name__)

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
        raise SensorSizeError(f"{what} gives {'width' if h is None else 'height'} without {'height' if h is None else 'width'}: give both or neither", path)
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
        raise SensorSizeError(f"sensor size unknown: {what} does not state it and the format has no default; {HOW_TO_STATE}", path)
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


def resolve_sensor_size(
    event_path: str | Path,
    scene_meta: Mapping[str, Any] | None = None,
    width: int | None = None,
    height: int | None = None,
    *,
    required: bool = True,
) -> SensorSize | None:
    """The sensor size of ``event_path`` by the module's rule: the file's header, the ``width``/``height``
    option, ``scene_meta["event_camera"]`` (a scene.json object) and, when none of them states one,
    the reader's default (reported as assumed). Opens the file to read its header only.

    Raises SensorSizeError (an InputError) on a conflict, a malformed or half size, and, when
    ``required`` (the default), when nothing states a size; ``required=False`` returns None then."""
    from asyncevgs.events.open import open_events

    given = _pair(width, height, "--width/--height", event_path)
    scene = scene_json_size(scene_meta, event_path)
    with open_events(event_path) as r:
        header = (r.width, r.height) if r.size_source == "file" else None
        default = (r.width, r.height) if r.size_source == "assumed" else None
        fmt = r.format
    return settle_size(event_path, header, given, scene, default, required=required, fmt=fmt)


def scene_sensor_size(scene: Scene, width: int | None = None, height: int | None = None, *, required: bool = True) -> SensorSize | None:
    """``resolve_sensor_size`` of a loaded scene folder's event file and scene.json."""
    if scene.events is None:
        raise InputError("scene folder has no events.<ext> file", scene.root)
    return resolve_sensor_size(scene.events, scene.meta, width, height, required=required)
