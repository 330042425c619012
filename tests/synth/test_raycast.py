"""The ray caster against closed-form references (depths, normals/shading, textures, culling, AA)."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.errors import InputError, ShapeError
from asyncevgs.synth.raycast import Geometry, Lighting, Renderer, TextureAtlas
from asyncevgs.synth.rig import intrinsics
from asyncevgs.synth.textures import TEXTURES, linear_to_srgb, make_atlas, srgb_to_linear
from asyncevgs.synth.trajectory import look_at

W, H = 40, 30


def _flat_atlas(colors: list[tuple[float, float, float]], s: int = 16) -> TextureAtlas:
    return TextureAtlas.build([np.full((s, s, 3), c, np.float32) for c in colors], [f"c{k}" for k in range(len(colors))])


def _rays(K: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference: camera centre and (unnormalised, z_cam = 1) world directions at pixel centres, [H, W, 3]."""
    j, i = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = np.stack([(j - K[0, 2]) / K[0, 0], (i - K[1, 2]) / K[1, 1], np.ones_like(j)], -1)
    R = T[:3, :3]
    return -R.T @ T[:3, 3], d @ R  # d_world = R^T d_cam


LIGHT = Lighting(direction=(0.0, 0.0, -1.0), ambient=0.25, diffuse=0.75, background=(0.0, 0.0, 0.0))


def test_plane_depth_and_shading_match_closed_form():
    g = Geometry()
    g.add_quad((-50, -50, 4.0), (100, 0, 0), (0, 100, 0), 0)  # fronto-parallel wall at z = 4
    r = Renderer(g, _flat_atlas([(0.5, 0.4, 0.2)]), LIGHT)
    K = intrinsics(W, H, 60)
    rgb, depth = r.render(K, np.eye(4), W, H, ss=1)
    np.testing.assert_allclose(depth, 4.0, rtol=1e-6)
    # normal faces the camera (-z), light towards -z: full diffuse
    np.testing.assert_allclose(rgb, np.broadcast_to([0.5, 0.4, 0.2], rgb.shape), rtol=1e-5)


def test_sphere_depth_matches_closed_form_from_a_rotated_camera():
    g = Geometry()
    c, rad = np.array([0.3, -0.2, 5.0]), 1.2
    g.add_sphere(c, rad, 0)
    r = Renderer(g, _flat_atlas([(1.0, 1.0, 1.0)]), LIGHT)
    K = intrinsics(W, H, 50)
    T = look_at(np.array([0.5, 0.1, -0.5]), c + np.array([0.2, 0.1, 0.0]))
    _, depth = r.render(K, T, W, H, ss=1)
    o, d = _rays(K, T)
    oc = o - c
    a = (d * d).sum(-1)
    b = (d * oc).sum(-1)
    disc = b * b - a * (oc @ oc - rad**2)
    t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, 0.0)
    assert (disc > 0).mean() > 0.2  # the sphere is in view
    np.testing.assert_allclose(depth, t, rtol=1e-4, atol=1e-4)


def test_box_faces_and_occlusion():
    g = Geometry()
    g.add_quad((-50, -50, 6.0), (100, 0, 0), (0, 100, 0), 0)
    g.add_box((-0.5, -0.5, 3.0), (0.5, 0.5, 4.0), 1)  # in front of the wall
    r = Renderer(g, _flat_atlas([(0.2, 0.2, 0.2), (0.9, 0.1, 0.1)]), LIGHT)
    K = intrinsics(W, H, 60)
    rgb, depth = r.render(K, np.eye(4), W, H, ss=1)
    o, d = _rays(K, np.eye(4))
    inside = (np.abs(d[..., 0] * 3.0) < 0.5) & (np.abs(d[..., 1] * 3.0) < 0.5)  # hits the front face z = 3
    assert inside.sum() > 10
    np.testing.assert_allclose(depth[inside], 3.0, rtol=1e-6)
    np.testing.assert_allclose(rgb[inside], np.broadcast_to([0.9, 0.1, 0.1], rgb[inside].shape), rtol=1e-5)
    far = (np.abs(d[..., 0] * 3.0) > 0.55) | (np.abs(d[..., 1] * 3.0) > 0.55)  # outside the silhouette
    np.testing.assert_allclose(depth[far], 6.0, rtol=1e-6)


def test_texture_coordinates_on_a_quad():
    # a 2-colour texture (left half red, right half blue) on a wall: the colour boundary is at the quad's middle
    s = 16
    tex = np.zeros((s, s, 3), np.float32)
    tex[:, : s // 2] = (1, 0, 0)
    tex[:, s // 2 :] = (0, 0, 1)
    g = Geometry()
    g.add_quad((-2.0, -2.0, 4.0), (4.0, 0, 0), (0, 4.0, 0), 0)
    r = Renderer(g, TextureAtlas.build([tex], ["halves"]), LIGHT)
    K = intrinsics(W, H, 40)
    rgb, _ = r.render(K, np.eye(4), W, H, ss=1)
    o, d = _rays(K, np.eye(4))
    x = d[..., 0] * 4.0
    left, right = x < -0.6, x > 0.6  # well away from the boundary and the bilinear wrap at the edges
    assert rgb[left][:, 0].min() > 0.7 and rgb[left][:, 2].max() < 0.3
    assert rgb[right][:, 2].min() > 0.7 and rgb[right][:, 0].max() < 0.3


def test_culling_and_adaptive_match_full_render():
    from asyncevgs.synth.scenes import build_preset

    p = build_preset("shelf", 0)
    r = p.renderer(64, 0)
    K = intrinsics(W, H, 70)
    T = look_at(np.array(p.path_start), np.array(p.target))
    a, da = r.render(K, T, W, H, ss=2)
    n = len(p.geometry.kind)
    r._screen_bboxes = lambda *args: np.tile(np.array([-1e9, 1e9, -1e9, 1e9]), (n, 1))  # no culling
    b, db = r.render(K, T, W, H, ss=2)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(da, db)
    # adaptive AA differs from the full grid only by texture filtering (same mean colour)
    c, _ = r.render(K, T, W, H, ss=2, adaptive=True)
    assert abs(float(c.mean()) - float(a.mean())) < 0.02 * float(a.mean())


def test_supersampling_antialiases_an_edge():
    g = Geometry()
    g.add_quad((0.0, -50, 4.0), (50, 0, 0), (0, 100, 0), 0)  # white half-plane x >= 0 in front of black
    r = Renderer(g, _flat_atlas([(1.0, 1.0, 1.0)]), LIGHT)
    K = intrinsics(W, H, 60, cx_off=0.25)  # edge falls inside a pixel column
    one, _ = r.render(K, np.eye(4), W, H, ss=1)
    four, _ = r.render(K, np.eye(4), W, H, ss=4)
    vals1 = np.unique(np.round(one[H // 2, :, 0], 4))
    vals4 = np.unique(np.round(four[H // 2, :, 0], 4))
    assert set(vals1) <= {0.0, 1.0} and len(vals4) == 3  # black, white and one partial pixel


def test_textures_are_linear_and_colourful():
    atlas = make_atlas(list(TEXTURES), 64, seed=0)
    assert atlas.texels.min() >= 0 and atlas.texels.max() <= 1.0 + 1e-6
    x = np.linspace(0, 1, 11, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-5)
    for k, name in enumerate(atlas.names):
        im = atlas.texels[atlas.offsets[k, 0] : atlas.offsets[k, 0] + 64 * 64 * 3].reshape(64, 64, 3)
        sat = ((im.max(-1) - im.min(-1)) / (im.max(-1) + 0.01)).mean()  # HSV-like saturation
        assert sat > 0.1, name  # every texture carries colour, gray sources are tinted


def test_bad_input():
    g = Geometry()
    with pytest.raises(InputError):
        g.add_quad((0, 0, 0), (1, 0, 0), (2, 0, 0), 0)
    with pytest.raises(InputError):
        g.add_box((0, 0, 0), (1, 0, 1), 0)
    g.add_sphere((0, 0, 3), 1.0, 0)
    r = Renderer(g, _flat_atlas([(1, 1, 1)]))
    with pytest.raises(ShapeError):
        r.render(np.eye(4), np.eye(4), 4, 4)
    with pytest.raises(InputError):
        make_atlas(["no-such-texture"], 16, 0)
