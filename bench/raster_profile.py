"""Per-stage breakdown of the CPU rasterizer at one configuration (wall and process-CPU ms, medians).

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python bench/raster_profile.py [--n 30000 --size 320x180 --repeats 15]

Stages: project fwd, colours/opacity prep, binning, compositing fwd, compositing bwd (+ reduction),
projection bwd, and the whole rasterization()+backward() step for comparison.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=30_000)
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--repeats", type=int, default=15)
    a = ap.parse_args()
    import numba
    import numpy as np
    import torch

    sys.path.insert(0, str(HERE))
    from raster_scenes import random_scene

    from asyncevgs.render import kernels_cpu as kc
    from asyncevgs.render import rasterization
    from asyncevgs.render.project import project_fused
    from asyncevgs.render.raster_ops import _consts, bin_gaussians

    w, h = (int(v) for v in a.size.split("x"))
    sc = random_scene(a.n, w, h, seed=0)
    leaves = [v for v in sc.values() if torch.is_tensor(v) and v.requires_grad]
    col, alp, meta = rasterization(**sc)
    (col.sum() + 0.5 * alp.sum()).backward()
    m2 = meta["means2d"].detach().numpy().reshape(-1, 2)
    co = meta["conics"].detach().numpy().reshape(-1, 3)
    op = meta["opacities"].detach().contiguous().numpy().reshape(-1)
    ra = meta["radii"].numpy()
    de = meta["depths"].detach().numpy()
    cl = sc["colors"].detach().numpy()
    D = cl.shape[1]
    times: dict[str, list] = {}

    def t(name, fn):
        c0, t0 = time.process_time(), time.perf_counter()
        r = fn()
        times.setdefault(name, []).append((1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0)))
        return r

    cs = _consts(np.float32)
    nw = numba.get_num_threads()
    for _ in range(a.repeats):
        b = t("bin", lambda: bin_gaussians(m2[None], co[None], op[None], ra, de, w, h, 16))
        oc = np.empty((1, h, w, D), np.float32)
        oT = np.empty((1, h, w), np.float32)
        oL = np.empty((1, h, w), np.int32)
        bg = np.zeros((1, D), np.float32)
        t(
            "raster_fwd",
            lambda: kc.raster_fwd(
                m2, co, cl, op, bg, False, b.tile_offsets, b.flat_ids, b.isect_rows, w, h, 16, cs, oc, oT, oL, nw
            ),
        )
        vc = np.ones((1, h, w, D), np.float32)
        va = np.full((1, h, w), 0.5, np.float32)

        def bwd():
            isect = np.empty((len(b.flat_ids), kc.N_FIXED + D), np.float32)
            kc.raster_bwd(
                m2,
                co,
                cl,
                op,
                bg,
                False,
                b.tile_offsets,
                b.flat_ids,
                b.isect_rows,
                w,
                h,
                16,
                cs,
                oT,
                oL,
                vc,
                va,
                False,
                isect,
                nw,
            )
            return isect

        isect = t("raster_bwd", bwd)
        G = m2.shape[0]
        outs_g = (
            np.empty((G, 2), np.float32),
            np.empty((G, 3), np.float32),
            np.empty(G, np.float32),
            np.empty((G, 2), np.float32),
            np.empty((G, D), np.float32),
        )
        t("reduce", lambda: kc.reduce_isect_grads(isect, b.isect_pos, b.gstart, *outs_g))

        def pf():
            return project_fused(
                sc["means"], sc["quats"], sc["scales"], sc["opacities"], sc["viewmats"], sc["Ks"], w, h, 0.3, 0.01, 1e10
            )

        outs = t("proj_fwd", pf)
        gr = [torch.ones_like(x) for x in outs[1:]]
        t("proj_bwd", lambda: torch.autograd.backward(outs[1:], gr))

        def binning_all():
            return bin_gaussians(
                meta["means2d"].detach().numpy(),
                meta["conics"].detach().numpy(),
                meta["opacities"].detach().numpy(),
                meta["radii"].numpy(),
                meta["depths"].detach().numpy(),
                w,
                h,
                16,
            )

        t("bin(meta)", binning_all)

        def step():
            for v in leaves:
                v.grad = None
            col, alp, meta = rasterization(**sc)
            (col.sum() + 0.5 * alp.sum()).backward()

        t("step", step)
    print(f"N={a.n} {a.size} isect={len(b.flat_ids)}  (median over {a.repeats}: wall ms / cpu ms)")
    for k, v in times.items():
        print(
            f"  {k:12s} {statistics.median(x[0] for x in v):7.2f} / {statistics.median(x[1] for x in v):7.2f}"
            f"   min wall {min(x[0] for x in v):.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
