"""Point clouds for initialising Gaussians, and their PLY files.

A ``PointCloud`` is world points (CONVENTIONS: the cameras' world frame) with an 8-bit display
colour and a confidence in [0, 1] (how much the point should be trusted; see ``points.py``).

On disk it is a binary little-endian PLY with one ``vertex`` element holding ``x y z`` (float32, as
viewers expect), ``red green blue`` (uchar) and ``confidence`` (float32). ``read_points_ply`` also
reads a plain xyz/rgb PLY written elsewhere (ASCII or binary, any numeric types): confidence then
defaults to 1.0, and float colours are taken as [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asyncevgs.errors import InputError, ShapeError, check_shape
from asyncevgs.fileio import atomic_path

_XYZ = ("x", "y", "z")
_RGB = ("red", "green", "blue")


@dataclass
class PointCloud:
    """World points with colours and confidences.

    xyz: [N, 3] float64 (world frame). rgb: [N, 3] uint8 (display colour).
    confidence: [N] float32 in [0, 1].

    Construction coerces xyz to float64 and confidence to float32; rgb must be integers in
    0..255 (cast to uint8). Raises ShapeError on a wrong shape or dtype, InputError on non-finite
    coordinates or confidences outside [0, 1].
    """

    xyz: np.ndarray
    rgb: np.ndarray
    confidence: np.ndarray

    def __post_init__(self) -> None:
        n = check_shape("xyz", self.xyz, ("N", 3))["N"]
        check_shape("rgb", self.rgb, (n, 3))
        check_shape("confidence", self.confidence, (n,))
        for name in ("xyz", "confidence"):
            a = np.asarray(getattr(self, name))
            if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
                raise ShapeError(f"{name}: expected a real dtype, got {a.dtype}")
        rgb = np.asarray(self.rgb)
        if rgb.dtype != np.uint8:
            if not np.issubdtype(rgb.dtype, np.integer):
                raise ShapeError(f"rgb: expected uint8 (or integers in 0..255), got {rgb.dtype}")
            if rgb.size and (rgb.min() < 0 or rgb.max() > 255):
                raise InputError(f"rgb: values must lie in 0..255, got {rgb.min()}..{rgb.max()}")
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float64)
        self.rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        self.confidence = np.ascontiguousarray(self.confidence, dtype=np.float32)
        if not np.isfinite(self.xyz).all():
            raise InputError(f"xyz: {int((~np.isfinite(self.xyz)).any(1).sum())} points have non-finite coordinates")
        c = self.confidence
        if not (np.isfinite(c).all() and (c >= 0).all() and (c <= 1).all()):
            raise InputError("confidence: values must be finite and lie in [0, 1]")

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    def take(self, index: np.ndarray) -> PointCloud:
        """The points at ``index`` (an int array or a boolean mask [N])."""
        return PointCloud(self.xyz[index], self.rgb[index], self.confidence[index])

    @staticmethod
    def empty() -> PointCloud:
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.float32))


def write_points_ply(path: str | Path, pc: PointCloud) -> None:
    """Write ``pc`` as a binary little-endian PLY (see the module docstring), atomically."""
    from plyfile import PlyData, PlyElement

    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("confidence", "<f4")]
    v = np.empty(len(pc), dtype=dtype)
    for i, k in enumerate(_XYZ):
        v[k] = pc.xyz[:, i]
    for i, k in enumerate(_RGB):
        v[k] = pc.rgb[:, i]
    v["confidence"] = pc.confidence
    data = PlyData([PlyElement.describe(v, "vertex")], text=False, byte_order="<")
    with atomic_path(path) as tmp:
        data.write(str(tmp))


def read_points_ply(path: str | Path) -> PointCloud:
    """Read a point PLY: needs a ``vertex`` element with x, y, z and red, green, blue.

    Raises InputError naming the file when it is missing or unreadable, is not a PLY, lacks those
    properties, or holds non-finite coordinates / colours or confidences out of range.
    """
    from plyfile import PlyData, PlyParseError

    path = Path(path)
    if not path.is_file():
        raise InputError("point cloud file does not exist", path)
    try:
        with open(path, "rb") as f:
            data = PlyData.read(f, mmap=False)
    except OSError as e:
        raise InputError(f"cannot read ({e})", path) from None
    except PlyParseError as e:
        raise InputError(f"not a valid PLY file ({e})", path) from None
    except Exception as e:  # plyfile raises ValueError/IndexError/struct errors on garbage
        raise InputError(f"not a valid PLY file ({type(e).__name__}: {e})", path) from None
    names = [el.name for el in data.elements]
    if "vertex" not in names:
        raise InputError(f"no 'vertex' element (elements: {names})", path)
    v = data["vertex"].data
    have = v.dtype.names or ()
    missing = [k for k in _XYZ + _RGB if k not in have]
    if missing:
        raise InputError(f"vertex element lacks {', '.join(missing)} (has {', '.join(have)})", path)

    def column(k: str) -> np.ndarray:
        a = np.asarray(v[k])
        if a.dtype.kind not in "iuf":
            raise InputError(f"vertex property '{k}' is not numeric ({a.dtype})", path)
        return a

    xyz = np.stack([column(k).astype(np.float64) for k in _XYZ], axis=1).reshape(-1, 3)
    bad = ~np.isfinite(xyz).all(1)
    if bad.any():
        raise InputError(
            f"{int(bad.sum())} of {len(xyz)} vertices have non-finite coordinates (first at vertex {int(np.argmax(bad))})", path
        )
    cols = [column(k) for k in _RGB]
    if any(c.dtype.kind == "f" for c in cols):
        rgbf = np.stack([c.astype(np.float64) for c in cols], axis=1).reshape(-1, 3)
        if not (np.isfinite(rgbf).all() and (rgbf >= 0).all() and (rgbf <= 1).all()):
            raise InputError("float colours must be finite and lie in [0, 1]", path)
        rgb = np.round(rgbf * 255).astype(np.uint8)
    else:
        rgbi = np.stack([c.astype(np.int64) for c in cols], axis=1).reshape(-1, 3)
        if rgbi.size and (rgbi.min() < 0 or rgbi.max() > 255):
            raise InputError(f"colours must lie in 0..255, got {rgbi.min()}..{rgbi.max()}", path)
        rgb = rgbi.astype(np.uint8)
    if "confidence" in have:
        conf = column("confidence").astype(np.float32).reshape(-1)
        if not (np.isfinite(conf).all() and (conf >= 0).all() and (conf <= 1).all()):
            raise InputError("confidence values must be finite and lie in [0, 1]", path)
    else:
        conf = np.ones(len(xyz), np.float32)
    return PointCloud(xyz, rgb, conf)
