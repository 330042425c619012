"""Point-cloud PLY files: round trip, foreign PLYs, and clear errors on bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.poses.ply import PointCloud, read_points_ply, write_points_ply


def _cloud(n: int = 50, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    return PointCloud(
        rng.normal(size=(n, 3)) * 3, rng.integers(0, 256, (n, 3), dtype=np.uint8), rng.uniform(0, 1, n).astype(np.float32)
    )


def _write_vertices(path: Path, fields: dict[str, np.ndarray], text: bool = False, element: str = "vertex") -> None:
    v = np.empty(len(next(iter(fields.values()))), dtype=[(k, a.dtype.str) for k, a in fields.items()])
    for k, a in fields.items():
        v[k] = a
    PlyData([PlyElement.describe(v, element)], text=text).write(str(path))


def test_round_trip(tmp_path: Path) -> None:
    pc = _cloud()
    path = tmp_path / "points.ply"
    write_points_ply(path, pc)
    back = read_points_ply(path)
    np.testing.assert_allclose(back.xyz, pc.xyz, rtol=1e-6, atol=1e-6)  # stored as float32
    np.testing.assert_array_equal(back.rgb, pc.rgb)
    np.testing.assert_array_equal(back.confidence, pc.confidence)
    assert back.xyz.dtype == np.float64 and back.rgb.dtype == np.uint8 and back.confidence.dtype == np.float32
    assert [p.name for p in tmp_path.iterdir()] == ["points.ply"]  # no temporary left behind


def test_file_layout(tmp_path: Path) -> None:
    path = tmp_path / "points.ply"
    write_points_ply(path, _cloud(5))
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    el = PlyData.read(str(path))["vertex"]
    assert [(p.name, p.val_dtype) for p in el.properties] == [
        ("x", "f4"),
        ("y", "f4"),
        ("z", "f4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("confidence", "f4"),
    ]


def test_empty_cloud_round_trip(tmp_path: Path) -> None:
    write_points_ply(tmp_path / "e.ply", PointCloud.empty())
    assert len(read_points_ply(tmp_path / "e.ply")) == 0


def test_foreign_ply_without_confidence(tmp_path: Path) -> None:
    path = tmp_path / "plain.ply"
    xyz = np.array([[0, 1, 2], [3, 4, 5]], np.float64)
    _write_vertices(
        path,
        {
            "x": xyz[:, 0],
            "y": xyz[:, 1],
            "z": xyz[:, 2],
            "nx": np.zeros(2),
            "red": np.array([10, 200], np.uint8),
            "green": np.array([0, 255], np.uint8),
            "blue": np.array([7, 8], np.uint8),
        },
        text=True,
    )
    pc = read_points_ply(path)
    np.testing.assert_array_equal(pc.xyz, xyz)
    np.testing.assert_array_equal(pc.rgb, [[10, 0, 7], [200, 255, 8]])
    np.testing.assert_array_equal(pc.confidence, [1.0, 1.0])


def test_foreign_float_colours(tmp_path: Path) -> None:
    path = tmp_path / "f.ply"
    one = np.array([0.0, 1.0], np.float32)
    _write_vertices(path, {"x": one, "y": one, "z": one, "red": one, "green": one * 0.5, "blue": one})
    np.testing.assert_array_equal(read_points_ply(path).rgb, [[0, 0, 0], [255, 128, 255]])


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist") as e:
        read_points_ply(tmp_path / "nope.ply")
    assert e.value.path == str(tmp_path / "nope.ply")


@pytest.mark.parametrize(
    "content",
    [b"", b"hello world\n", b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n\x00\x01"],
)
def test_not_a_ply(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(InputError, match="not a valid PLY") as e:
        read_points_ply(path)
    assert str(path) in str(e.value)


def test_missing_fields(tmp_path: Path) -> None:
    path = tmp_path / "xyz.ply"
    z = np.zeros(3, np.float32)
    _write_vertices(path, {"x": z, "y": z, "z": z, "red": z.astype(np.uint8)})
    with pytest.raises(InputError, match="lacks green, blue") as e:
        read_points_ply(path)
    assert str(path) in str(e.value)
    _write_vertices(path, {"a": z}, element="face_thing")
    with pytest.raises(InputError, match="no 'vertex' element"):
        read_points_ply(path)


@pytest.mark.parametrize("bad", ["nan_xyz", "inf_conf", "conf_range", "rgb_range"])
def test_bad_values(tmp_path: Path, bad: str) -> None:
    path = tmp_path / "v.ply"
    f = {k: np.zeros(4, np.float32) for k in ("x", "y", "z")}
    f.update({k: np.zeros(4, np.uint8) for k in ("red", "green", "blue")})
    f["confidence"] = np.full(4, 0.5, np.float32)
    if bad == "nan_xyz":
        f["y"][2] = np.nan
    elif bad == "inf_conf":
        f["confidence"][0] = np.inf
    elif bad == "conf_range":
        f["confidence"][1] = 1.5
    else:
        f["red"] = np.array([0, 1, 300, 2], np.int16)
    _write_vertices(path, f)
    with pytest.raises(InputError, match="non-finite|lie in") as e:
        read_points_ply(path)
    assert str(path) in str(e.value)


def test_point_cloud_validation() -> None:
    xyz, rgb, c = np.zeros((3, 3)), np.zeros((3, 3), np.uint8), np.ones(3, np.float32)
    with pytest.raises(ShapeError, match="xyz"):
        PointCloud(np.zeros((3, 2)), rgb, c)
    with pytest.raises(ShapeError, match="rgb"):
        PointCloud(xyz, np.zeros((2, 3), np.uint8), c)
    with pytest.raises(ShapeError, match="confidence"):
        PointCloud(xyz, rgb, np.ones(4))
    with pytest.raises(ShapeError, match="rgb: expected uint8"):
        PointCloud(xyz, rgb.astype(np.float32), c)
    with pytest.raises(InputError, match="0..255"):
        PointCloud(xyz, np.full((3, 3), 256), c)
    with pytest.raises(InputError, match="non-finite"):
        PointCloud(np.full((3, 3), np.nan), rgb, c)
    with pytest.raises(InputError, match="confidence"):
        PointCloud(xyz, rgb, -c)
    pc = PointCloud(xyz.astype(np.float32), rgb.astype(np.int64), c.astype(np.float64))  # coerced
    assert (pc.xyz.dtype, pc.rgb.dtype, pc.confidence.dtype) == (np.float64, np.uint8, np.float32)
    assert len(pc.take(np.array([True, False, True]))) == 2
