"""Structure from motion over RGB and event frames with pycolmap (CPU): one database, chosen pairs.

A :class:`Workspace` holds one COLMAP database over every image of both cameras (one camera model
per sensor), with SIFT features extracted once. Callers choose which image pairs to match
(:meth:`Workspace.match`, geometric verification included) and which images to map
(:meth:`Workspace.map`, COLMAP's incremental mapper). :meth:`Workspace.localize` registers further
images against a map by PnP (LO-RANSAC + refinement) over their verified matches with mapped
images: the 2D-3D correspondences are the matches that land on a mapped keypoint with a 3D point.

Intrinsics: where a camera's ``K`` is known (scene.json, after a calibration) it is a fixed PINHOLE
camera; where it is not, a SIMPLE_PINHOLE camera with COLMAP's prior focal length (1.2 x the larger
side) whose focal length the mapper refines. COLMAP's loop detection needs a vocabulary tree file,
which cannot be fetched here: video pairs come from :func:`sequential_pairs` instead.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.poses.ply import PointCloud
from asyncevgs.poses.points import (
    _colmap_options,
    _quiet_colmap,
    cloud_from_reconstruction,
    db_write_camera,
    db_write_image,
    load_view_image,
)

log = logging.getLogger(__name__)


@dataclass
class SfmImage:
    """One image for SfM. name: unique, e.g. ``rgb/000003`` or ``event/000012``; camera: "rgb" |
    "event" (one COLMAP camera per sensor)."""

    name: str
    path: Path
    camera: str
    width: int
    height: int

    @property
    def image_path(self) -> Path:  # what points.load_view_image reads
        return Path(self.path)


@dataclass
class Map:
    """A reconstruction: camera_from_world [4, 4] per registered image name, the intrinsics used
    per camera ([3, 3], refined where they were not given), 3D points [P, 3] with their mean
    reprojection error [P] and, per registered image, (keypoint index [m], point row [m])."""

    poses: dict[str, np.ndarray]
    K: dict[str, np.ndarray]
    xyz: np.ndarray
    error: np.ndarray
    observations: dict[str, tuple[np.ndarray, np.ndarray]]
    track_length: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


def sequential_pairs(names: Sequence[str], overlap: int = 10, quadratic: bool = True) -> list[tuple[str, str]]:
    """Pairs of a video sequence: each image with its ``overlap`` successors and, with
    ``quadratic``, with the successors at distances 2^k (as COLMAP's sequential matcher)."""
    pairs: list[tuple[str, str]] = []
    n = len(names)
    for i in range(n):
        steps = set(range(1, overlap + 1))
        if quadratic:
            steps |= {2**k for k in range(overlap)}
        pairs += [(names[i], names[i + s]) for s in sorted(steps) if i + s < n]
    return pairs


class Workspace:
    """A COLMAP database over ``images`` in ``work_dir`` (replaced), features extracted at once.

    K: known intrinsics per camera ("rgb" / "event" -> [3, 3]) or None to estimate them.
    """

    def __init__(
        self,
        images: Sequence[SfmImage],
        work_dir: str | Path,
        K: dict[str, np.ndarray | None],
        seed: int = 0,
        max_features: int = 4096,
    ):
        import pycolmap
        from PIL import Image

        if len({im.name for im in images}) != len(images):
            raise InputError("image names must be unique")
        self.images = list(images)
        self.by_name = {im.name: im for im in self.images}
        self.seed = seed
        self.root = Path(work_dir) / "sfm"
        shutil.rmtree(self.root, ignore_errors=True)
        self.img_dir, self.db_path = self.root / "images", self.root / "database.db"
        self.img_dir.mkdir(parents=True)
        self.opt = _colmap_options(seed)
        self.opt["extraction"].sift.max_num_features = max_features
        self.K_given = {c: (None if k is None else np.asarray(k, np.float64)) for c, k in K.items()}
        self.timing: dict[str, float] = {}
        files: list[str] = []
        self.has_colour: list[bool] = []
        for im in self.images:  # normalised 8-bit copies under the image name (+ .png)
            arr, colour = load_view_image(im)
            f = self.img_dir / f"{im.name}.png"
            f.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(arr if colour else arr[..., 0]).save(f)
            files.append(f"{im.name}.png")
            self.has_colour.append(colour)
        self.files = files
        self.cam_ids = self._write_database(files)
        t0 = time.perf_counter()
        with _quiet_colmap():
            pycolmap.extract_features(
                self.db_path,
                self.img_dir,
                image_names=files,
                extraction_options=self.opt["extraction"],
                device=pycolmap.Device.cpu,
            )
        self.timing["extract_s"] = round(time.perf_counter() - t0, 3)
        self.image_id = {im.name: i + 1 for i, im in enumerate(self.images)}
        self._matched: set[tuple[str, str]] = set()
        self.guided: dict[tuple[str, str], np.ndarray] = {}  # (a, b) -> keypoint index pairs [m, 2]
        self._features: dict[str, tuple[Any, Any]] = {}
        self._matcher: Any = None

    def _write_database(self, files: list[str]) -> dict[str, int]:
        import pycolmap

        db = pycolmap.Database.open(self.db_path)
        cam_ids: dict[str, int] = {}
        try:
            for i, (im, f) in enumerate(zip(self.images, files)):
                if im.camera not in cam_ids:
                    K = self.K_given.get(im.camera)
                    if K is not None:
                        cam = pycolmap.Camera(
                            model="PINHOLE", width=im.width, height=im.height, params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
                        )
                    else:
                        f0 = 1.2 * max(im.width, im.height)
                        cam = pycolmap.Camera(
                            model="SIMPLE_PINHOLE", width=im.width, height=im.height, params=[f0, im.width / 2, im.height / 2]
                        )
                        cam.has_prior_focal_length = False
                    cam_ids[im.camera] = db_write_camera(db, cam)
                db_write_image(db, f, cam_ids[im.camera], i + 1)
        finally:
            db.close()
        return cam_ids

    def match(self, pairs: Sequence[tuple[str, str]]) -> int:
        """Match and verify ``pairs`` (names) not matched before; returns how many were new."""
        import pycolmap

        new = []
        for a, b in pairs:
            key = (a, b) if a < b else (b, a)
            if a != b and key not in self._matched:
                self._matched.add(key)
                new.append(key)
        if not new:
            return 0
        pair_file = self.root / "pairs.txt"
        pair_file.write_text("".join(f"{a}.png {b}.png\n" for a, b in new))
        t0 = time.perf_counter()
        with _quiet_colmap():
            pycolmap.match_image_pairs(
                self.db_path,
                matching_options=self.opt["matching"],
                pairing_options=pycolmap.ImportedPairingOptions(match_list_path=str(pair_file)),
                verification_options=self.opt["verification"],
                device=pycolmap.Device.cpu,
            )
        self.timing["match_s"] = round(self.timing.get("match_s", 0.0) + time.perf_counter() - t0, 3)
        self.timing["pairs"] = self.timing.get("pairs", 0) + len(new)
        return len(new)

    def _feature(self, name: str) -> tuple[Any, Any]:
        import pycolmap

        if name not in self._features:
            db = pycolmap.Database.open(self.db_path)
            try:
                kp = db.read_keypoints(self.image_id[name])
                desc = db.read_descriptors(self.image_id[name])
            finally:
                db.close()
            self._features[name] = (
                pycolmap.FeatureKeypoints([pycolmap.FeatureKeypoint(x=float(r[0]), y=float(r[1])) for r in kp]),
                desc,
            )
        return self._features[name]

    def match_guided(
        self, a: str, b: str, T_a: np.ndarray, T_b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray, max_error_px: float = 6.0
    ) -> int:
        """Guided matching of images a and b under their predicted cameras (camera_from_world
        [4, 4], K [3, 3]): descriptor matches are sought only near each keypoint's epipolar line
        (COLMAP's guided matcher, ``max_error_px``). Weak descriptors, as on blurred frames, then
        still match. The matches are kept for :meth:`correspondences`; returns their count."""
        import pycolmap

        if self._matcher is None:
            with _quiet_colmap():
                self._matcher = pycolmap.FeatureMatcher.create(self.opt["matching"], pycolmap.Device.cpu)
        rel = T_b @ np.linalg.inv(T_a)  # cam_b_from_cam_a
        R, t = rel[:3, :3], rel[:3, 3]
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        E = tx @ R
        tvg = pycolmap.TwoViewGeometry()
        tvg.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
        tvg.cam2_from_cam1 = pycolmap.Rigid3d(rel[:3, :4])
        tvg.E = E
        tvg.F = np.linalg.inv(K_b).T @ E @ np.linalg.inv(K_a)
        (ka, da), (kb, db_) = self._feature(a), self._feature(b)
        cams = []
        for K, name in ((K_a, a), (K_b, b)):
            im = self.by_name[name]
            cams.append(
                pycolmap.Camera(model="PINHOLE", width=im.width, height=im.height, params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
            )
        with _quiet_colmap():
            self._matcher.match_guided(max_error_px, ka, da, cams[0], kb, db_, cams[1], tvg)
        m = np.asarray(tvg.inlier_matches, np.int64).reshape(-1, 2)
        self.guided[(a, b)] = m
        return len(m)

    def inlier_counts(self, a: str, names: Sequence[str]) -> np.ndarray:
        """Verified inlier matches between image ``a`` and each of ``names`` (0 where unmatched)."""
        import pycolmap

        db = pycolmap.Database.open(self.db_path)
        try:
            ia = self.image_id[a]
            return np.array(
                [
                    len(db.read_two_view_geometry(ia, self.image_id[b]).inlier_matches)
                    if db.exists_two_view_geometry(ia, self.image_id[b])
                    else 0
                    for b in names
                ]
            )
        finally:
            db.close()

    def map(self, names: Sequence[str], min_model_size: int = 3, good_fraction: float = 0.8) -> Map | None:
        """Incremental mapping of ``names`` (matched pairs among them); the largest model, or None.

        The mapper runs on one thread: with two, COLMAP's incremental mapper is not deterministic
        (the same database gave a 58-image model in one run and a 2-image one in the next). Where
        the largest model holds under ``good_fraction`` of the images (a poor initial pair), it is
        tried again with a smaller initial triangulation angle, and the largest model kept."""
        import pycolmap

        out = self.root / "sparse"
        pl = self.opt["pipeline"]
        pl.image_names = [f"{n}.png" for n in names]
        pl.min_model_size = min_model_size
        pl.multiple_models = True
        pl.num_threads = pl.mapper.num_threads = 1
        given = [c for c, k in self.K_given.items() if k is not None]
        pl.ba_refine_focal_length = not given or len(given) < len(self.cam_ids)
        pl.ba_refine_principal_point = False
        pl.ba_refine_extra_params = False
        pl.triangulation.ignore_two_view_tracks = True
        best, attempts, default_angle = None, [], pl.mapper.init_min_tri_angle
        for angle in (default_angle, default_angle / 2, default_angle / 4):
            pl.mapper.init_min_tri_angle = angle
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            t0 = time.perf_counter()
            with _quiet_colmap():
                try:
                    models = pycolmap.incremental_mapping(self.db_path, self.img_dir, out, options=pl)
                except (RuntimeError, ValueError) as e:
                    log.warning("COLMAP mapping failed: %s", e)
                    models = {}
            self.timing["map_s"] = round(self.timing.get("map_s", 0.0) + time.perf_counter() - t0, 3)
            n = max((r.num_reg_images() for r in models.values()), default=0)
            attempts.append({"init_min_tri_angle": angle, "registered": n})
            if n and (best is None or n > best.num_reg_images()):
                best = max(models.values(), key=lambda r: r.num_reg_images())
            if n >= good_fraction * len(names):
                break
        pl.mapper.init_min_tri_angle = default_angle
        if best is None:
            return None
        m = self._to_map(best)
        m.info.update(mapper="incremental", attempts=attempts)
        return m

    def map_global(self, names: Sequence[str], min_model_size: int = 3) -> Map | None:
        """Global SfM (GLOMAP in COLMAP: rotation averaging, global positioning, bundle adjustment)
        of ``names``; the largest model, or None. One thread, seeded: deterministic.

        On a sweep of event frames it is far less prone to drift than the incremental mapper:
        on room's GT event frames it gave 0.12 % centre and 0.10 deg rotation error where the
        incremental one bent the trajectory (2.0 %, 1.6 deg) with the same matches."""
        import pycolmap

        out = self.root / "global"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir()
        go = pycolmap.GlobalPipelineOptions()
        go.image_names = [f"{n}.png" for n in names]
        go.min_model_size = min_model_size
        go.num_threads = go.mapper.num_threads = 1
        go.random_seed = go.mapper.random_seed = self.seed
        go.mapper.global_positioning.use_gpu = False
        go.mapper.global_positioning.random_seed = self.seed
        go.mapper.rotation_averaging.random_seed = self.seed
        ba = go.mapper.bundle_adjustment
        ba.refine_focal_length = any(k is None for k in self.K_given.values())
        ba.refine_extra_params = False
        ba.refine_principal_point = False
        t0 = time.perf_counter()
        with _quiet_colmap():
            try:
                models = pycolmap.global_mapping(self.db_path, self.img_dir, out, go)
            except (RuntimeError, ValueError) as e:
                log.warning("COLMAP global mapping failed: %s", e)
                models = {}
        self.timing["map_s"] = round(self.timing.get("map_s", 0.0) + time.perf_counter() - t0, 3)
        if not models:
            return None
        m = self._to_map(max(models.values(), key=lambda r: r.num_reg_images()))
        m.info["mapper"] = "global"
        return m

    def _to_map(self, rec: Any) -> Map:
        cam_name = {cid: c for c, cid in self.cam_ids.items()}
        pids = sorted(rec.points3D.keys())
        row = {p: i for i, p in enumerate(pids)}
        xyz = np.array([rec.points3D[p].xyz for p in pids], np.float64).reshape(-1, 3)
        err = np.array([rec.points3D[p].error for p in pids], np.float64)
        tl = np.array([rec.points3D[p].track.length() for p in pids], np.int64)
        poses, obs, K = {}, {}, {}
        for iid in rec.reg_image_ids():
            img = rec.images[iid]
            name = img.name[: -len(".png")]
            T = np.eye(4)
            T[:3, :4] = img.cam_from_world().matrix()
            poses[name] = T
            idx = np.array(img.get_observation_point2D_idxs(), np.int64)
            obs[name] = (idx, np.array([row[img.points2D[i].point3D_id] for i in idx], np.int64))
        for cid, cam in rec.cameras.items():
            K[cam_name[cid]] = np.asarray(cam.calibration_matrix(), np.float64)
        return Map(poses, K, xyz, err, obs, tl, {"n_models": 1, "mean_reproj_px": float(rec.compute_mean_reprojection_error())})

    def keypoints(self, name: str) -> np.ndarray:
        """Keypoint positions [n, 2] (pixels, centres at i + 0.5) of an image."""
        import pycolmap

        db = pycolmap.Database.open(self.db_path)
        try:
            return np.asarray(db.read_keypoints(self.image_id[name]), np.float64)[:, :2]
        finally:
            db.close()

    def correspondences(self, name: str, m: Map) -> tuple[np.ndarray, np.ndarray]:
        """2D-3D correspondences of ``name`` through its verified matches with the map's images:
        (keypoint xy [k, 2], point xyz [k, 3]); a keypoint matched to several points keeps the one
        most images agree on."""
        import pycolmap

        db = pycolmap.Database.open(self.db_path)
        votes: dict[int, dict[int, int]] = {}
        try:
            ia = self.image_id[name]
            for other, (kp_idx, prow) in m.observations.items():
                ib = self.image_id[other]
                if (name, other) in self.guided:
                    inl = self.guided[(name, other)]
                elif db.exists_two_view_geometry(ia, ib):
                    # oriented as asked (COLMAP inverts a pair stored the other way round)
                    inl = np.asarray(db.read_two_view_geometry(ia, ib).inlier_matches, np.int64).reshape(-1, 2)
                else:
                    continue
                if len(inl) == 0:
                    continue
                lookup = dict(zip(kp_idx.tolist(), prow.tolist()))
                for ka, kb in inl:
                    p = lookup.get(int(kb))
                    if p is not None:
                        d = votes.setdefault(int(ka), {})
                        d[p] = d.get(p, 0) + 1
            kps = np.asarray(db.read_keypoints(ia), np.float64)[:, :2]
        finally:
            db.close()
        ka = np.array(sorted(votes), np.int64)
        pr = np.array([max(votes[k].items(), key=lambda kv: (kv[1], -kv[0]))[0] for k in ka], np.int64)
        if len(ka) == 0:
            return np.zeros((0, 2)), np.zeros((0, 3))
        return kps[ka], m.xyz[pr]

    def localize(
        self, name: str, m: Map, K: np.ndarray, min_inliers: int = 15, max_error_px: float = 8.0
    ) -> tuple[np.ndarray, dict[str, Any]] | None:
        """camera_from_world [4, 4] of image ``name`` by PnP against ``m`` with intrinsics ``K``,
        and a report (n_correspondences, n_inliers, reproj_px); None below ``min_inliers``."""
        import pycolmap

        im = self.by_name[name]
        xy, X = self.correspondences(name, m)
        info: dict[str, Any] = {"n_correspondences": len(xy)}
        if len(xy) < max(min_inliers, 4):
            return None
        cam = pycolmap.Camera(model="PINHOLE", width=im.width, height=im.height, params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        est = pycolmap.AbsolutePoseEstimationOptions()
        est.ransac.max_error = max_error_px
        est.ransac.random_seed = self.seed
        res = pycolmap.estimate_and_refine_absolute_pose(xy, X, cam, est)
        if res is None or int(res["num_inliers"]) < min_inliers:
            info["n_inliers"] = 0 if res is None else int(res["num_inliers"])
            return None
        T = np.eye(4)
        T[:3, :4] = res["cam_from_world"].matrix()
        mask = np.asarray(res["inlier_mask"], bool)
        xc = X[mask] @ T[:3, :3].T + T[:3, 3]
        uv = (xc @ K.T)[:, :2] / xc[:, 2:3]
        info.update(n_inliers=int(mask.sum()), reproj_px=float(np.median(np.linalg.norm(uv - xy[mask], axis=1))))
        return T, info

    def triangulate(
        self,
        poses: dict[str, np.ndarray],
        K: dict[str, np.ndarray],
        max_points: int = 200_000,
        report: dict[str, Any] | None = None,
    ) -> PointCloud | None:
        """Points triangulated from the matches already made, with the images of ``poses``
        (camera_from_world [4, 4] per name) and the intrinsics ``K`` (per camera) held fixed;
        confidence and colours as in :mod:`asyncevgs.poses.points`. None when COLMAP fails."""
        import pycolmap

        rep = report if report is not None else {}
        out = self.root / "triangulated"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir()
        rec = pycolmap.Reconstruction()
        db = pycolmap.Database.open(self.db_path)
        try:  # the database's cameras become the final intrinsics (the triangulator checks they agree)
            for cam_name, cid in self.cam_ids.items():
                if cam_name not in K:
                    continue  # a camera with no posed image
                im = next(i for i in self.images if i.camera == cam_name)
                k = K[cam_name]
                cam = pycolmap.Camera(
                    model="PINHOLE", width=im.width, height=im.height, params=[k[0, 0], k[1, 1], k[0, 2], k[1, 2]], camera_id=cid
                )
                db.update_camera(cam)
                rec.add_camera_with_trivial_rig(cam)
        finally:
            db.close()
        for name, T in poses.items():
            iid = self.image_id[name]
            rec.add_image_with_trivial_frame(
                pycolmap.Image(name=self.files[iid - 1], camera_id=self.cam_ids[self.by_name[name].camera], image_id=iid),
                pycolmap.Rigid3d(np.asarray(T, np.float64)[:3, :4]),
            )
        pl = self.opt["pipeline"]
        pl.triangulation.ignore_two_view_tracks = False
        t0 = time.perf_counter()
        with _quiet_colmap():
            try:
                rec = pycolmap.triangulate_points(
                    rec, self.db_path, self.img_dir, out, clear_points=True, options=pl, refine_intrinsics=False
                )
            except (RuntimeError, ValueError) as e:
                rep["reason"] = f"COLMAP failed: {e}"
                return None
        self.timing["triangulate_s"] = round(time.perf_counter() - t0, 3)
        rep["n_triangulated"] = rec.num_points3D()
        if rec.num_points3D() == 0:
            rep["reason"] = "no point triangulated"
            return None
        mask: list[np.ndarray] = []
        pc = cloud_from_reconstruction(rec, self.img_dir, self.files, self.has_colour, max_points, rep, mask)
        self.seen_in_colour = mask[0]
        return pc
