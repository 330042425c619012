"""``asyncevgs events info|convert``."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Union

import tyro

from asyncevgs.errors import InputError


@dataclass
class Info:
    """Summarise event files: format, sensor size, count, time range, rate, ON fraction, triggers.

    Streams the file (bounded memory) and validates it on the way: a decreasing timestamp or a
    coordinate outside the sensor is reported with its position.
    """

    paths: tyro.conf.Positional[tuple[Path, ...]]
    """Event files (.raw EVT 2.0/2.1/3.0, .dat, .h5, .txt/.zip, .npz, .aedat4)."""
    json: bool = False
    """Print one JSON object per file (a list when several files are given)."""
    width: int | None = None
    """Sensor width, for files whose header does not say (e.g. old raw files, rpg text without a size line);
    it must agree with the header's where the header states one."""
    height: int | None = None
    """Sensor height (with --width)."""

    def run(self) -> int:
        from asyncevgs.events.stats import event_info

        if not self.paths:
            raise InputError("no input file given")
        infos = [event_info(p, self.width, self.height, progress=not self.json and sys.stderr.isatty()) for p in self.paths]
        if self.json:
            objs = [i.to_json() for i in infos]
            print(json.dumps(objs[0] if len(objs) == 1 else objs, indent=2))
            return 0
        for i in infos:
            size = f"{i.width}x{i.height} ({i.size_source})" if i.width else "unknown (give --width/--height)"
            span = f"{i.t_min_us} .. {i.t_max_us} us ({i.duration_s:.3f} s)" if i.count else "-"
            print(
                f"{i.path}\n  format      {i.format}\n  sensor      {size}\n  events      {i.count:,}\n"
                f"  time        {span}\n  rate        {i.rate_mev_s:.3f} Mev/s\n"
                f"  ON fraction {i.on_fraction:.3f}\n  triggers    {i.n_triggers:,}"
            )
        return 0


@dataclass
class Convert:
    """Convert an event file to our HDF5 layout (.h5, with a millisecond index) or EVT 3.0 (.raw).

    Streams with bounded memory. The output appears only when complete (temp file + rename).
    """

    src: tyro.conf.Positional[Path]
    """Input event file (any readable format)."""
    dst: tyro.conf.Positional[Path]
    """Output file; format from its suffix (.h5 / .raw) unless --format."""
    format: Literal["h5", "evt3"] | None = None
    """Output format (default: from the suffix of DST)."""
    sort: bool = False
    """Sort by time (repairs files with decreasing timestamps; holds the stream in memory)."""
    overwrite: bool = False
    """Replace DST if it exists."""
    width: int | None = None
    """Sensor width, where the input does not say (must agree with the input's header where it does)."""
    height: int | None = None
    """Sensor height, where the input does not say."""

    def run(self) -> int:
        from asyncevgs.events.writers import convert_events

        if self.dst.exists() and not self.overwrite:
            raise InputError("output exists (use --overwrite to replace it)", self.dst)
        n = convert_events(self.src, self.dst, self.format, self.width, self.height, self.sort, progress=sys.stderr.isatty())
        print(f"wrote {n:,} events to {self.dst}")
        return 0


COMMAND = Union[Annotated[Info, tyro.conf.subcommand("info")], Annotated[Convert, tyro.conf.subcommand("convert")]]
