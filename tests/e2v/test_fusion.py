"""Filter fusion of the clean network: the brightness fit, the agreement weight, the blend, and its use in ``e2v run``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from asyncevgs.e2v.fusion import FusionConfig, correlation, fuse, fusion_weights
from asyncevgs.e2v.metrics import affine_fit
from asyncevgs.errors import InputError, ShapeError


def fit_to(src: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return affine_fit(torch.from_numpy(src.astype(np.float64)), torch.from_numpy(ref.astype(np.float64))).numpy()


def _frames(seed: int = 0, shape: tuple[int, ...] = (3, 12, 16)) -> np.ndarray:
    return np.random.default_rng(seed).random(shape).astype(np.float32)


def test_the_brightness_fit_ignores_the_filters_scale() -> None:
    """fuse maps the filter frame with the evaluation's fit (``metrics.affine_fit``): scale, offset and
    sign of the filter do not matter, and a filter that saw no events maps to the network's mean."""
    src, ref = _frames(0), _frames(1)
    base = fit_to(src, ref)
    np.testing.assert_allclose(fit_to(3.0 * src - 2.0, ref), base, atol=1e-9)
    np.testing.assert_allclose(fit_to(-0.5 * src + 1.0, ref), base, atol=1e-9)  # a sign flip is fitted away too
    np.testing.assert_allclose(base.mean(axis=(1, 2)), ref.mean(axis=(1, 2)), atol=1e-9)
    np.testing.assert_allclose(
        fit_to(np.ones_like(src), ref), np.broadcast_to(ref.mean(axis=(1, 2), keepdims=True), ref.shape), atol=1e-9
    )


def test_correlation_matches_numpy_and_is_zero_for_a_constant_frame() -> None:
    a, b = _frames(2), _frames(3)
    want = [np.corrcoef(x.ravel(), y.ravel())[0, 1] for x, y in zip(a, b)]
    np.testing.assert_allclose(correlation(a, b), want, atol=1e-12)
    assert correlation(a[0], np.zeros_like(a[0])) == 0.0


def test_fuse_trusts_an_agreeing_filter_and_ignores_a_contrary_one() -> None:
    net, other = _frames(4), _frames(5)
    np.testing.assert_allclose(fuse(net, 2.0 * net + 0.1, 0.3), net, atol=1e-6)  # same picture: nothing changes
    np.testing.assert_allclose(fuse(net, -net, 0.3), net, atol=1e-6)  # anti-correlated: weight 0
    np.testing.assert_allclose(fuse(net, other, 0.0), net, atol=1e-6)
    w = fusion_weights(net, other, 0.3)
    assert w.shape == (3,) and np.all(w >= 0) and np.all(w <= 0.3)
    mix = 0.8 * net + 0.2 * other
    r = correlation(net, mix)
    np.testing.assert_allclose(fusion_weights(net, mix, 0.3), 0.3 * r**2)
    want = (1 - 0.3 * r[:, None, None] ** 2) * net + 0.3 * r[:, None, None] ** 2 * fit_to(mix, net)
    np.testing.assert_allclose(fuse(net, mix, 0.3), want, atol=1e-6)


def test_fusion_rejects_bad_settings_and_shapes() -> None:
    with pytest.raises(InputError, match="weight"):
        fuse(_frames(), _frames(1), 1.5)
    with pytest.raises(ShapeError):
        fuse(_frames(), _frames(1, (3, 12, 15)), 0.3)
    with pytest.raises(ShapeError):
        correlation(np.zeros(5), np.zeros(5))
    for bad in (FusionConfig(weight=-0.1), FusionConfig(cutoff_hz=float("nan")), FusionConfig(contrast=0.0)):
        with pytest.raises(InputError):
            bad.check()


def _filter_frames(meta: dict, cutoff_hz: float, contrast: float) -> dict[int, np.ndarray]:
    """The fusion filter's image at the end of each written window of an ``e2v run`` (its frames.json),
    the stream cut again by ``voxel.iter_windows`` as the run cuts it."""
    from asyncevgs.e2v.hpf import HighPassFilter
    from asyncevgs.e2v.voxel import WindowSpec, iter_windows
    from asyncevgs.events import open_events

    W, H = meta["width"], meta["height"]
    keep = {e["window"] for e in meta["frames"]}
    with open_events(meta["events"], W, H) as rd:
        t_first = int(next(c for c in rd.chunks() if len(c)).t[0])
        f = HighPassFilter(W, H, cutoff_hz, contrast, t_init=t_first)
        out = {}
        for k, (win, _, t1) in enumerate(
            iter_windows(rd.chunks(), WindowSpec("count", meta["windows"]["events_per_window"]), W, H, t_start=t_first)
        ):
            f.update(win)
            if k in keep:
                out[k] = f.display(t1)
    return out


def test_e2v_run_blends_the_filter_into_the_clean_network_only(tmp_path) -> None:
    """``frames.json`` records the fusion for the clean network (at the scene's threshold); ``--clean-fusion
    0`` and the general network write none. The streamed blend equals ``fuse`` of the unblended frames
    and the 0.5 Hz filter's image at each window's end (to the PNGs' 8-bit rounding)."""
    from PIL import Image

    from asyncevgs.cli import main
    from asyncevgs.scene import load_scene

    root = tmp_path / "room"
    args = [
        "simulate",
        "--preset",
        "room",
        "--width",
        "48",
        "--height",
        "27",
        "--duration",
        "0.3",
        "--seed",
        "7101",
        "--noise",
        "clean",
    ]
    assert main([*args, "--out", str(root), "--quiet"]) == 0
    # --balance off: _filter_frames rebuilds the fused filter from the raw events (test_balance covers the weights)
    base = ["e2v", "run", str(root), "--no-preprocess", "--balance", "off"]
    runs = {"fused": ["--network", "clean", "--no-clean-flips"], "plain": ["--network", "clean", "--no-clean-flips", "--clean-fusion", "0"],
            "general": ["--network", "general"]}  # fmt: skip
    meta = {}
    for name, extra in runs.items():
        assert main([*base, "--out", str(tmp_path / name), *extra]) == 0
        meta[name] = json.loads((tmp_path / name / "frames.json").read_text())
    threshold = load_scene(root).contrast_threshold
    assert threshold is not None
    defaults = FusionConfig()  # the CLI's --clean-fusion default must match the library's
    assert meta["fused"]["fusion"] == {
        "weight": defaults.weight,
        "cutoff_hz": defaults.cutoff_hz,
        "contrast": pytest.approx(threshold),
    }
    assert defaults.weight == 0.3 and defaults.cutoff_hz == 0.5
    assert meta["plain"]["fusion"] is None and meta["general"]["fusion"] is None

    def png(name: str) -> np.ndarray:
        return np.stack([np.asarray(Image.open(tmp_path / name / e["file"]), np.float64) for e in meta[name]["frames"]])

    fused, plain = png("fused"), png("plain")
    assert fused.shape == plain.shape and np.abs(fused - plain).mean() > 0.2
    filt = _filter_frames(meta["fused"], defaults.cutoff_hz, threshold)
    want = np.stack(
        [np.clip(fuse(p / 255.0, filt[e["window"]], defaults.weight), 0, 1) * 255 for p, e in zip(plain, meta["fused"]["frames"])]
    )
    assert np.abs(fused - want).max() <= 1.5 and np.abs(fused - want).mean() < 0.5  # a 1 Hz filter or weight 0.2: max >= 12
    assert main([*base, "--out", str(tmp_path / "bad"), "--clean-fusion", "2"]) == 1
    assert not (tmp_path / "bad").exists()
