"""E2V training sequences from 3D-simulator scenes (``asyncevgs.e2v.training.data3d``) and training on them."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from asyncevgs.e2v.training import data3d
from asyncevgs.e2v.training.data3d import (
    SceneSetConfig,
    load_scene_stream,
    make_scene_dataset,
    scene_noise,
    scene_threshold,
    stream_sequences,
)
from asyncevgs.e2v.voxel import events_to_voxel
from asyncevgs.errors import InputError

TINY = SceneSetConfig(width=24, height=16, duration_s=0.05, gt_hz=200.0, seq_windows=4, texture_size=32)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return data3d.simulate_scene(3, TINY, tmp_path_factory.mktemp("s3d") / "clutter_3")


def test_noise_and_threshold_per_seed():
    assert [scene_noise(s, TINY) for s in range(4)] == ["clean", "realistic", "clean", "realistic"]
    cs = [scene_threshold(s, SceneSetConfig()) for s in range(200)]
    assert cs == [scene_threshold(s, SceneSetConfig()) for s in range(200)]
    assert 0.16 < np.mean(cs) < 0.20 and 0.02 < np.std(cs) < 0.04 and min(cs) >= 0.08


def test_scene_is_simulated_with_the_drawn_threshold_and_noise(scene):
    meta = json.loads((scene / "scene.json").read_text())
    assert meta["event_camera"]["contrast_threshold"] == pytest.approx(scene_threshold(3, TINY))
    assert meta["preset"] == "clutter"
    s = load_scene_stream(scene)
    assert s.gt.shape == (10, 16, 24) and s.gt.dtype == np.float32 and 0 <= s.gt.min() and s.gt.max() <= 1
    assert np.all(np.diff(s.times_us) > 0) and len(s.events) > 0


def test_windows_are_the_gt_intervals_and_the_filters_carry_history(scene):
    s = load_scene_stream(scene)
    x, gt = stream_sequences(s, 5, (1.0, 10.0), 4)
    assert x.shape == (2, 4, 7, 16, 24) and x.dtype == np.float16 and gt.shape == (2, 4, 16, 24)
    np.testing.assert_array_equal(gt.reshape(8, 16, 24), s.gt[:8])  # the remainder (2 frames) is dropped
    ev = s.events
    a, b = np.searchsorted(ev.t, s.times_us[[4, 5]], side="right")  # window 5 = sequence 1, window 1: events in (t_4, t_5]
    np.testing.assert_array_equal(x[1, 1, :5], events_to_voxel(ev[int(a) : int(b)], 5, 24, 16).astype(np.float16))
    # the second sequence starts with filter states that hold the first one's events: a filter started
    # at its first window would give other states
    from asyncevgs.e2v.inputs import ModelInput

    a0, a1 = np.searchsorted(ev.t, s.times_us[[3, 4]], side="right")
    fresh = ModelInput(5, (1.0, 10.0), 24, 16, int(ev.t[int(a0)])).array(ev[int(a0) : int(a1)], int(s.times_us[4]))
    np.testing.assert_array_equal(x[1, 0, :5], fresh[:5].astype(np.float16))
    assert np.abs(x[1, 0, 5:].astype(np.float32) - fresh[5:]).max() > 0.1
    plain, _ = stream_sequences(s, 5, (), 4)
    assert plain.shape[2] == 5
    with pytest.raises(InputError, match="fewer than seq_windows"):
        stream_sequences(s, 5, (), 11)


def test_dataset_cache_is_reused(tmp_path, monkeypatch):
    x1, g1 = make_scene_dataset([0, 1], TINY, 5, (1.0, 10.0), progress=False, cache_dir=tmp_path)
    assert x1.shape == (4, 4, 7, 16, 24) and sorted(p.name for p in tmp_path.iterdir()) == [
        data3d.scene_key(0, TINY),
        data3d.scene_key(1, TINY),
    ]
    assert data3d.scene_key(0, TINY).startswith("clutter_0_clean_") and data3d.scene_key(1, TINY).startswith(
        "clutter_1_realistic_"
    )
    # another simulation setting gets other folders; another sequence length shares them
    assert data3d.scene_key(0, TINY) != data3d.scene_key(0, replace(TINY, gt_hz=100.0))
    assert data3d.scene_key(0, TINY) == data3d.scene_key(0, replace(TINY, seq_windows=2))

    def no_sim(*a, **k):
        raise AssertionError("simulated again")

    monkeypatch.setattr(data3d, "simulate_scene", no_sim)
    x2, g2 = make_scene_dataset([0, 1], TINY, 5, (1.0, 10.0), progress=False, cache_dir=tmp_path)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(g1, g2)


def test_dataset_without_cache_matches_the_cached_one(tmp_path):
    x1, g1 = make_scene_dataset([2], TINY, 5, (1.0,), progress=False, cache_dir=tmp_path)
    x2, g2 = make_scene_dataset([2], TINY, 5, (1.0,), progress=False)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(g1, g2)


def test_not_a_scene_folder(tmp_path):
    with pytest.raises(InputError, match="not a simulated scene folder"):
        load_scene_stream(tmp_path)
    with pytest.raises(InputError, match="unknown scene preset 'nope'"):
        make_scene_dataset([0, 1], replace(TINY, preset="nope"), workers=2)
    with pytest.raises(InputError, match="unknown noise preset"):
        make_scene_dataset([0], replace(TINY, noise="loud"))  # type: ignore[arg-type]


def test_train_on_3d_scenes(tmp_path):
    from asyncevgs.e2v.training.presets import PRESETS
    from asyncevgs.e2v.training.train import train

    log = train(PRESETS["smoke-3d"], tmp_path / "a", progress=False, scene_cache=tmp_path / "cache")
    assert np.isfinite(log["val"][-1]["ssim"]) and (tmp_path / "a" / "model.pt").exists()
    assert len(list((tmp_path / "cache").iterdir())) == 3  # 2 training + 1 validation scenes
    again = train(PRESETS["smoke-3d"], tmp_path / "b", progress=False, scene_cache=tmp_path / "cache")
    assert again["val"][-1] == {**log["val"][-1], "elapsed_s": again["val"][-1]["elapsed_s"], "cpu_s": again["val"][-1]["cpu_s"]}


def test_3d_training_needs_scene_counts(tmp_path):
    import dataclasses

    from asyncevgs.e2v.training.presets import PRESETS
    from asyncevgs.e2v.training.train import train

    with pytest.raises(InputError, match="train_scenes and val_scenes"):
        train(dataclasses.replace(PRESETS["smoke-3d"], val_scenes=0), tmp_path, progress=False)
    with pytest.raises(InputError, match="planar generator"):
        train(PRESETS["smoke"], tmp_path, progress=False, scene_cache=tmp_path / "c")


def test_worker_processes_give_the_same_arrays():
    serial = make_scene_dataset([0, 1], TINY, 5, (1.0,), progress=False, workers=1)
    pooled = make_scene_dataset([0, 1], TINY, 5, (1.0,), progress=False, workers=2)
    for a, b in zip(serial, pooled):
        np.testing.assert_array_equal(a, b)
