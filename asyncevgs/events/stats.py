"""Streaming summaries of event files (bounded memory, any size); conversion is ``writers.convert_events``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from asyncevgs.events.open import open_events
from asyncevgs.events.size import resolve_sensor_size


@dataclass
class EventInfo:
    """Summary of one event file. Sums are over CD events, exact Python ints. ``size_source`` says
    where ``width``/``height`` came from ("file", "given", "scene.json", "assumed"; None: unknown)."""

    path: str
    format: str
    width: int | None
    height: int | None
    count: int
    t_min_us: int | None
    t_max_us: int | None
    sum_t_us: int
    sum_x: int
    sum_y: int
    n_on: int
    n_triggers: int
    duration_s: float
    rate_mev_s: float  # million events per second of recording
    on_fraction: float
    size_source: str | None = None

    def to_json(self) -> dict:
        return asdict(self)


def event_info(
    path: str | Path,
    width: int | None = None,
    height: int | None = None,
    progress: bool = False,
    scene_meta: Mapping[str, Any] | None = None,
) -> EventInfo:
    """Scan ``path`` once and summarise it (validates order and coordinates on the way).

    The sensor size is ``resolve_sensor_size(path, scene_meta, width, height)``: a conflict is an
    InputError; a file whose size nothing states is summarised with an unknown size (bounds unchecked)."""
    count = sum_t = sum_x = sum_y = n_on = 0
    t_min = t_max = None
    size = resolve_sensor_size(path, scene_meta, width, height, required=False)
    with open_events(path, *(size or (None, None))) as r:
        bar = tqdm(total=_size(path), unit="B", unit_scale=True, desc="scan", disable=not progress, leave=False)
        for ev in r.chunks():
            count += len(ev)
            sum_t += int(ev.t.sum())
            sum_x += int(ev.x.sum(dtype=np.int64))
            sum_y += int(ev.y.sum(dtype=np.int64))
            n_on += int(np.count_nonzero(ev.p > 0))
            t_min = int(ev.t[0]) if t_min is None else t_min
            t_max = int(ev.t[-1])
            bar.n = min(bar.total or 0, int(count * (bar.total or 0) / max(r.count or count, 1))) if r.count else bar.n
            bar.update(0)
        bar.close()
        n_tr = len(r.triggers())
        fmt, w, h = r.format, r.width, r.height
    dur = (t_max - t_min) / 1e6 if count else 0.0
    return EventInfo(
        str(path),
        fmt,
        w,
        h,
        count,
        t_min,
        t_max,
        sum_t,
        sum_x,
        sum_y,
        n_on,
        n_tr,
        dur,
        count / dur / 1e6 if dur > 0 else 0.0,
        n_on / count if count else 0.0,
        None if size is None else size.source,
    )


def _size(path: str | Path) -> int:
    return Path(path).stat().st_size
