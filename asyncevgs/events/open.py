"""Pick the reader for a file: by content where the format has a signature, else by suffix."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Literal

from asyncevgs.errors import InputError
from asyncevgs.events.base import EventReader

Format = Literal["auto", "raw", "dat", "h5", "txt", "npz", "aedat4"]

# suffix -> format where the content has no signature; also the event files a scene folder holds (asyncevgs.scene)
EVENT_SUFFIXES: dict[str, str] = {
    ".raw": "raw",
    ".dat": "dat",
    ".h5": "h5",
    ".hdf5": "h5",
    ".txt": "txt",
    ".zip": "txt",
    ".npz": "npz",
    ".aedat4": "aedat4",
}


def sniff_format(path: str | Path) -> str:
    """Name the container of ``path`` (one of Format without "auto"); raises InputError if unknown."""
    path = Path(path)
    if not path.exists():
        raise InputError("no such file", path)
    if path.is_dir():
        raise InputError("is a folder, not an event file", path)
    with open(path, "rb") as f:
        head = f.read(64)
    if not head:
        raise InputError("file is empty", path)
    if head.startswith(b"\x89HDF\r\n\x1a\n"):
        return "h5"
    if head.startswith(b"#!AER-DAT4"):
        return "aedat4"
    suffix = EVENT_SUFFIXES.get(path.suffix.lower())
    if head.startswith(b"PK") and zipfile.is_zipfile(path):
        return "npz" if suffix == "npz" else "txt"
    if head.startswith(b"%"):
        return "dat" if suffix == "dat" else "raw"
    if suffix is None:
        raise InputError(f"unknown event file type {path.suffix!r} (known: {', '.join(sorted(EVENT_SUFFIXES))})", path)
    return suffix


def open_events(path: str | Path, width: int | None = None, height: int | None = None, format: Format = "auto") -> EventReader:
    """Open an event file of any supported format. ``width``/``height`` supply the sensor size where
    the file does not state it; where it does, they must agree with it (InputError otherwise). Stages
    that also know a scene.json use ``asyncevgs.events.size.resolve_sensor_size`` first."""
    fmt = sniff_format(path) if format == "auto" else format
    if (width is None) != (height is None):
        raise InputError("give both width and height, or neither", path)
    if fmt == "raw":
        from asyncevgs.events.prophesee import RawReader as cls
    elif fmt == "dat":
        from asyncevgs.events.prophesee import DatReader as cls
    elif fmt == "h5":
        from asyncevgs.events.hdf5 import H5Reader as cls
    elif fmt == "txt":
        from asyncevgs.events.textlike import TextReader as cls
    elif fmt == "npz":
        from asyncevgs.events.textlike import NpzReader as cls
    elif fmt == "aedat4":
        from asyncevgs.events.textlike import Aedat4Reader as cls
    else:
        raise InputError(f"unknown format {fmt!r}", path)
    return cls(path, width, height)
