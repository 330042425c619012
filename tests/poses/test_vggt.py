"""The vggt backend without the vggt package: preprocessing geometry, K between resolutions, and the
conversion of VGGT-shaped outputs of known geometry (cameras looking at a tilted textured plane;
depth rendered analytically at network resolution) into cameras.json entries and points. A tiny
fake ``vggt`` package in sys.modules proves ``run_vggt``'s wiring, checkpoint loading included."""

from __future__ import annotations

import builtins
import fractions
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from scipy.spatial.transform import Rotation

from asyncevgs.errors import InputError
from asyncevgs.poses.vggt import (
    CHECKPOINT_ENV,
    Transform,
    VggtInput,
    network_to_original_K,
    original_to_network_K,
    preprocess,
    run_vggt,
    unproject_depth,
    vggt_outputs_to_frames,
)

N = np.array([0.1, -0.15, 1.0]) / np.linalg.norm([0.1, -0.15, 1.0])  # plane N . X = D
D = 4.0
K_RGB = np.array([[260.0, 0, 160], [0, 260.0, 90], [0, 0, 1]])  # 320 x 180
K_EVT = np.array([[300.0, 0, 173], [0, 300.0, 130], [0, 0, 1]])  # 346 x 260


def look_at(c, target=(0.0, 0.0, D)) -> np.ndarray:
    z = np.asarray(target) - c
    z /= np.linalg.norm(z)
    x = np.cross((0.0, 1.0, 0.0), z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z])
    T[:3, 3] = -T[:3, :3] @ c
    return T


# name, camera, width, height, K, camera_from_world
CAMS = [
    ("rgb/0", "rgb", 320, 180, K_RGB, np.eye(4)),
    ("evt/0", "event", 346, 260, K_EVT, look_at(np.array([0.3, 0.1, 0.2]))),
    ("rgb/1", "rgb", 320, 180, K_RGB, look_at(np.array([-0.4, -0.1, 0.1]), (0.2, 0.1, D))),
    ("evt/1", "event", 346, 260, K_EVT, look_at(np.array([0.5, -0.3, -0.2]), (-0.1, 0.0, D))),
]


def texture(X: np.ndarray) -> np.ndarray:
    """Colour in [0, 1] [..., 3] at world points X [..., 3]: smooth, with red != green almost everywhere."""
    ph = np.array([0.0, 1.7, 3.1])
    return 0.5 + 0.4 * np.sin(3 * X[..., :1] + ph) * np.cos(2 * X[..., 1:2] - ph)


def plane_hits(K: np.ndarray, T: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """z-depth [h, w] and world points [h, w, 3] where pixel centres' rays meet the plane."""
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T @ T[:3, :3]  # world directions, z_cam = 1
    c = -T[:3, :3].T @ T[:3, 3]
    s = (D - N @ c) / (d @ N)
    return s, c + s[..., None] * d


def inputs_of(cams=CAMS, folder: Path | None = None) -> list[VggtInput]:
    return [
        VggtInput(
            n,
            (folder or Path("/nonexistent")) / f"{k}.png",
            cam,
            w,
            h,
            file=f"{n}.png",
            t_us=1000 * k if cam == "event" else None,
        )
        for k, (n, cam, w, h, _, _) in enumerate(cams)
    ]


def synthetic_outputs(cams=CAMS, seed=0):
    """What VGGT would output for ``cams`` (after ``preprocess`` in crop mode), padding pixels garbage;
    and the true world point of every network pixel [S, H', W', 3]."""
    _, tfs = preprocess([np.zeros((h, w, 3), np.uint8) for _, _, w, h, _, _ in cams])
    H, W = tfs[0].net_height, tfs[0].net_width
    rng = np.random.default_rng(seed)
    ext, intr, depth, X = [], [], [], []
    img = np.zeros((len(cams), 3, H, W))
    for k, ((_, cam, w, h, K, T), t) in enumerate(zip(cams, tfs)):
        Kn = original_to_network_K(K, t)
        dk, xk = plane_hits(Kn, T, W, H)
        col = texture(xk)  # event frames too: their points must come out gray all the same
        valid = t.valid_mask()
        dk[~valid], col[~valid] = 1000.0, 1.0  # padding: white, absurd depth
        ext.append(T[:3]), intr.append(Kn), depth.append(dk), X.append(xk)
        img[k] = col.transpose(2, 0, 1)
    conf = rng.uniform(1.0, 30.0, (len(cams), H, W))
    conf[~np.stack([t.valid_mask() for t in tfs])] = 1e6  # would win every ranking if not masked
    return {
        "extrinsic": np.stack(ext),
        "intrinsic": np.stack(intr),
        "depth": np.stack(depth),
        "depth_conf": conf,
        "images_net": img,
        "transforms": tfs,
    }, np.stack(X)


# ---------------------------------------------------------------- preprocessing and K


def test_preprocess_shapes_and_mixed_aspects():
    rgb, evt = np.zeros((180, 320, 3), np.uint8), np.zeros((260, 346), np.uint8)
    x, (t,) = preprocess([rgb])
    assert x.shape == (1, 3, 294, 518) and x.dtype == torch.float32
    assert (t.scale_x, t.scale_y, t.offset_x, t.offset_y) == (518 / 320, 294 / 180, 0.0, 0.0)
    x, (tr, te) = preprocess([rgb, evt])  # one size per batch: the 16:9 frame padded to the 4:3 height
    assert x.shape == (2, 3, 392, 518) and x.shape[-1] % 14 == 0 and x.shape[-2] % 14 == 0
    assert (tr.offset_y, te.offset_y) == (49.0, 0.0) and tr.valid_mask().sum() == 294 * 518
    assert torch.all(x[0, :, :49] == 1.0) and torch.all(x[0, :, 49:343] == 0.0) and torch.all(x[1] == 0.0)
    x, (tp,) = preprocess([np.zeros((600, 300, 3), np.uint8)])  # portrait: 518 x 1036, centre-cropped
    assert x.shape == (1, 3, 518, 518) and tp.offset_y == -259.0
    x, (tp,) = preprocess([evt], mode="pad")
    assert x.shape == (1, 3, 518, 518) and (tp.offset_x, tp.offset_y) == (0.0, 63.0)
    gray = np.random.default_rng(0).integers(0, 256, (260, 346), dtype=np.uint8)
    x, _ = preprocess([gray])
    assert torch.equal(x[0, 0], x[0, 1]) and torch.equal(x[0, 0], x[0, 2])
    with pytest.raises(InputError, match="crop"):
        preprocess([rgb], mode="squash")


@pytest.mark.parametrize("mode", ["crop", "pad"])
def test_preprocess_geometry_matches_transform(mode):
    """A ramp image (value = pixel index) lands where the Transform says, in crop and pad mode."""
    h, w = 120, 200
    j, i = np.meshgrid(np.arange(w), np.arange(h))
    img = np.stack([j, 2 * i, np.zeros_like(i)], -1).astype(np.uint8)
    x, (t,) = preprocess([img], mode)
    uv = t.to_original(np.stack(np.meshgrid(np.arange(t.net_width) + 0.5, np.arange(t.net_height) + 0.5), -1))
    inner = (uv[..., 0] > 3) & (uv[..., 0] < w - 3) & (uv[..., 1] > 3) & (uv[..., 1] < h - 3)
    assert inner.sum() > 0.8 * (w * h * t.scale_x * t.scale_y)
    got = x[0].numpy() * 255
    np.testing.assert_allclose(got[0][inner], (uv[..., 0] - 0.5)[inner], atol=0.6)
    np.testing.assert_allclose(got[1][inner], 2 * (uv[..., 1] - 0.5)[inner], atol=0.6)


def test_K_between_resolutions_agrees_with_projection():
    rng = np.random.default_rng(1)
    K = np.array([[310.0, 0, 171.3], [0, 305.0, 128.9], [0, 0, 1]])
    for t in (
        Transform(518 / 346, 392 / 260, 0.0, 63.0, 346, 260, 518, 518),
        Transform(518 / 300, 1036 / 600, 0.0, -259.0, 300, 600, 518, 518),
    ):
        Kn = original_to_network_K(K, t)
        np.testing.assert_allclose(network_to_original_K(Kn, t), K, atol=1e-12)
        Xc = np.c_[rng.uniform(-1, 1, (50, 2)), rng.uniform(2, 5, 50)]
        uv, uvn = (Xc @ K.T)[:, :2] / Xc[:, 2:], (Xc @ Kn.T)[:, :2] / Xc[:, 2:]
        np.testing.assert_allclose(t.to_original(uvn), uv, atol=1e-9)
        np.testing.assert_allclose(uv * [t.scale_x, t.scale_y] + [t.offset_x, t.offset_y], uvn, atol=1e-9)
    # the original image's centre maps to the network image's centre (VGGT's principal point)
    t = preprocess([np.zeros((180, 320, 3), np.uint8), np.zeros((260, 346), np.uint8)])[1][0]
    np.testing.assert_allclose(t.to_original([[259.0, 196.0]]), [[160.0, 90.0]])


# ---------------------------------------------------------------- outputs -> frames and points


def test_outputs_recover_cameras_and_points_of_known_geometry():
    out, X = synthetic_outputs()
    inputs, rep = inputs_of(), {}
    frames, pc = vggt_outputs_to_frames(**out, inputs=inputs, max_points=10**7, report=rep)
    for f, (name, cam, w, h, K, T), inp in zip(frames, CAMS, inputs):
        assert (f["name"], f["camera"], f["width"], f["height"], f["file"]) == (name, cam, w, h, f"{name}.png")
        np.testing.assert_allclose(f["K"], K, atol=1e-9)
        np.testing.assert_allclose(f["camera_from_world"], T, atol=1e-12)
        assert f.get("t_us") == inp.t_us
    valid = np.stack([t.valid_mask() for t in out["transforms"]])
    assert rep["n_valid_pixels"] == valid.sum() == 2 * 294 * 518 + 2 * 392 * 518
    assert abs(len(pc) / valid.sum() - 0.5) < 0.005  # the 50 % percentile keeps half
    assert np.abs(pc.xyz @ N - D).max() < 1e-9  # on the plane, none from the padding
    keep = valid & (out["depth_conf"] >= rep["conf_threshold"])
    np.testing.assert_allclose(pc.xyz, X[keep], atol=1e-9)
    np.testing.assert_allclose(pc.confidence, 1 - 1 / out["depth_conf"][keep], atol=1e-6)
    assert pc.confidence.min() >= 0 and pc.confidence.max() <= 1
    gray = (pc.rgb[:, 0] == pc.rgb[:, 1]) & (pc.rgb[:, 1] == pc.rgb[:, 2])
    is_evt = np.array([c[1] == "event" for c in CAMS])[:, None, None].repeat(keep.shape[1], 1).repeat(keep.shape[2], 2)
    np.testing.assert_array_equal(gray, is_evt[keep])  # event frames' points gray, RGB ones coloured
    want = texture(pc.xyz)
    want[gray] = want[gray].mean(-1, keepdims=True)
    assert np.abs(pc.rgb.astype(float) - np.round(want * 255)).max() <= 1


def test_unproject_depth_inverts_projection():
    T = CAMS[1][5]
    depth, X = plane_hits(K_EVT, T, 346, 260)
    np.testing.assert_allclose(unproject_depth(depth, K_EVT, T[:3]), X, atol=1e-12)
    xc = X @ T[:3, :3].T + T[:3, 3]
    uv = (xc @ K_EVT.T)[..., :2] / xc[..., 2:]
    np.testing.assert_allclose(uv[10, 20], [20.5, 10.5], atol=1e-9)  # pixel centres at i + 0.5


def test_max_points_keeps_the_most_confident_deterministically():
    out, _ = synthetic_outputs()
    _, full = vggt_outputs_to_frames(**out, inputs=inputs_of(), max_points=10**7)
    _, few = vggt_outputs_to_frames(**out, inputs=inputs_of(), max_points=1000)
    _, again = vggt_outputs_to_frames(**out, inputs=inputs_of(), max_points=1000)
    assert len(few) == 1000 and np.array_equal(few.xyz, again.xyz)
    assert few.confidence.min() >= np.sort(full.confidence)[-1000]
    _, all_px = vggt_outputs_to_frames(**out, inputs=inputs_of(), conf_percentile=0, max_points=10**7)
    assert len(all_px) == 2 * 294 * 518 + 2 * 392 * 518


# ---------------------------------------------------------------- errors and run_vggt with a fake package


def fake_vggt(monkeypatch, outputs=None, seen=None):
    """Install a stub ``vggt`` package: VGGT (one parameter ``w``) returns ``outputs`` as the official
    model shapes them ([1, S, ...]); pose_encoding_to_extri_intri decodes (T, quat xyzw, fov_h, fov_w)."""
    seen = {} if seen is None else seen

    class VGGT(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(3))

        def forward(self, images):
            seen.update(images=images, w=self.w.detach().clone(), grad=torch.is_grad_enabled())
            o = outputs
            enc = []
            for T, Kn in zip(o["extrinsic"], o["intrinsic"]):
                fov_h, fov_w = 2 * np.arctan(images.shape[-2] / 2 / Kn[1, 1]), 2 * np.arctan(images.shape[-1] / 2 / Kn[0, 0])
                enc.append(np.r_[T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_quat(), fov_h, fov_w])

            def f(a):
                return torch.as_tensor(np.asarray(a), dtype=torch.float32)[None]

            return {
                "pose_enc": f(enc),
                "depth": f(o["depth"])[..., None],
                "depth_conf": f(o["depth_conf"]),
                "world_points": f(np.zeros(o["depth"].shape + (3,))),
                "world_points_conf": f(o["depth_conf"]),
                "images": images[None],
            }

    def pose_encoding_to_extri_intri(
        pose_encoding,
        image_size_hw=None,
        min_focal_length=0.1,
        max_focal_length=10,
        pose_encoding_type="absT_quaR_FoV",
        build_intrinsics=True,
    ):
        seen["image_size_hw"] = tuple(image_size_hw)
        H, W = image_size_hw
        e = pose_encoding.double()
        R = torch.as_tensor(Rotation.from_quat(e[0, :, 3:7].numpy()).as_matrix())[None]
        K = torch.zeros(e.shape[:2] + (3, 3), dtype=torch.float64)
        K[..., 0, 0], K[..., 1, 1] = W / 2 / torch.tan(e[..., 8] / 2), H / 2 / torch.tan(e[..., 7] / 2)
        K[..., 0, 2], K[..., 1, 2], K[..., 2, 2] = W / 2, H / 2, 1.0
        return torch.cat([R, e[..., :3, None]], -1), K

    mods = {n: types.ModuleType(n) for n in ("vggt", "vggt.models", "vggt.models.vggt", "vggt.utils", "vggt.utils.pose_enc")}
    mods["vggt.models.vggt"].VGGT = VGGT
    mods["vggt.utils.pose_enc"].pose_encoding_to_extri_intri = pose_encoding_to_extri_intri
    for n, m in mods.items():
        monkeypatch.setitem(sys.modules, n, m)
    return seen


def block_import(monkeypatch, missing="vggt"):
    real = builtins.__import__

    def fake(name, *a, **k):
        if name == "vggt" or name.startswith("vggt."):
            raise ModuleNotFoundError(f"No module named {missing!r}", name=missing)
        return real(name, *a, **k)

    for n in [n for n in sys.modules if n == "vggt" or n.startswith("vggt.")]:
        monkeypatch.delitem(sys.modules, n)
    monkeypatch.setattr(builtins, "__import__", fake)


def test_missing_package_is_one_line_with_install_hint(monkeypatch, tmp_path):
    block_import(monkeypatch)
    with pytest.raises(InputError) as e:
        run_vggt(inputs_of(), checkpoint=tmp_path / "model.pt")
    msg = str(e.value)
    assert "\n" not in msg and "pip install git+https://github.com/facebookresearch/vggt" in msg
    assert "pip install -e" in msg and CHECKPOINT_ENV in msg and "--vggt-checkpoint" in msg
    block_import(monkeypatch, missing="einops")  # installed, but a dependency of it is not
    with pytest.raises(InputError, match="einops") as e:
        run_vggt(inputs_of(), checkpoint=tmp_path / "model.pt")
    assert "\n" not in str(e.value)


def test_checkpoint_errors_name_the_path(monkeypatch, tmp_path):
    fake_vggt(monkeypatch)
    monkeypatch.delenv(CHECKPOINT_ENV, raising=False)
    cases = {tmp_path / "nope.pt": "not found", tmp_path: "no model.pt"}
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    cases[tmp_path / "bad.pt"] = "unreadable"

    torch.save({"w": fractions.Fraction(1, 3)}, tmp_path / "evil.pt")  # weights_only refuses arbitrary objects
    cases[tmp_path / "evil.pt"] = "unreadable"
    torch.save({"other": torch.zeros(2)}, tmp_path / "wrong.pt")
    cases[tmp_path / "wrong.pt"] = "does not fit"
    for path, why in cases.items():
        with pytest.raises(InputError, match=why) as e:
            run_vggt(inputs_of(), checkpoint=path)
        assert str(path) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(InputError, match=r"--vggt-checkpoint or \$ASYNCEVGS_VGGT_CHECKPOINT"):
        run_vggt(inputs_of(), checkpoint=None)


def write_images(folder: Path, cams=CAMS) -> None:
    rng = np.random.default_rng(0)
    for k, (_, cam, w, h, _, _) in enumerate(cams):
        a = rng.integers(0, 256, (h, w) if cam == "event" else (h, w, 3), dtype=np.uint8)
        Image.fromarray(a).save(folder / f"{k}.png")


def test_run_vggt_end_to_end_with_a_fake_package(monkeypatch, tmp_path):
    out, _ = synthetic_outputs()
    seen = fake_vggt(monkeypatch, out)
    write_images(tmp_path)
    (tmp_path / "ckpt").mkdir()
    torch.save({"w": torch.tensor([1.0, 2.0, 3.0])}, tmp_path / "ckpt" / "model.pt")
    monkeypatch.setenv(CHECKPOINT_ENV, str(tmp_path / "ckpt"))  # a folder holding model.pt
    loads = []
    real_load = torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **k: loads.append(k) or real_load(*a, **k))
    rep = {}
    frames, pc = run_vggt(inputs_of(folder=tmp_path), max_points=10**7, report=rep)
    assert loads and all(k.get("weights_only") is True for k in loads)
    assert torch.equal(seen["w"], torch.tensor([1.0, 2.0, 3.0])) and seen["grad"] is False
    assert seen["images"].shape == (4, 3, 392, 518) and seen["image_size_hw"] == (392, 518)
    for f, (_, _, _, _, K, T) in zip(frames, CAMS):
        np.testing.assert_allclose(f["K"], K, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(f["camera_from_world"], T, atol=1e-5)
    assert np.abs(pc.xyz @ N - D).max() < 1e-4 and abs(len(pc) / rep["n_valid_pixels"] - 0.5) < 0.01
    assert rep["n_frames_used"] == 4 and rep["network_size"] == [518, 392] and rep["dtype"] == "float32"


def test_max_frames_errors_or_subsamples(monkeypatch, tmp_path):
    cams = [CAMS[k % 4] for k in range(5)]
    cams = [(f"f{k}",) + c[1:] for k, c in enumerate(cams)]
    out, _ = synthetic_outputs([cams[0], cams[2], cams[4]])
    fake_vggt(monkeypatch, out)
    write_images(tmp_path, cams)
    torch.save({"w": torch.zeros(3)}, tmp_path / "model.pt")
    with pytest.raises(InputError, match="max_frames=3") as e:
        run_vggt(inputs_of(cams, tmp_path), tmp_path / "model.pt", max_frames=3)
    assert "\n" not in str(e.value)
    rep = {}
    frames, _ = run_vggt(inputs_of(cams, tmp_path), tmp_path / "model.pt", max_frames=3, subsample=True, report=rep)
    assert [f["name"] for f in frames] == ["f0", "f2", "f4"] and rep["dropped"] == ["f1", "f3"]
