"""The scene folder contract (SPEC "Contracts"): reading and validating a capture.

::

    scene/
      rgb/            blurred training frames; capture order = sorted file name
      rgb_test/       sharp evaluation frames (optional)
      events.<ext>    the raw event stream, any supported format
      scene.json      sensor sizes, contrast threshold if known, format version, notes
      gt/             synthetic only: cameras.json (every RGB, test and event time), sharp frames

``scene.json`` (format_version 1)::

    {"format_version": 1,
     "rgb_camera":   {"width": W, "height": H, "fps": 15.0,             (optional below)
                      "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],      calibrated intrinsics, pixels
                      "t_s_at": "exposure_mid" | "exposure_start",     what t_s marks (default mid)
                      "frames": [{"file": "rgb/000000.png", "t_s": 41.63, "exposure_s": 0.033}, ...]},
     "event_camera": {"width": W, "height": H, "K": [[...]], "contrast_threshold": C or null, ...},
     "notes": "...", ...}

``rgb_camera.frames[].t_s`` is each training frame's time in the RGB camera's own clock (seconds;
a phone video gives one per frame); the ``rig`` pose backend needs it (or at least ``fps``) to fit
the clock map. ``K`` (each camera's, e.g. from a checkerboard calibration) is held fixed by the
pose backends where given, and estimated where not. ``asyncevgs simulate`` writes all of these.

The event camera's size follows one rule (``asyncevgs.events.size.resolve_sensor_size``): the event
file's header, then an explicit ``--width/--height``, then ``event_camera.width/height``, then the
reader's default (DSEC's 640x480, reported as assumed); every source that states a size must agree.

Extra keys are allowed everywhere. ``cameras.json`` is a list of frames (or ``{"frames": [...]}``)
with ``name``, ``camera`` ("rgb" | "event"), ``width``, ``height``, ``K`` (3x3),
``camera_from_world`` (4x4, OpenCV), optional ``file`` (relative to the scene folder) and, for event
frames, ``t_us`` (event clock). ``check_scene`` reports every problem in one pass.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.events.open import EVENT_SUFFIXES  # the readers' table: one list of event-file suffixes

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
SCENE_FORMAT_VERSION = 1


@dataclass
class Scene:
    """A scene folder, as found on disk (paths absolute)."""

    root: Path
    rgb: list[Path]
    rgb_test: list[Path]
    events: Path | None
    meta: dict[str, Any]
    gt_cameras: list[dict[str, Any]] | None = None

    @property
    def event_size(self) -> tuple[int, int] | None:
        """scene.json's ``event_camera`` size only; the sensor's size is ``scene_sensor_size(scene)``
        (``asyncevgs.events.size``), which checks it against the event file's header."""
        cam = self.meta.get("event_camera") or {}
        return (int(cam["width"]), int(cam["height"])) if "width" in cam and "height" in cam else None

    @property
    def contrast_threshold(self) -> float | None:
        c = (self.meta.get("event_camera") or {}).get("contrast_threshold")
        return None if c is None else float(c)


def list_images(folder: Path) -> list[Path]:
    """Image files of ``folder`` in capture order (sorted by name); [] if it does not exist."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def find_event_file(root: Path) -> list[Path]:
    """The ``events.<ext>`` files at ``root`` whose suffix a reader knows (``EVENT_SUFFIXES``), sorted."""
    return sorted(p for p in root.glob("events.*") if p.is_file() and p.suffix.lower() in EVENT_SUFFIXES)


def load_scene(root: str | Path) -> Scene:
    """Read a scene folder; raises InputError on the first structural problem (see check_scene)."""
    root = Path(root).resolve()
    if not root.is_dir():
        raise InputError("scene folder does not exist", root)
    meta_path = root / "scene.json"
    meta = read_json(meta_path) if meta_path.exists() else {}
    if not isinstance(meta, dict):
        raise InputError("scene.json must hold a JSON object", meta_path)
    rgb = list_images(root / "rgb")
    if not rgb:
        raise InputError("no RGB frames in rgb/", root)
    ev = find_event_file(root)
    if len(ev) > 1:
        raise InputError(f"several event files: {[p.name for p in ev]}", root)
    cams = None
    cam_path = root / "gt" / "cameras.json"
    if cam_path.exists():
        cams = frames_of(read_json(cam_path), cam_path)
    return Scene(root, rgb, list_images(root / "rgb_test"), ev[0] if ev else None, meta, cams)


def read_json(path: Path) -> Any:
    """A JSON file's content; InputError naming the file (and line / column) when unreadable or invalid."""
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read ({e})", path) from None
    except json.JSONDecodeError as e:
        raise InputError(f"invalid JSON at line {e.lineno} column {e.colno}: {e.msg}", path, e.pos) from None


def frames_of(obj: Any, path: Path) -> list[dict[str, Any]]:
    """The frame list of a cameras.json object (a list, or ``{"frames": [...]}``)."""
    if isinstance(obj, dict) and isinstance(obj.get("frames"), list):
        obj = obj["frames"]
    if not isinstance(obj, list):
        raise InputError('cameras.json must be a list of frames or {"frames": [...]}', path)
    return obj


def validate_cameras(frames: list[Any], root: Path, where: str = "cameras.json") -> list[str]:
    """Every schema problem of a cameras.json frame list, as messages (empty when valid)."""
    problems: list[str] = []
    names: set[str] = set()
    root = root.resolve()
    for i, f in enumerate(frames):
        tag = f"{where}[{i}]"
        if not isinstance(f, dict):
            problems.append(f"{tag}: not an object")
            continue
        name = f.get("name")
        if not isinstance(name, str) or not name:
            problems.append(f"{tag}: 'name' missing or not a string")
        else:
            tag = f"{where}[{i}] ({name})"
            if name in names:
                problems.append(f"{tag}: duplicate name")
            names.add(name)
        cam = f.get("camera")
        if cam not in ("rgb", "event"):
            problems.append(f'{tag}: \'camera\' must be "rgb" or "event", got {cam!r}')
        for k in ("width", "height"):
            v = f.get(k)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                problems.append(f"{tag}: '{k}' must be a positive integer, got {v!r}")
        K = _matrix(f.get("K"), 3)
        if K is None:
            problems.append(f"{tag}: 'K' must be a 3x3 matrix of finite numbers")
        elif not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0):
            problems.append(f"{tag}: 'K' is not a pinhole intrinsic matrix (fx, fy > 0, last row 0 0 1)")
        T = _matrix(f.get("camera_from_world"), 4)
        if T is None:
            problems.append(f"{tag}: 'camera_from_world' must be a 4x4 matrix of finite numbers")
        else:
            R = T[:3, :3]
            if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
                problems.append(f"{tag}: 'camera_from_world' last row must be 0 0 0 1")
            elif not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
                problems.append(f"{tag}: 'camera_from_world' rotation is not orthonormal with det +1")
        if cam == "event":
            t = f.get("t_us")
            if not isinstance(t, int) or isinstance(t, bool):
                problems.append(f"{tag}: event-camera frames need an integer 't_us', got {t!r}")
        if "file" in f:
            p = f["file"]
            if not isinstance(p, str) or not p:
                problems.append(f"{tag}: 'file' must be a relative path string")
            elif Path(p).is_absolute():
                problems.append(f"{tag}: 'file' {p!r} is absolute; paths are relative to the scene folder")
            else:
                full = (root / p).resolve()
                if not full.is_relative_to(root):
                    problems.append(f"{tag}: 'file' {p!r} escapes the scene folder")
                elif not full.is_file():
                    problems.append(f"{tag}: 'file' {p!r} does not exist")
    return problems


def _matrix(v: Any, n: int) -> np.ndarray | None:
    try:
        m = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if m.shape != (n, n) or not np.isfinite(m).all():
        return None
    return m


@dataclass
class SceneReport:
    """What ``check_scene`` found: a listing (for people) and every problem (empty = valid)."""

    root: str
    listing: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems


def _image_sizes(files: list[Path], root: Path, problems: list[str]) -> dict[tuple[int, int], int]:
    from PIL import Image

    sizes: dict[tuple[int, int], int] = {}
    for p in files:
        try:
            with Image.open(p) as im:
                im.load()  # decode fully: a truncated PNG opens fine and fails here
                sizes[im.size] = sizes.get(im.size, 0) + 1
        except Exception as e:  # PIL raises many types for bad files
            problems.append(f"{p.relative_to(root)}: unreadable image ({type(e).__name__}: {e})")
    return sizes


def check_scene(root: str | Path, scan_events: bool = True) -> SceneReport:
    """Validate a scene folder, collecting every problem instead of stopping at the first: scene.json's
    schema, the images of rgb/ and rgb_test/, the event file (its size and, with ``scan_events``, a full
    scan) and gt/cameras.json, each part adding its line to the listing and its numbers to the summary."""
    root = Path(root)
    rep = SceneReport(str(root))
    if not root.is_dir():
        rep.problems.append(f"{root}: scene folder does not exist")
        return rep
    root = root.resolve()
    meta = _check_meta(root, rep)
    for sub, required in (("rgb", True), ("rgb_test", False)):
        _check_images(root, sub, required, meta, rep)
    _check_event_file(root, meta, scan_events, rep)
    _check_gt_cameras(root, rep)
    return rep


def _check_meta(root: Path, rep: SceneReport) -> dict[str, Any]:
    """scene.json's part of check_scene: its schema (version, camera sizes, contrast threshold); returns
    its object ({} when missing or unreadable)."""
    P = rep.problems
    meta: dict[str, Any] = {}
    mp = root / "scene.json"
    if not mp.exists():
        P.append("scene.json: missing")
        return meta
    try:
        obj = read_json(mp)
        if isinstance(obj, dict):
            meta = obj
        else:
            P.append("scene.json: must hold a JSON object")
    except InputError as e:
        P.append(str(e))
    if not meta:
        return meta
    v = meta.get("format_version")
    if v != SCENE_FORMAT_VERSION:
        P.append(f"scene.json: format_version is {v!r}, this build reads {SCENE_FORMAT_VERSION}")
    for cam in ("rgb_camera", "event_camera"):
        c = meta.get(cam)
        if not isinstance(c, dict):
            P.append(f"scene.json: '{cam}' missing or not an object")
            continue
        for k in ("width", "height"):
            if not isinstance(c.get(k), int) or c[k] <= 0:
                P.append(f"scene.json: '{cam}.{k}' must be a positive integer, got {c.get(k)!r}")
    ct = (meta.get("event_camera") or {}).get("contrast_threshold") if isinstance(meta.get("event_camera"), dict) else None
    if ct is not None and (not isinstance(ct, (int, float)) or not 0 < ct < 5):
        P.append(f"scene.json: 'event_camera.contrast_threshold' must be a positive number or null, got {ct!r}")
    rep.listing.append(f"scene.json: format_version {v}")
    return meta


def _check_images(root: Path, sub: str, required: bool, meta: dict[str, Any], rep: SceneReport) -> None:
    """One image folder's part of check_scene (``sub``: rgb or rgb_test): every image decodes, one size,
    the size scene.json gives the RGB camera."""
    P = rep.problems
    files = list_images(root / sub)
    if not files:
        if required:
            P.append(f"{sub}/: missing or holds no images")
        return
    sizes = _image_sizes(files, root, P)
    desc = ", ".join(f"{w}x{h} ({n})" for (w, h), n in sizes.items())
    rep.listing.append(f"{sub}/: {len(files)} frames, {desc}")
    rep.summary[sub] = {"frames": len(files), "sizes": [list(s) for s in sizes]}
    if len(sizes) > 1:
        P.append(f"{sub}/: mixed frame sizes {desc}")
    rc = meta.get("rgb_camera") if isinstance(meta.get("rgb_camera"), dict) else None
    if rc and len(sizes) == 1 and (rc.get("width"), rc.get("height")) != next(iter(sizes)):
        w, h = next(iter(sizes))
        P.append(f"{sub}/: frames are {w}x{h} but scene.json says rgb_camera {rc.get('width')}x{rc.get('height')}")


def _check_event_file(root: Path, meta: dict[str, Any], scan_events: bool, rep: SceneReport) -> None:
    """The event file's part of check_scene: exactly one ``events.<ext>`` at the root, then :func:`_check_events`."""
    evs = find_event_file(root)
    if not evs:
        rep.problems.append("events.<ext>: no event file at the scene root")
    elif len(evs) > 1:
        rep.problems.append(f"events.<ext>: several event files {[p.name for p in evs]}; keep one")
    else:
        _check_events(evs[0], meta, root, scan_events, rep)


def _check_gt_cameras(root: Path, rep: SceneReport) -> None:
    """gt/'s part of check_scene: cameras.json's schema (``validate_cameras``) and its frame counts."""
    P = rep.problems
    cp = root / "gt" / "cameras.json"
    if cp.exists():
        try:
            frames = frames_of(read_json(cp), cp)
            P.extend(validate_cameras(frames, root, "gt/cameras.json"))
            n = {c: sum(1 for f in frames if isinstance(f, dict) and f.get("camera") == c) for c in ("rgb", "event")}
            rep.listing.append(f"gt/cameras.json: {len(frames)} frames ({n['rgb']} rgb, {n['event']} event)")
            rep.summary["gt_cameras"] = n
        except InputError as e:
            P.append(str(e).replace(str(root) + "/", ""))
    elif (root / "gt").is_dir():
        P.append("gt/: present but has no cameras.json")


def _check_events(ev: Path, meta: dict[str, Any], root: Path, scan_events: bool, rep: SceneReport) -> None:
    """The event file's part of check_scene: its size by the one rule (``asyncevgs.events.size``; a
    conflict or an unknown size is a problem, an assumed one is listed), then its scan."""
    from asyncevgs.events.size import HOW_TO_STATE, SensorSize, SensorSizeError, resolve_sensor_size
    from asyncevgs.events.stats import event_info

    P, L = rep.problems, rep.listing

    def problem(e: InputError | str) -> None:
        msg = str(e).replace(str(root) + "/", "")
        if msg not in P:
            P.append(msg)

    ec = meta.get("event_camera")
    # a malformed event_camera size is reported with scene.json's other problems, not again here
    valid = isinstance(ec, dict) and all(
        isinstance(ec.get(k), int) and not isinstance(ec.get(k), bool) and ec[k] > 0 for k in ("width", "height")
    )
    scene_meta: dict[str, Any] | None = {"event_camera": ec} if valid else None

    def look(m: dict[str, Any] | None) -> tuple[Any, SensorSize | None]:
        """(EventInfo or None when not scanning, SensorSize or None when unknown)."""
        if scan_events:
            info = event_info(ev, scene_meta=m)
            size = None if info.width is None else SensorSize(info.width, info.height, info.size_source)
            return info, size
        return None, resolve_sensor_size(ev, m, required=False)

    try:
        try:
            info, size = look(scene_meta)
        except SensorSizeError as e:  # a conflict: a problem; the scan goes on at the file's own size
            problem(e)
            info, size = look(None)
        if size is None:
            problem(f"{ev.name}: sensor size unknown: the file does not state it; {HOW_TO_STATE}")
        elif size.source == "assumed":
            L.append(
                f"{ev.name}: sensor size {size} assumed (the format's default); state it as event_camera.width/height in scene.json"
            )
        shown = "unknown size" if size is None else f"{size} ({size.source})"
        if info is not None:
            rep.summary["events"] = info.to_json()
            L.append(
                f"{ev.name}: {info.format}, {shown}, {info.count:,} events, {info.t_min_us}..{info.t_max_us} us, {info.n_triggers} triggers"
            )
            if info.count == 0:
                P.append(f"{ev.name}: holds no events")
        else:
            from asyncevgs.events.open import open_events

            with open_events(ev) as r:
                fmt = r.format
            L.append(f"{ev.name}: {fmt}, {shown} (not scanned)")
    except InputError as e:
        problem(e)
