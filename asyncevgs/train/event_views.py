"""Event views for Stage 2: the E2V frames of a poses folder, their signed event counts and W maps.

Every event frame of ``cameras.json`` (``camera: "event"``: E2V PNG, ``t_us``, pose, event-camera
K and size) becomes a training view, sorted by ``t_us``. Views are loaded gray ([M, H, W, 1], the
PNG's luma) at the training resolution (downscaled by the same integer rule as the RGB views).

The signed per-pixel counts of each window between consecutive event-view times come from the
scene's raw event file in one streamed pass (:func:`~asyncevgs.train.event_counts.build_event_counts`),
cached on disk as int16 at the sensor's resolution. The cache is keyed by the event file's path,
size, modification time and first / last MiB hash, the sensor size and the times (a mismatch
rebuilds it). At a
training resolution below the sensor's, counts are averaged over each ``f x f`` block: L_evs then
compares the log of the block's rendered intensity with the mean count, which is exact where the
block's log-intensity change is uniform.

The confidence map W of L_struct and the frame's structure map S depend only on the E2V frame:
they are computed once per view.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from asyncevgs.errors import InputError
from asyncevgs.fileio import write_json
from asyncevgs.train.event_counts import EventCounts, build_event_counts
from asyncevgs.train.views import Views, downscale_factor, load_image, scale_K


@dataclass
class EventViews(Views):
    """Event views at one resolution: gray images [M,H,W,1], viewmats [M,4,4], Ks [M,3,3] (as
    :class:`Views`; ``factor`` from the sensor's resolution), and their times [M]."""

    t_us: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # int64, strictly increasing
    sensor: tuple[int, int] = (0, 0)  # (width, height) of the frames in cameras.json
    counts: EventCounts | None = None  # windows [t_us[k], t_us[k+1]) at the sensor's resolution
    weights: Tensor | None = None  # W maps [M,H,W,1] (None until :meth:`compute_weights`)
    structures: Tensor | None = None  # S of the E2V frames [M,H,W,1] (likewise)

    @property
    def num_pairs(self) -> int:
        return max(len(self) - 1, 0)

    def pair_counts(self, k: int) -> Tensor:
        """Signed counts [H, W] (float32) between views k and k+1 at the training resolution."""
        if self.counts is None:
            raise InputError("event views have no event counts attached (attach_counts)")
        c = torch.from_numpy(self.counts.counts(k).astype(np.float32))
        f = self.factor
        if f > 1:
            H, W = self.height, self.width
            c = c[: H * f, : W * f].reshape(H, f, W, f).mean(dim=(1, 3))
        return c

    def compute_weights(self, dilation: int = 0) -> None:
        """W (L_struct's confidence map) and S (structure map) of every view's E2V frame, once."""
        from asyncevgs.losses.structure import StructureConfig, confidence, structure

        cfg = StructureConfig(dilation=dilation)
        self.weights = torch.cat([confidence(self.images[i : i + 1], cfg) for i in range(len(self))])
        self.structures = torch.cat([structure(self.images[i : i + 1], cfg) for i in range(len(self))])


def load_event_views(frames: list[dict[str, Any]], paths: list[Path], max_width: int) -> EventViews:
    """Event views from cameras.json event frames and their PNG paths (sorted by ``t_us``)."""
    if len(frames) < 2:
        raise InputError(
            f"Stage 2 needs at least 2 event views in cameras.json, found {len(frames)} "
            "(write them with 'asyncevgs poses --frames E2V_DIR')"
        )
    missing = [f["name"] for f in frames if not isinstance(f.get("t_us"), int)]
    if missing:
        raise InputError(f"event views without an integer t_us: {', '.join(missing[:3])}")
    order = sorted(range(len(frames)), key=lambda i: frames[i]["t_us"])
    frames, paths = [frames[i] for i in order], [paths[i] for i in order]
    t = np.array([f["t_us"] for f in frames], np.int64)
    if np.any(np.diff(t) <= 0):
        dup = int(t[1:][np.diff(t) <= 0][0])
        raise InputError(f"two event views share t_us {dup}: event-view times must be distinct")
    sizes = {(f["width"], f["height"]) for f in frames}
    if len(sizes) > 1:
        raise InputError(f"event views of several sizes {sorted(sizes)}; one event camera expected")
    w, h = sizes.pop()
    factor = downscale_factor(w, max_width)
    imgs = np.stack([load_image(p, factor, (w, h)).mean(axis=-1, keepdims=True) for p in paths])
    Ks = np.stack([scale_K(f["K"], factor) for f in frames])
    vm = np.stack([np.asarray(f["camera_from_world"], np.float64) for f in frames])
    return EventViews(
        [f["name"] for f in frames],
        torch.from_numpy(imgs),
        torch.from_numpy(vm).float(),
        torch.from_numpy(Ks).float(),
        factor,
        t_us=t,
        sensor=(w, h),
    )


def _file_key(path: Path) -> dict[str, Any]:
    """What identifies an event file's content cheaply: size, modification time and a hash of its first
    and last MiB (a changed file rebuilds the counts; a touched one too, which is only slower)."""
    st = path.stat()
    n = st.st_size
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        h.update(fh.read(1 << 20))
        if n > 1 << 20:
            fh.seek(max(n - (1 << 20), 1 << 20))
            h.update(fh.read())
    return {"file": str(path.resolve()), "bytes": n, "mtime_ns": st.st_mtime_ns, "sha256_ends": h.hexdigest()}


def attach_counts(ev: EventViews, event_path: Path, width: int, height: int, cache_dir: Path) -> None:
    """Attach the counts of every consecutive event-view window, from ``cache_dir`` or built there."""
    if ev.sensor != (width, height):
        raise InputError(
            f"cameras.json's event views are {ev.sensor[0]}x{ev.sensor[1]} but the event sensor is {width}x{height}", event_path
        )
    key = {
        **_file_key(Path(event_path)),
        "width": width,
        "height": height,
        "times_sha256": hashlib.sha256(ev.t_us.tobytes()).hexdigest(),
        "n_times": len(ev.t_us),
    }
    cache = Path(cache_dir) / "event_counts.npy"
    meta = Path(cache_dir) / "event_counts.json"
    if not (cache.is_file() and meta.is_file() and _read(meta) == key):
        build_event_counts(event_path, ev.t_us, width, height, cache)
        write_json(meta, key)
    ev.counts = EventCounts(cache, ev.t_us)


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
