"""Initial points for the Gaussians, from images whose cameras are known and held fixed.

``triangulate`` runs COLMAP (pycolmap, CPU): SIFT features, exhaustive matching with geometric
verification, then COLMAP's point triangulator on a reconstruction that holds the given cameras
(PINHOLE, one per distinct K and size) and poses; poses and intrinsics stay fixed, only points are
estimated (and refined by a points-only bundle adjustment). RGB frames and gray event frames can be
mixed: SIFT sees gray either way. Each point's confidence, in [0, 1], is

    confidence = (1 - 2 ** -(L - 1)) / (1 + (e / 1 px) ** 2)

with L the track length (views that see it: 2 -> 0.5, 3 -> 0.75, 4 -> 0.875, ...) and e its mean
reprojection error in pixels. Colours are the mean over the track's RGB views (gray views only
when no RGB view sees the point), sampled at the keypoints. Two-view tracks are kept (COLMAP
drops them by default): they are most of the points on short sequences, and carry less confidence.
Matching is exhaustive, so at most ``max_views`` evenly spaced views take part.

Triangulation fails on textureless or blurred images, tiny baselines, or too few views; then
``sample_common_view`` is the fallback: random points in the cameras' common view (random pixels
of a reference camera at random depths, kept where at least half the cameras see them), with
confidence ``SAMPLED_CONFIDENCE``. ``initial_points`` does one, then the other, and says which.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError, check_shape
from asyncevgs.poses.ply import PointCloud

log = logging.getLogger(__name__)

SAMPLED_CONFIDENCE = 0.1  # below a 2-view track at 1 px (0.25): a guess, trusted less than any real point


@dataclass
class PointView:
    """One image with its known camera. K: [3, 3] pinhole, pixels (CONVENTIONS);
    camera_from_world: [4, 4] OpenCV. The image (RGB or gray, 8/16-bit) must be width x height."""

    name: str
    image_path: Path
    K: np.ndarray
    camera_from_world: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        self.image_path = Path(self.image_path)
        check_shape(f"{self.name}: K", self.K, (3, 3))
        check_shape(f"{self.name}: camera_from_world", self.camera_from_world, (4, 4))
        self.K = np.asarray(self.K, dtype=np.float64)
        self.camera_from_world = np.asarray(self.camera_from_world, dtype=np.float64)
        K, T = self.K, self.camera_from_world
        if not (
            np.isfinite(K).all()
            and K[0, 0] > 0
            and K[1, 1] > 0
            and np.allclose(K[2], [0, 0, 1])
            and K[1, 0] == 0
            and abs(K[0, 1]) <= 1e-9 * K[0, 0]
        ):
            raise InputError(f"view {self.name!r}: K is not a zero-skew pinhole matrix: {K.tolist()}")
        R = T[:3, :3]
        if not (
            np.isfinite(T).all()
            and np.allclose(T[3], [0, 0, 0, 1])
            and np.allclose(R @ R.T, np.eye(3), atol=1e-4)
            and np.linalg.det(R) > 0
        ):
            raise InputError(f"view {self.name!r}: camera_from_world is not a rigid transform")
        if not all(isinstance(v, (int, np.integer)) and v > 0 for v in (self.width, self.height)):
            raise InputError(f"view {self.name!r}: width and height must be positive integers")

    @property
    def center(self) -> np.ndarray:
        """Camera centre in the world, [3]."""
        R, t = self.camera_from_world[:3, :3], self.camera_from_world[:3, 3]
        return -R.T @ t


def load_view_image(view: PointView) -> tuple[np.ndarray, bool]:
    """The view's image as 8-bit RGB [H, W, 3] (gray replicated; 16-bit gray scaled by 1/65535)
    and whether it has colour. InputError naming the file if missing, unreadable or mis-sized."""
    from PIL import Image

    p = view.image_path
    if not p.is_file():
        raise InputError(f"image of view {view.name!r} does not exist", p)
    try:
        with Image.open(p) as im:
            im.load()
            if im.size != (view.width, view.height):
                raise InputError(f"image is {im.size[0]}x{im.size[1]} but view {view.name!r} says {view.width}x{view.height}", p)
            colour = im.mode not in ("1", "L", "LA", "I", "I;16", "I;16B", "I;16L", "F")
            if im.mode.startswith("I") or im.mode == "F":  # 16-bit gray (or float in [0, 1]) to 8 bits
                a = np.asarray(im, dtype=np.float64) / (1.0 if im.mode == "F" else 65535.0)
                arr = np.repeat(np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)[..., None], 3, -1)
            else:
                arr = np.asarray(im.convert("RGB"))
    except InputError:
        raise
    except Exception as e:  # PIL raises many types for bad files
        raise InputError(f"unreadable image ({type(e).__name__}: {e})", p) from None
    return arr, colour


@contextlib.contextmanager
def _quiet_colmap() -> Iterator[None]:
    import pycolmap

    old = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = max(old, 2)  # glog: warnings and info lines off, errors kept
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def triangulate(
    views: Sequence[PointView],
    work_dir: str | Path,
    seed: int = 0,
    max_points: int = 200_000,
    min_points: int = 50,
    max_views: int = 64,
    report: dict[str, Any] | None = None,
) -> PointCloud | None:
    """Points triangulated from ``views`` with their cameras fixed; None when fewer than
    ``min_points`` come out (or COLMAP fails), with the reason in ``report["reason"]``.

    Exhaustive matching costs O(views^2): above ``max_views`` an evenly spaced subset (in list
    order) is used. work_dir: scratch folder; its ``colmap/`` (database, image copies, model) is
    replaced on each call. Drops exact duplicates and keeps the ``max_points`` most confident.
    ``report`` (if given) receives n_views, n_views_used, n_cameras, n_keypoints,
    n_verified_pairs, n_triangulated, n_duplicates, mean_track_length, median_reproj_px and
    seconds_extract / _match / _triangulate.
    Deterministic for a given seed (2 threads, seeded RANSAC, image ids in view order).
    Raises InputError on a missing or unreadable image or a size that disagrees with its view.
    """
    import pycolmap
    from PIL import Image

    rep = report if report is not None else {}
    rep.update(n_views=len(views), reason=None, n_triangulated=0)
    if len({v.name for v in views}) != len(views):
        raise InputError("view names must be unique")
    if len(views) > max_views:
        views = [views[i] for i in np.unique(np.round(np.linspace(0, len(views) - 1, max_views)).astype(int))]
    rep["n_views_used"] = len(views)
    if len(views) < 2:
        rep["reason"] = f"need at least 2 views, got {len(views)}"
        return None
    root = Path(work_dir) / "colmap"
    shutil.rmtree(root, ignore_errors=True)
    img_dir, db_path, out_dir = root / "images", root / "database.db", root / "sparse"
    img_dir.mkdir(parents=True)
    out_dir.mkdir()
    files, has_colour = [f"{i:05d}.png" for i in range(len(views))], []
    for v, f in zip(views, files):  # normalised 8-bit copies: COLMAP reads them, colours come from them
        arr, colour = load_view_image(v)
        has_colour.append(colour)
        Image.fromarray(arr if colour else arr[..., 0]).save(img_dir / f)

    opt = _colmap_options(seed)
    with _quiet_colmap():
        rep["n_cameras"] = _write_database(db_path, views, files)
        t0 = time.perf_counter()
        try:
            pycolmap.extract_features(
                db_path, img_dir, image_names=files, extraction_options=opt["extraction"], device=pycolmap.Device.cpu
            )
            t1 = time.perf_counter()
            pycolmap.match_exhaustive(
                db_path, matching_options=opt["matching"], verification_options=opt["verification"], device=pycolmap.Device.cpu
            )
            t2 = time.perf_counter()
            rep.update(seconds_extract=round(t1 - t0, 3), seconds_match=round(t2 - t1, 3))
            db = pycolmap.Database.open(db_path)
            try:
                rep["n_keypoints"] = int(db.num_keypoints())
                rep["n_verified_pairs"] = int(db.num_verified_image_pairs())
                rec = pycolmap.Reconstruction()
                for cam in db.read_all_cameras():
                    rec.add_camera_with_trivial_rig(cam)  # rig_id = camera_id, as written
                for i, (v, f) in enumerate(zip(views, files)):
                    rec.add_image_with_trivial_frame(
                        pycolmap.Image(name=f, camera_id=db.read_image(i + 1).camera_id, image_id=i + 1),
                        pycolmap.Rigid3d(v.camera_from_world[:3, :4]),
                    )
            finally:
                db.close()
            if rep["n_verified_pairs"] == 0:
                rep["reason"] = "no image pair has verified matches"
                return None
            rec = pycolmap.triangulate_points(
                rec, db_path, img_dir, out_dir, clear_points=True, options=opt["pipeline"], refine_intrinsics=False
            )
            rep["seconds_triangulate"] = round(time.perf_counter() - t2, 3)
        except (RuntimeError, ValueError) as e:  # COLMAP's checks surface as these
            rep["reason"] = f"COLMAP failed: {e}"
            return None

    rep["n_triangulated"] = rec.num_points3D()
    if rec.num_points3D() < max(min_points, 1):
        rep["reason"] = f"only {rec.num_points3D()} points triangulated (need {min_points})"
        return None
    return cloud_from_reconstruction(rec, img_dir, files, has_colour, max_points, rep)


def cloud_from_reconstruction(
    rec: Any,
    img_dir: Path,
    files: list[str],
    has_colour: list[bool],
    max_points: int,
    rep: dict[str, Any],
    colour_mask: list | None = None,
) -> PointCloud:
    """A COLMAP reconstruction's points with the confidence and colours of the module docstring.
    files[i] is image id i + 1's file under img_dir. Drops exact duplicates, keeps the
    ``max_points`` most confident; adds mean_track_length, median_reproj_px, n_duplicates to rep.
    ``colour_mask`` (a list, if given) receives whether each kept point was seen by a colour view."""
    pids = sorted(rec.points3D.keys())
    xyz = np.array([rec.points3D[p].xyz for p in pids], dtype=np.float64).reshape(-1, 3)
    err = np.array([rec.points3D[p].error for p in pids], dtype=np.float64)
    obs = [(j, el.image_id, el.point2D_idx) for j, p in enumerate(pids) for el in rec.points3D[p].track.elements]
    length = np.bincount([o[0] for o in obs], minlength=len(pids))
    conf = (1.0 - 0.5 ** (length - 1)) / (1.0 + err**2)
    rgb, seen_in_colour = _track_colours(rec, obs, len(pids), img_dir, files, has_colour)
    rep.update(
        mean_track_length=float(length.mean()) if len(pids) else 0.0,
        median_reproj_px=float(np.median(err)) if len(pids) else None,
    )
    pc = PointCloud(xyz, rgb, np.clip(conf, 0, 1).astype(np.float32))
    # SIFT gives a keypoint one descriptor per dominant orientation: identical tracks, identical points
    order = np.argsort(-pc.confidence, kind="stable")
    keep = np.sort(order[np.sort(np.unique(pc.xyz[order], axis=0, return_index=True)[1])][:max_points])
    rep["n_duplicates"] = len(pc) - len(np.unique(pc.xyz, axis=0))
    if colour_mask is not None:
        colour_mask.append(seen_in_colour[keep])
    return pc.take(keep)


def _colmap_options(seed: int) -> dict[str, Any]:
    """CPU, 2 threads, seeded; two-view tracks kept (their confidence is lower)."""
    import pycolmap

    o = {
        "extraction": pycolmap.FeatureExtractionOptions(),
        "matching": pycolmap.FeatureMatchingOptions(),
        "verification": pycolmap.TwoViewGeometryOptions(),
        "pipeline": pycolmap.IncrementalPipelineOptions(),
    }
    for k in ("extraction", "matching"):
        o[k].num_threads, o[k].use_gpu = 2, False
    o["verification"].ransac.random_seed = seed
    pl = o["pipeline"]
    pl.num_threads, pl.random_seed, pl.extract_colors = 2, seed, False
    pl.mapper.num_threads, pl.mapper.random_seed, pl.triangulation.random_seed = 2, seed, seed
    pl.triangulation.ignore_two_view_tracks = False
    pycolmap.set_random_seed(seed)
    return o


def _write_database(db_path: Path, views: Sequence[PointView], files: list[str]) -> int:
    """A COLMAP database holding one PINHOLE camera (with a trivial rig) per distinct K and size and
    one image and frame per view, in view order (image_id = frame_id = index + 1), so feature
    extraction fills it in and ids line up with the reconstruction. Returns the number of cameras."""
    import pycolmap

    cam_ids: dict[tuple[float, ...], int] = {}
    db = pycolmap.Database.open(db_path)
    try:
        for i, (v, f) in enumerate(zip(views, files)):
            key = (v.width, v.height, v.K[0, 0], v.K[1, 1], v.K[0, 2], v.K[1, 2])
            if key not in cam_ids:
                cam_ids[key] = db_write_camera(
                    db, pycolmap.Camera(model="PINHOLE", width=v.width, height=v.height, params=list(key[2:]))
                )
            db_write_image(db, f, cam_ids[key], i + 1)
    finally:
        db.close()
    return len(cam_ids)


def db_write_camera(db: Any, cam: Any) -> int:
    """Write a camera and its trivial rig (rig id = camera id) into a COLMAP database; its id."""
    import pycolmap

    cid = db.write_camera(cam)
    rig = pycolmap.Rig()
    rig.add_ref_sensor(pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=cid))
    if db.write_rig(rig) != cid:
        raise RuntimeError("COLMAP database: rig and camera ids diverged")
    return cid


def db_write_image(db: Any, name: str, camera_id: int, expected_id: int) -> None:
    """Write an image and its frame (frame id = image id = ``expected_id``) into a COLMAP database."""
    import pycolmap

    image_id = db.write_image(pycolmap.Image(name=name, camera_id=camera_id))
    frame = pycolmap.Frame()
    frame.rig_id = camera_id
    frame.add_data_id(pycolmap.data_t(sensor_id=pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=camera_id), id=image_id))
    if image_id != expected_id or db.write_frame(frame) != image_id:
        raise RuntimeError("COLMAP database: image and frame ids diverged")


def _track_colours(
    rec: Any, obs: list[tuple[int, int, int]], n: int, img_dir: Path, files: list[str], has_colour: list[bool]
) -> tuple[np.ndarray, np.ndarray]:
    """Mean colour of each point over its RGB observations (all observations where none is RGB),
    and whether any RGB observation contributed [N]."""
    from PIL import Image

    sums = np.zeros((2, n, 3))  # [gray views, colour views]
    counts = np.zeros((2, n))
    by_image: dict[int, list[tuple[int, int]]] = {}
    for j, image_id, idx in obs:
        by_image.setdefault(image_id, []).append((j, idx))
    for image_id, items in by_image.items():
        image = rec.images[image_id]
        arr = np.asarray(Image.open(img_dir / files[image_id - 1]).convert("RGB"), dtype=np.float64)
        h, w = arr.shape[:2]
        js = np.array([j for j, _ in items])
        uv = np.array([image.points2D[idx].xy for _, idx in items])
        col = np.clip(np.floor(uv[:, 0]).astype(int), 0, w - 1)  # pixel centres at i + 0.5
        row = np.clip(np.floor(uv[:, 1]).astype(int), 0, h - 1)
        c = int(has_colour[image_id - 1])
        np.add.at(sums[c], js, arr[row, col])
        np.add.at(counts[c], js, 1)
    return _mean_colour(sums, counts), counts[1] > 0


def _mean_colour(sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """sums [2, N, 3], counts [2, N] over (gray, colour) views -> [N, 3] uint8: the colour views'
    mean where any colour view contributed, else the gray views' mean (0 where none did)."""
    use, idx = (counts[1] > 0).astype(int), np.arange(sums.shape[1])
    mean = sums[use, idx] / np.maximum(counts[use, idx], 1)[:, None]
    return np.clip(np.round(mean), 0, 255).astype(np.uint8)


def default_depth_range(views: Sequence[PointView]) -> tuple[float, float]:
    """Depth range (near, far) for sampling, from the cameras alone.

    If the optical axes converge (their least-squares meeting point is well conditioned, i.e.
    the axes spread by more than ~10 degrees, and lies in front of every camera), the range is
    [d/3, 3 d] around d, the median depth of that point. Otherwise (forward-facing or parallel
    cameras) it is [B, 20 B] with B the largest distance between two camera centres, or [1, 20]
    when the cameras share one centre (units unknown).
    """
    centers = np.array([v.center for v in views])
    axes = np.array([v.camera_from_world[2, :3] for v in views])  # viewing directions in the world
    P = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    A = P.sum(0)
    if np.linalg.eigvalsh(A / len(views))[0] > 0.01:
        p = np.linalg.solve(A, np.einsum("nij,nj->i", P, centers))
        depths = np.einsum("ni,ni->n", p[None] - centers, axes)
        if (depths > 0).all():
            d = float(np.median(depths))
            return d / 3.0, 3.0 * d
    B = float(np.max(np.linalg.norm(centers[:, None] - centers[None], axis=-1)))
    return (B, 20.0 * B) if B > 1e-6 else (1.0, 20.0)


def sample_common_view(
    views: Sequence[PointView], n_points: int, seed: int = 0, near: float | None = None, far: float | None = None
) -> PointCloud:
    """Up to ``n_points`` random points seen by at least half of the cameras (rounded up).

    Random pixels of the reference camera (the one whose centre is nearest the mean centre) at
    depths uniform in inverse depth between near and far (``default_depth_range`` when not
    given); a point counts as seen where it lies in front of a camera and inside its image.
    Colour: mean over the RGB images that see it (all that see it when none is RGB); confidence
    SAMPLED_CONFIDENCE. Deterministic for a given seed; fewer points only when 50 rounds of
    candidates (4 n each) do not find enough.
    """
    if not views:
        raise InputError("no views to sample points from")
    if near is None or far is None:
        dn, df = default_depth_range(views)
        near, far = (dn if near is None else near), (df if far is None else far)
    if not 0 < near < far:
        raise InputError(f"need 0 < near < far, got near={near}, far={far}")
    centers = np.array([v.center for v in views])
    ref = views[int(np.argmin(np.linalg.norm(centers - centers.mean(0), axis=1)))]
    need = (len(views) + 1) // 2
    rng = np.random.default_rng(seed)
    Kinv, T = np.linalg.inv(ref.K), np.linalg.inv(ref.camera_from_world)
    kept: list[np.ndarray] = []
    total = 0
    for _ in range(50):
        if total >= n_points:
            break
        m = 4 * max(n_points - total, 1)
        pix = np.stack([rng.uniform(0, ref.width, m), rng.uniform(0, ref.height, m), np.ones(m)], 1)
        depth = 1.0 / rng.uniform(1.0 / far, 1.0 / near, m)
        xc = (pix @ Kinv.T) * depth[:, None]
        xw = xc @ T[:3, :3].T + T[:3, 3]
        seen = sum(_project(v, xw)[1].astype(int) for v in views)
        kept.append(xw[seen >= need])
        total += len(kept[-1])
    xyz = np.concatenate(kept)[:n_points] if kept else np.zeros((0, 3))
    sums, counts = np.zeros((2, len(xyz), 3)), np.zeros((2, len(xyz)))
    for v in views:
        (col, row), ok = _project(v, xyz)
        arr, colour = load_view_image(v)
        sums[int(colour), ok] += arr[row[ok], col[ok]]
        counts[int(colour), ok] += 1
    rgb = _mean_colour(sums, counts)
    return PointCloud(xyz, rgb, np.full(len(xyz), SAMPLED_CONFIDENCE, np.float32))


def colour_by_projection(xyz: np.ndarray, views: Sequence[PointView]) -> tuple[np.ndarray, np.ndarray]:
    """Mean colour [N, 3] uint8 of world points xyz [N, 3] over the colour views whose image they
    project into (in front of the camera, inside the image; occlusion is not modelled), and
    whether any view saw each point [N]."""
    sums, counts = np.zeros((len(xyz), 3)), np.zeros(len(xyz))
    for v in views:
        arr, colour = load_view_image(v)
        if not colour:
            continue
        (col, row), ok = _project(v, xyz)
        sums[ok] += arr[row[ok], col[ok]]
        counts[ok] += 1
    mean = sums / np.maximum(counts, 1)[:, None]
    return np.clip(np.round(mean), 0, 255).astype(np.uint8), counts > 0


def _project(v: PointView, xw: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """Pixel (column, row) indices of world points xw [N, 3] in ``v`` and whether it sees them [N]."""
    xc = xw @ v.camera_from_world[:3, :3].T + v.camera_from_world[:3, 3]
    z = xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (xc @ v.K.T)[:, :2] / z[:, None]
    ok = (z > 1e-9) & (uv[:, 0] >= 0) & (uv[:, 0] < v.width) & (uv[:, 1] >= 0) & (uv[:, 1] < v.height)
    uv = np.floor(np.where(ok[:, None], uv, 0)).astype(int)
    return (uv[:, 0].clip(0, v.width - 1), uv[:, 1].clip(0, v.height - 1)), ok


def initial_points(
    views: Sequence[PointView],
    work_dir: str | Path,
    seed: int = 0,
    min_points: int = 50,
    max_points: int = 200_000,
    n_sampled: int = 20_000,
) -> tuple[PointCloud, dict[str, Any]]:
    """Triangulated points, or ``n_sampled`` common-view samples when fewer than ``min_points``
    triangulate. Report: method ("triangulated" | "sampled"), n_points, reason (why it fell back,
    else None), seconds, and triangulate's counts."""
    t0 = time.perf_counter()
    rep: dict[str, Any] = {}
    pc = triangulate(views, work_dir, seed=seed, max_points=max_points, min_points=min_points, report=rep)
    if pc is None:
        log.warning("triangulation gave no usable points (%s); sampling the common view", rep["reason"])
        pc = sample_common_view(views, n_sampled, seed)
        rep["method"] = "sampled"
    else:
        rep["method"] = "triangulated"
    rep.update(n_points=len(pc), seconds=round(time.perf_counter() - t0, 3))
    return pc, rep
