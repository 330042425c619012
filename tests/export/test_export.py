"""``asyncevgs export``: each format read back by a reader the project did not write (plyfile, pycolmap,
PyAV) or converted back, and compared with the run's own parameters and cameras."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from asyncevgs.cli import main
from asyncevgs.errors import InputError
from asyncevgs.export.flythrough import smooth_path
from asyncevgs.export.formats import ExportConfig, export_run
from asyncevgs.export.nerfstudio import camera_from_world, frames_of_transforms, transform_matrix
from asyncevgs.train import checkpoint as ckpt

# the reference implementation's save_ply (gaussian-splatting, scene/gaussian_model.py): construct_list_of_attributes
INRIA = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    + [f"f_rest_{i}" for i in range(45)]
    + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
)


def _cameras(run: Path) -> list[dict]:
    return json.loads((run / "cameras.json").read_text())


def test_ply_is_the_inria_layout_with_the_same_parameters(trained_toy_run: Path, tmp_path: Path) -> None:
    from plyfile import PlyData

    out = tmp_path / "splats.ply"
    assert main(["export", str(trained_toy_run), "--format", "ply", "--out", str(out)]) == 0
    ply = PlyData.read(str(out))
    assert ply.text is False and ply.byte_order == "<"
    v = ply["vertex"]
    assert [p.name for p in v.properties] == INRIA and all(p.val_dtype in ("f4", "float32") for p in v.properties)
    p = {k: t.numpy() for k, t in ckpt.load(trained_toy_run / "splats.ckpt")["params"].items()}
    n, k = p["shN"].shape[:2]  # SH degree 1: 3 rest coefficients per channel, zero-padded to 15
    assert len(v.data) == n and k == 3
    col = lambda *names: np.stack([v[m] for m in names], axis=1)  # noqa: E731
    assert np.array_equal(col("x", "y", "z"), p["means"]) and not col("nx", "ny", "nz").any()
    assert np.array_equal(col("f_dc_0", "f_dc_1", "f_dc_2"), p["sh0"][:, 0])
    rest = col(*[f"f_rest_{i}" for i in range(45)]).reshape(n, 3, 15)  # INRIA: channel-major
    assert np.array_equal(rest[:, :, :k], p["shN"].transpose(0, 2, 1)) and not rest[:, :, k:].any()
    assert np.array_equal(v["opacity"], p["opacities"])
    assert np.array_equal(col("scale_0", "scale_1", "scale_2"), p["scales"])
    assert np.array_equal(col("rot_0", "rot_1", "rot_2", "rot_3"), p["quats"])
    assert main(["export", str(trained_toy_run), "--format", "ply", "--out", str(out)]) == 1  # no --overwrite


def test_colmap_text_model_reads_back_in_pycolmap_with_the_same_poses(trained_toy_run: Path, toy, tmp_path: Path) -> None:
    import pycolmap

    res = export_run(trained_toy_run, "colmap", tmp_path / "sparse")
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse"))
    cams = _cameras(trained_toy_run)
    assert rec.num_reg_images() == len(cams) == res["images"] and rec.num_points3D() == res["points"]
    by_name = {im.name: im for im in rec.images.values()}
    for f in cams:
        im = by_name[f["file"]]
        assert np.allclose(im.cam_from_world().matrix(), np.asarray(f["camera_from_world"])[:3], atol=1e-9)
        assert np.allclose(im.camera.calibration_matrix(), f["K"]) and (im.camera.width, im.camera.height) == (
            toy.W,
            toy.H,
        )
    assert len(rec.cameras) == 1  # the toy's cameras share one K
    means = ckpt.load(trained_toy_run / "splats.ckpt")["params"]["means"].double().numpy()
    xyz = np.array([rec.points3D[i].xyz for i in sorted(rec.points3D)])
    assert np.allclose(xyz, means, atol=1e-6)
    # a point in front of a camera projects where our pinhole convention puts it
    f = cams[0]
    T, K = np.asarray(f["camera_from_world"]), np.asarray(f["K"])
    X = means[0]
    xc = T[:3, :3] @ X + T[:3, 3]
    assert np.allclose(by_name[f["file"]].project_point(X), (K @ xc)[:2] / xc[2], atol=1e-6)


def test_nerfstudio_transforms_round_trip_and_opengl_axes(trained_toy_run: Path, toy_scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "ns"
    assert export_run(trained_toy_run, "nerfstudio", out)["frames"] == 6
    obj = json.loads((out / "transforms.json").read_text())
    cams = _cameras(trained_toy_run)
    back = frames_of_transforms(obj)
    for f, b, fr in zip(cams, back, obj["frames"]):
        assert np.allclose(b["camera_from_world"], f["camera_from_world"], atol=1e-12) and np.allclose(b["K"], f["K"])
        assert (b["width"], b["height"], b["name"]) == (f["width"], f["height"], f["name"])
        assert (out / fr["file_path"]).resolve() == (toy_scene / f["file"]).resolve()  # relative to transforms.json
        # OpenGL: the camera looks down its -z, y up. The toy cameras look at (0, 0, 3) with OpenCV y down.
        c2w = np.asarray(fr["transform_matrix"])
        centre, forward, up = c2w[:3, 3], -c2w[:3, 2], c2w[:3, 1]
        target = np.array([0.0, 0.0, 3.0])
        assert np.allclose(forward, (target - centre) / np.linalg.norm(target - centre), atol=1e-9)
        R = np.asarray(f["camera_from_world"])[:3, :3]
        assert np.allclose(up, -R[1], atol=1e-12)  # OpenCV's y row points down
    T = np.asarray(cams[2]["camera_from_world"])
    assert np.allclose(camera_from_world(transform_matrix(T)), T)
    # no scene known: a clear error, or --scene
    bare = tmp_path / "bare"
    shutil.copytree(trained_toy_run, bare)
    s = json.loads((bare / "summary.json").read_text())
    s.pop("poses_dir")
    (bare / "summary.json").write_text(json.dumps(s))
    with pytest.raises(InputError, match="give --scene"):
        export_run(bare, "nerfstudio", tmp_path / "x.json")
    export_run(bare, "nerfstudio", tmp_path / "x.json", ExportConfig(scene=toy_scene))
    first = json.loads((tmp_path / "x.json").read_text())["frames"][0]["file_path"]
    assert (tmp_path / first).resolve() == (toy_scene / cams[0]["file"]).resolve()


def test_mp4_flythrough_has_the_frame_count_and_is_not_blank(trained_toy_run: Path, tmp_path: Path) -> None:
    import av

    out = tmp_path / "fly.mp4"
    assert (
        main(
            [
                "export",
                str(trained_toy_run),
                "--format",
                "mp4",
                "--out",
                str(out),
                "--num-frames",
                "17",
                "--fps",
                "10",
                "--width",
                "64",
            ]
        )
        == 0
    )
    with av.open(str(out)) as c:
        s = c.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(s)]
        assert (s.codec_context.width, s.codec_context.height) == (64, 42) and s.average_rate == 10
    assert len(frames) == 17
    for f in frames:
        assert f.std() > 10 and len(np.unique(f.reshape(-1, 3), axis=0)) > 50  # splats, not a flat background
    assert main(["export", str(trained_toy_run), "--format", "mp4", "--out", str(out), "--num-frames", "0"]) == 1


def test_smooth_path_ends_near_the_cameras_and_is_smooth(toy) -> None:
    cams = np.array(toy.cameras(9, -0.4, 0.4))
    jitter = np.array([0.0, 0.03, -0.03] * 3)
    cams[:, 1, 3] += jitter  # a shaky hand: y translation (camera frame) jumps back and forth
    path = smooth_path(cams, 50, smooth=1.5)
    assert path.shape == (50, 4, 4)
    R = path[:, :3, :3]
    assert np.allclose(R @ np.transpose(R, (0, 2, 1)), np.eye(3), atol=1e-9)
    centres = -np.einsum("nji,nj->ni", R, path[:, :3, 3])
    assert centres[0, 0] < -0.25 and centres[-1, 0] > 0.25  # runs along the sweep
    raw_centres = -np.einsum("nji,nj->ni", cams[:, :3, :3], cams[:, :3, 3])
    assert np.ptp(centres[:, 1]) < 0.5 * np.ptp(raw_centres[:, 1])  # the shake is smoothed out
    assert np.allclose(smooth_path(cams[:1], 4), cams[:1])
    # without smoothing it passes through the first and last cameras
    p0 = smooth_path(cams, 9, smooth=0)
    assert np.allclose(p0[[0, -1]], cams[[0, -1]], atol=1e-9)
