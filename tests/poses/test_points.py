"""Initial points: triangulation with fixed cameras on a rendered textured plane, the sampling
fallback, and input checks. Images are rendered here with numpy: the plane z = 0 carries random
coloured Gaussian blobs (SIFT finds them), seen by a few pinhole cameras about 2.5 units away."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asyncevgs.errors import InputError
from asyncevgs.poses.points import (
    SAMPLED_CONFIDENCE,
    PointView,
    default_depth_range,
    initial_points,
    load_view_image,
    sample_common_view,
    triangulate,
)

BLOBS = np.random.default_rng(0)
BLOBS = np.concatenate(
    [BLOBS.uniform(-1.5, 1.5, (250, 2)), BLOBS.uniform(0.02, 0.08, (250, 1)), BLOBS.uniform(0, 1, (250, 3))], 1
)  # x, y, radius, r, g, b


def texture(p: np.ndarray) -> np.ndarray:
    """Plane colour in [0, 1] at plane points p [..., 2] -> [..., 3]."""
    d2 = ((p[..., None, :] - BLOBS[:, :2]) ** 2).sum(-1)
    g = np.exp(-d2 / (2 * BLOBS[:, 2] ** 2))
    return np.clip(0.5 + g @ (BLOBS[:, 3:] - 0.5), 0, 1)


def look_at(c: np.ndarray, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    z = np.asarray(target) - c
    z = z / np.linalg.norm(z)
    x = np.cross(z, (0.0, -1.0, 0.0))
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z])
    T[:3, 3] = -T[:3, :3] @ c
    return T


def render(K: np.ndarray, T: np.ndarray, w: int, h: int, gray: bool = False) -> np.ndarray:
    j, i = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    d = np.stack([(i - K[0, 2]) / K[0, 0], (j - K[1, 2]) / K[1, 1], np.ones_like(i)], -1) @ T[:3, :3]
    c = -T[:3, :3].T @ T[:3, 3]
    img = texture(c[:2] + (-c[2] / d[..., 2])[..., None] * d[..., :2])
    img = img.mean(-1) if gray else img
    return (img * 255 + 0.5).astype(np.uint8)


def make_views(
    folder: Path, n: int = 4, w: int = 160, h: int = 120, f: float = 150.0, gray: tuple[int, ...] = (), image=render
) -> list[PointView]:
    """n cameras on an arc at z = -2.5 looking at the origin; views listed in ``gray`` are gray
    (and a different, smaller camera)."""
    views = []
    for k in range(n):
        ww, hh, ff = (w * 4 // 5, h * 4 // 5, f * 0.8) if k in gray else (w, h, f)
        K = np.array([[ff, 0, ww / 2], [0, ff, hh / 2], [0, 0, 1.0]])
        T = look_at(np.array([-0.6 + 1.2 * k / (n - 1), 0.2 * np.sin(k), -2.5]))
        path = folder / f"view{k}.png"
        Image.fromarray(image(K, T, ww, hh, k in gray)).save(path)
        views.append(PointView(f"cam/{k}", path, K, T, ww, hh))
    return views


@pytest.fixture(scope="module")
def plane(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[PointView], object, dict]:
    d = tmp_path_factory.mktemp("plane")
    views = make_views(d)
    rep: dict = {}
    return views, triangulate(views, d / "work", seed=0, report=rep), rep


def test_triangulated_points_lie_on_the_plane(plane) -> None:
    views, pc, rep = plane
    assert pc is not None, rep
    assert len(pc) >= 50 and rep["n_triangulated"] == len(pc) + rep["n_duplicates"] and rep["reason"] is None
    assert len(np.unique(pc.xyz, axis=0)) == len(pc)
    assert rep["n_cameras"] == 1 and rep["n_verified_pairs"] == 6
    z = np.abs(pc.xyz[:, 2])  # 2.5 units away; two-view points from neighbours meet at ~9 degrees
    assert np.median(z) < 0.005 and np.quantile(z, 0.9) < 0.03
    z3 = z[pc.confidence >= 0.7]  # tracks of 3+ views
    assert np.median(z3) < 0.003 and np.quantile(z3, 0.9) < 0.02
    assert ((pc.confidence > 0) & (pc.confidence <= 1)).all()
    # colours are the texture where the points are
    err = np.abs(pc.rgb / 255.0 - texture(pc.xyz[:, :2]))
    assert np.median(err) < 0.05


def test_triangulation_is_deterministic(plane, tmp_path: Path) -> None:
    views, pc, _ = plane
    again = triangulate(views, tmp_path, seed=0)  # another folder, same inputs
    np.testing.assert_array_equal(again.xyz, pc.xyz)
    np.testing.assert_array_equal(again.rgb, pc.rgb)
    np.testing.assert_array_equal(again.confidence, pc.confidence)


def test_max_points_keeps_the_most_confident(plane, tmp_path: Path) -> None:
    views, pc, _ = plane
    few = triangulate(views, tmp_path, seed=0, max_points=20)
    assert len(few) == 20
    assert few.confidence.min() >= np.sort(pc.confidence)[-20] - 1e-7


def test_mixed_rgb_and_gray_cameras(tmp_path: Path) -> None:
    views = make_views(tmp_path, gray=(1, 3))
    rep: dict = {}
    pc = triangulate(views, tmp_path / "work", report=rep)
    assert pc is not None, rep
    assert rep["n_cameras"] == 2 and len(pc) >= 50
    z = np.abs(pc.xyz[:, 2])
    assert np.median(z) < 0.005 and np.quantile(z, 0.9) < 0.03
    assert (pc.rgb.max(1) - pc.rgb.min(1)).max() > 60  # colour comes from the RGB views


def test_featureless_images_fall_back_to_sampling(tmp_path: Path) -> None:
    views = make_views(tmp_path, n=3, image=lambda K, T, w, h, g: np.full((h, w, 3), (200, 30, 30), np.uint8))
    rep: dict = {}
    assert triangulate(views, tmp_path / "w", report=rep) is None
    assert rep["n_triangulated"] == 0 and rep["reason"]
    pc, rep = initial_points(views, tmp_path / "w", seed=3, n_sampled=500)
    assert rep["method"] == "sampled" and rep["reason"] and rep["n_points"] == len(pc) == 500
    assert (pc.confidence == SAMPLED_CONFIDENCE).all()
    np.testing.assert_array_equal(pc.rgb, np.tile([200, 30, 30], (500, 1)))
    assert rep["seconds"] >= 0


def test_initial_points_reports_triangulation(plane, tmp_path: Path) -> None:
    views, pc, _ = plane
    got, rep = initial_points(views, tmp_path, seed=0)
    assert rep["method"] == "triangulated" and rep["reason"] is None and rep["n_points"] == len(pc)
    np.testing.assert_array_equal(got.xyz, pc.xyz)


def test_max_views_uses_an_even_subset(plane, tmp_path: Path) -> None:
    views, _, _ = plane
    rep: dict = {}
    triangulate(views, tmp_path, max_views=3, report=rep)
    assert rep["n_views"] == 4 and rep["n_views_used"] == 3


def test_sampling_is_deterministic_and_in_the_common_view(plane) -> None:
    views = plane[0]
    a = sample_common_view(views, 400, seed=1, near=1.0, far=5.0)
    b = sample_common_view(views, 400, seed=1, near=1.0, far=5.0)
    c = sample_common_view(views, 400, seed=2, near=1.0, far=5.0)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.xyz, c.xyz)
    assert len(a) == 400 and (a.confidence == SAMPLED_CONFIDENCE).all()
    seen = np.zeros(len(a), int)
    depth_ok = np.zeros(len(a), bool)
    for v in views:
        xc = a.xyz @ v.camera_from_world[:3, :3].T + v.camera_from_world[:3, 3]
        uv = xc @ v.K.T
        uv = uv[:, :2] / uv[:, 2:]
        seen += (xc[:, 2] > 0) & (uv >= 0).all(1) & (uv[:, 0] < v.width) & (uv[:, 1] < v.height)
        depth_ok |= (xc[:, 2] >= 1.0 - 1e-9) & (xc[:, 2] <= 5.0 + 1e-9)
    assert (seen >= 2).all() and depth_ok.all()


def test_sampled_colours_prefer_rgb_views(tmp_path: Path) -> None:
    def flat(K, T, w, h, gray):
        return np.full((h, w), 90, np.uint8) if gray else np.full((h, w, 3), (10, 220, 40), np.uint8)

    views = make_views(tmp_path, n=4, gray=(0, 2), image=flat)
    pc = sample_common_view(views, 200, seed=0)
    seen_by_rgb = np.zeros(len(pc), bool)
    for v in views[1::2]:
        xc = pc.xyz @ v.camera_from_world[:3, :3].T + v.camera_from_world[:3, 3]
        uv = (xc @ v.K.T)[:, :2] / xc[:, 2:]
        seen_by_rgb |= (xc[:, 2] > 0) & (uv >= 0).all(1) & (uv[:, 0] < v.width) & (uv[:, 1] < v.height)
    assert seen_by_rgb.any()
    np.testing.assert_array_equal(pc.rgb[seen_by_rgb], np.tile([10, 220, 40], (seen_by_rgb.sum(), 1)))
    np.testing.assert_array_equal(pc.rgb[~seen_by_rgb], np.full(((~seen_by_rgb).sum(), 3), 90))


def test_default_depth_range(plane) -> None:
    near, far = default_depth_range(plane[0])  # converging on the origin, 2.5 away
    assert near < 2.5 < far and far / near == pytest.approx(9)
    K = np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])
    parallel = []
    for x in (0.0, 0.3):
        T = np.eye(4)
        T[0, 3] = -x
        parallel.append(PointView(f"p{x}", "unused.png", K, T, 100, 100))
    assert default_depth_range(parallel) == pytest.approx((0.3, 6.0))
    assert default_depth_range(parallel[:1]) == (1.0, 20.0)


def test_view_and_image_checks(plane, tmp_path: Path) -> None:
    v = plane[0][0]
    with pytest.raises(InputError, match="pinhole"):
        PointView("a", v.image_path, np.eye(3) * -1, v.camera_from_world, 160, 120)
    bad_pose = v.camera_from_world.copy()
    bad_pose[:3, :3] *= 2
    with pytest.raises(InputError, match="rigid"):
        PointView("a", v.image_path, v.K, bad_pose, 160, 120)
    wrong_size = PointView("a", v.image_path, v.K, v.camera_from_world, 100, 120)
    with pytest.raises(InputError, match="160x120 but view 'a' says 100x120") as e:
        triangulate([wrong_size, plane[0][1]], tmp_path)
    assert e.value.path == str(v.image_path)
    missing = PointView("m", tmp_path / "gone.png", v.K, v.camera_from_world, 160, 120)
    with pytest.raises(InputError, match="does not exist") as e:
        triangulate([missing, plane[0][1]], tmp_path)
    assert e.value.path == str(tmp_path / "gone.png")
    (tmp_path / "junk.png").write_bytes(b"not an image")
    junk = PointView("j", tmp_path / "junk.png", v.K, v.camera_from_world, 160, 120)
    with pytest.raises(InputError, match="unreadable image"):
        triangulate([junk, plane[0][1]], tmp_path)
    with pytest.raises(InputError, match="unique"):
        triangulate([v, v], tmp_path)


def test_sixteen_bit_gray_images(tmp_path: Path) -> None:
    a = np.array([[0, 65535, 257 * 100]], np.uint16)
    Image.fromarray(a).save(tmp_path / "g16.png")
    v = PointView("g", tmp_path / "g16.png", np.array([[5.0, 0, 1.5], [0, 5, 0.5], [0, 0, 1]]), np.eye(4), 3, 1)
    arr, colour = load_view_image(v)
    assert not colour and arr.dtype == np.uint8
    np.testing.assert_array_equal(arr[0], [[0, 0, 0], [255, 255, 255], [100, 100, 100]])


def test_colour_by_projection_samples_the_colour_views_that_see_a_point(tmp_path: Path) -> None:
    from asyncevgs.poses.points import colour_by_projection

    W, H = 40, 30
    K = np.array([[30.0, 0, 20], [0, 30.0, 15], [0, 0, 1]])
    red = np.zeros((H, W, 3), np.uint8)
    red[..., 0] = 200
    blue = np.zeros((H, W, 3), np.uint8)
    blue[..., 2] = 100
    gray = np.full((H, W), 50, np.uint8)
    views = []
    for name, img in (("red", red), ("blue", blue), ("gray", gray)):
        Image.fromarray(img).save(tmp_path / f"{name}.png")
        views.append(PointView(name, tmp_path / f"{name}.png", K, np.eye(4), W, H))
    xyz = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [100.0, 0.0, 1.0]])  # seen; behind; outside
    rgb, seen = colour_by_projection(xyz, views)
    assert seen.tolist() == [True, False, False]
    assert rgb[0].tolist() == [100, 0, 50]  # the mean over the two colour views; the gray one is ignored
