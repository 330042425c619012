"""The numba CPU path against the dense reference (conftest.py) and the pure-torch path."""

from __future__ import annotations

import pytest
import torch

from asyncevgs.render import rasterization

from .conftest import INPUTS, dense_render, make_scene


def _render(s: dict, **kw):
    args = {k: s[k] for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "width", "height")}
    return rasterization(**args, backgrounds=s["backgrounds"], **kw)


def _grads(s: dict, outputs, seed: int = 7) -> dict:
    """Gradients of a random linear functional of (colours, alphas) w.r.t. every input."""
    g = torch.Generator().manual_seed(seed)
    loss = sum((o * torch.randn(o.shape, generator=g, dtype=torch.float64).to(o.dtype)).sum() for o in outputs)
    leaves = [s[k] for k in INPUTS]
    return dict(zip(INPUTS, torch.autograd.grad(loss, leaves, allow_unused=True)))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("antialiased", [False, True])
def test_matches_dense_reference_float64(seed: int, antialiased: bool) -> None:
    s = make_scene(seed, n=40, n_cameras=2)
    mode = "antialiased" if antialiased else "classic"
    col, alp, _ = _render(s, rasterize_mode=mode)
    rc, ra = dense_render(
        *(s[k] for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks")),
        s["width"],
        s["height"],
        backgrounds=s["backgrounds"],
        antialiased=antialiased,
    )
    assert col.shape == (2, 30, 40, 3) and alp.shape == (2, 30, 40, 1)
    assert float(alp.detach().max()) > 0.5  # the scene is not empty
    torch.testing.assert_close(col, rc, atol=1e-5, rtol=0)
    torch.testing.assert_close(alp, ra, atol=1e-5, rtol=0)
    ours = _grads(s, (col, alp))
    ref = _grads(s, (rc, ra))
    for k in INPUTS:
        err = (ours[k] - ref[k]).norm() / ref[k].norm().clamp_min(1e-12)
        assert err < 1e-6, (k, float(err))


@pytest.mark.parametrize("mode", ["RGB", "D", "ED", "RGB+D", "RGB+ED"])
def test_render_modes_match_torch_backend(mode: str) -> None:
    outs = {}
    for backend in ("numba", "torch"):
        s = make_scene(3, n=30, n_cameras=2)
        col, alp, _ = _render(s, render_mode=mode, backend=backend)
        outs[backend] = (col, alp, _grads(s, (col, alp)))
    (c0, a0, g0), (c1, a1, g1) = outs["numba"], outs["torch"]
    want_d = {"RGB": 3, "D": 1, "ED": 1, "RGB+D": 4, "RGB+ED": 4}[mode]
    assert c0.shape == (2, 30, 40, want_d)
    torch.testing.assert_close(c0, c1, atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(a0, a1, atol=1e-9, rtol=1e-9)
    for k in INPUTS:
        if g1[k] is None:
            assert g0[k] is None or float(g0[k].abs().max()) == 0.0
            continue
        torch.testing.assert_close(g0[k], g1[k], atol=1e-9, rtol=1e-7)


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_sh_colours_match_torch_backend(degree: int) -> None:
    outs = {}
    for backend in ("numba", "torch"):
        s = make_scene(4, n=30, n_cameras=2, sh=3)
        col, alp, _ = _render(s, sh_degree=degree, backend=backend)
        outs[backend] = (col, _grads(s, (col, alp)))
    torch.testing.assert_close(outs["numba"][0], outs["torch"][0], atol=1e-9, rtol=1e-9)
    for k in INPUTS:
        torch.testing.assert_close(outs["numba"][1][k], outs["torch"][1][k], atol=1e-9, rtol=1e-7)
    if degree < 3:  # coefficients beyond the degree get no gradient
        assert float(outs["numba"][1]["colors"][:, (degree + 1) ** 2 :].abs().max()) == 0.0


def test_float32_close_to_float64() -> None:
    """float32 kernels (polynomial exp) stay within 1e-4 of the float64 result."""
    s64 = make_scene(5, n=200, n_cameras=1, width=64, height=48)
    s32 = make_scene(5, n=200, n_cameras=1, width=64, height=48, dtype=torch.float32)
    c64, a64, _ = _render(s64)
    c32, a32, _ = _render(s32)
    assert c32.dtype == torch.float32
    torch.testing.assert_close(c32.double(), c64, atol=1e-4, rtol=0)
    torch.testing.assert_close(a32.double(), a64, atol=1e-4, rtol=0)
    g64, g32 = _grads(s64, (c64, a64)), _grads(s32, (c32, a32))
    for k in INPUTS:
        err = (g32[k].double() - g64[k]).norm() / g64[k].norm()
        assert err < 1e-3, (k, float(err))


def test_edge_cases_behind_outside_degenerate(dense) -> None:
    s = make_scene(6, n=12, n_cameras=1)
    with torch.no_grad():
        s["means"][0] = torch.tensor([0.0, 0.0, -2.0])  # behind the camera
        s["means"][1] = torch.tensor([0.0, 0.0, 0.005])  # closer than the near plane
        s["means"][2] = torch.tensor([40.0, 0.0, 2.0])  # far outside the image
        s["means"][3] = torch.tensor([0.0, -30.0, 2.0])
        s["scales"][4] = torch.tensor([0.2, 0.1, 0.0])  # flat
        s["scales"][5] = torch.tensor([0.0, 0.0, 0.0])  # a point: eps2d alone sets its footprint
        s["opacities"][6] = 0.001  # below 1/255: invisible
        s["means"][7] = torch.tensor([0.05, 0.02, 0.3])  # huge on screen, near the fov clamp
    col, alp, meta = _render(s)
    radii = meta["radii"][0]
    assert (radii[[0, 1, 2, 3, 6]] == 0).all()
    assert (radii[[4, 5, 7]] > 0).all()
    rc, ra = dense(
        *(s[k] for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks")),
        s["width"],
        s["height"],
        backgrounds=s["backgrounds"],
    )
    torch.testing.assert_close(col, rc, atol=1e-5, rtol=0)
    g = _grads(s, (col, alp))
    for k in INPUTS:
        assert torch.isfinite(g[k]).all(), k
    assert float(g["means"][[0, 1, 2, 3, 6]].abs().max()) == 0.0


def test_empty_scene_gives_background() -> None:
    s = make_scene(7, n=5, n_cameras=2)
    with torch.no_grad():
        s["means"][:, 2] = -1.0
    col, alp, _ = _render(s)
    assert float(alp.detach().abs().max()) == 0.0
    torch.testing.assert_close(col, s["backgrounds"][:, None, None, :].expand_as(col).detach())
    g = _grads(s, (col, alp))
    assert float(g["means"].abs().max()) == 0.0
    assert float(g["backgrounds"].abs().max()) > 0.0


def test_deterministic_float32() -> None:
    results = []
    for _ in range(2):
        s = make_scene(8, n=3000, n_cameras=2, width=160, height=96, dtype=torch.float32)
        col, alp, _ = _render(s)
        g = _grads(s, (col, alp))
        results.append([col, alp] + [g[k] for k in INPUTS])
    for a, b in zip(*results):
        assert torch.equal(a, b)


def test_same_bytes_for_any_thread_count() -> None:
    """Tiles are dealt to workers round robin and gradients reduced in a fixed order: one thread
    and all threads give identical bytes (images, absgrad and every input gradient)."""
    import numba

    def run() -> list:
        s = make_scene(11, n=2000, n_cameras=2, width=96, height=64, dtype=torch.float32)
        col, alp, meta = _render(s, absgrad=True)
        g = _grads(s, (col, alp))
        return [col, alp, meta["means2d"].absgrad] + [g[k] for k in INPUTS]

    n = numba.get_num_threads()
    many = run()
    numba.set_num_threads(1)
    try:
        one = run()
    finally:
        numba.set_num_threads(n)
    for a, b in zip(many, one):
        assert a.detach().numpy().tobytes() == b.detach().numpy().tobytes()


def test_odd_tile_size_and_image_size() -> None:
    outs = []
    for backend, ts in (("numba", 8), ("numba", 16), ("numba", 12), ("torch", 16)):  # 12: not a multiple of 8
        s = make_scene(9, n=40, n_cameras=1, width=37, height=23)
        col, alp, _ = _render(s, tile_size=ts, backend=backend)
        outs.append((col, _grads(s, (col, alp))))
    for col, g in outs[1:]:
        torch.testing.assert_close(col, outs[0][0], atol=1e-10, rtol=0)
        for k in INPUTS:
            torch.testing.assert_close(g[k], outs[0][1][k], atol=1e-9, rtol=1e-7)


def test_elongated_gaussians_tile_culling(dense) -> None:
    """Thin rotated Gaussians stress the per-tile ellipse culling: nothing may be lost."""
    s = make_scene(10, n=25, n_cameras=2, width=64, height=40)
    with torch.no_grad():
        g = torch.Generator().manual_seed(3)
        s["scales"][:] = torch.tensor([0.4, 0.006, 0.006], dtype=torch.float64) * torch.exp(
            0.3 * torch.randn(25, 3, generator=g, dtype=torch.float64)
        )
        s["opacities"][:] = 0.02 + 0.97 * torch.rand(25, generator=g, dtype=torch.float64)
    col, alp, meta = _render(s)
    rc, ra = dense(
        *(s[k] for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks")),
        s["width"],
        s["height"],
        backgrounds=s["backgrounds"],
    )
    torch.testing.assert_close(col, rc, atol=1e-5, rtol=0)
    torch.testing.assert_close(alp, ra, atol=1e-5, rtol=0)
    # the culling really is tighter than gsplat's tile rectangles here
    r = meta["radii"].double()
    m2 = meta["means2d"].detach()
    lim = torch.tensor([4.0, 3.0], dtype=torch.float64)  # tiles across, down (64x40, 16 px)
    hi = torch.minimum(torch.ceil((m2 + r) / 16).clamp(min=0), lim)
    lo = torch.minimum(torch.floor((m2 - r) / 16).clamp(min=0), lim)
    boxes = (hi - lo).clamp(min=0).prod(-1) * (r > 0).all(-1)
    assert int(meta["tiles_per_gauss"].sum()) < int(boxes.sum())


def test_radix_depth_order_matches_stable_argsort() -> None:
    """The float32 binning sorts depths with a radix sort: same order as numpy's stable argsort."""
    import numpy as np

    from asyncevgs.render import kernels_bin as kb

    rng = np.random.default_rng(0)
    C, N = 3, 4000
    d = (rng.normal(size=(C, N)) * 10).astype(np.float32)
    d[:, ::7] = d[:, 3:4]  # ties
    d[0, :50], d[0, 50:100], d[1, :10] = 0.0, -0.0, np.float32(1e-40)  # signed zeros, subnormals
    counts = (rng.random(C * N) < 0.7).astype(np.int32)
    order = kb.depth_order(d.reshape(-1).view(np.uint32), counts, C, N)
    ref = []
    for c in range(C):
        vis = np.flatnonzero(counts[c * N : (c + 1) * N])
        ref.append(c * N + vis[np.argsort(d[c, vis], kind="stable")])
    assert np.array_equal(order, np.concatenate(ref))
