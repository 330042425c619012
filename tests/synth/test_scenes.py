"""Scene presets: the random ``clutter`` and ``clutter-fine`` presets (E2V training data)."""

from __future__ import annotations

import numpy as np

from asyncevgs.synth.scenes import CLUTTER_TEXTURES, build_preset
from asyncevgs.synth.trajectory import look_at


def _params(seed: int) -> np.ndarray:
    return np.asarray(build_preset("clutter", seed).geometry.params)


def test_clutter_is_a_function_of_the_seed():
    np.testing.assert_array_equal(_params(3), _params(3))
    a, b = build_preset("clutter", 3), build_preset("clutter", 4)
    assert not np.array_equal(_params(3), _params(4))
    assert a.path_start != b.path_start and a.target != b.target


def test_clutter_layouts_vary_and_avoid_the_held_out_pictures():
    counts, textures = set(), set()
    for seed in range(12):
        p = build_preset("clutter", seed)
        counts.add(len(p.geometry.kind))
        textures.update(p.textures)
    assert len(counts) >= 4  # the number of primitives changes, not only their jitter
    assert textures <= set(CLUTTER_TEXTURES) and len(textures) >= 10
    assert not textures & {"chelsea", "gravel"}  # the planar E2V generator's held-out pictures


def test_clutter_sweep_sees_the_scene():
    W, H = 40, 24
    K = np.array([[35.0, 0, W / 2], [0, 35.0, H / 2], [0, 0, 1]])
    for seed in range(6):
        p = build_preset("clutter", seed)
        r = p.renderer(16, seed)
        for c in (p.path_start, p.path_end):
            rgb, depth = r.render(K, look_at(np.array(c), np.array(p.target)), W, H, ss=1)
            assert (depth > 0).mean() > 0.5, (seed, c)
            assert np.isfinite(rgb).all() and rgb.std() > 0.01


def test_clutter_fine_is_the_clutter_room_plus_fine_structure():
    kinds = set()
    for seed in range(12):
        plain, fine = build_preset("clutter", seed), build_preset("clutter-fine", seed)
        n = len(plain.geometry.kind)
        # the room is the plain preset's of the same seed (drawn first, from the same stream) ...
        np.testing.assert_array_equal(np.asarray(fine.geometry.params)[:n], _params(seed))
        assert (fine.path_start, fine.path_end, fine.target) == (plain.path_start, plain.path_end, plain.target)
        # ... with at least one rack, grid or slatted screen after it, many small primitives
        assert len(fine.geometry.kind) > n
        kinds.add(len(fine.geometry.kind) - n)
        assert set(fine.textures) <= set(CLUTTER_TEXTURES) and not set(fine.textures) & {"chelsea", "gravel"}
    assert len(kinds) >= 6 and max(kinds) >= 20
    np.testing.assert_array_equal(
        np.asarray(build_preset("clutter-fine", 5).geometry.params), np.asarray(build_preset("clutter-fine", 5).geometry.params)
    )
