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

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from asyncevgs.errors import InputError
from asyncevgs.events.size_rule import (  # noqa: F401  (the rule on sizes already read; public here)
    HOW_TO_STATE,
    SOURCES,
    SensorSize,
    SensorSizeError,
    Source,
    _pair,
    scene_json_size,
    settle_size,
)

if TYPE_CHECKING:
    from asyncevgs.scene import Scene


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


def scene_sensor_size(
    scene: Scene, width: int | None = None, height: int | None = None, *, required: bool = True
) -> SensorSize | None:
    """``resolve_sensor_size`` of a loaded scene folder's event file and scene.json."""
    if scene.events is None:
        raise InputError("scene folder has no events.<ext> file", scene.root)
    return resolve_sensor_size(scene.events, scene.meta, width, height, required=required)
