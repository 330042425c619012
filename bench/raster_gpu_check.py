"""gsplat CUDA vs our CPU kernels on random scenes: images <= 1e-4 apart, gradients <= 1e-3 relative.

Needs a CUDA GPU (gsplat JIT-compiles its CUDA extension on first use, which takes minutes).
Prints one line per scene and check, writes bench/results/raster_gpu_check.json, exits 1 on failure.

    .venv/bin/python bench/raster_gpu_check.py [--seed 0] [--scenes 3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from raster_scenes import random_scene  # noqa: E402

from asyncevgs.render import rasterization  # noqa: E402

INPUTS = ("means", "quats", "scales", "opacities", "colors", "viewmats")
CASES = [
    dict(n=2000, size=(160, 90), n_cameras=2, rasterize_mode="classic", render_mode="RGB"),
    dict(n=10000, size=(320, 180), n_cameras=1, rasterize_mode="antialiased", render_mode="RGB+ED"),
    dict(n=5000, size=(200, 120), n_cameras=3, rasterize_mode="classic", render_mode="RGB+D", backgrounds=True),
]


def run_case(case: dict, seed: int) -> dict:
    w, h = case["size"]
    res = {}
    for dev in ("cpu", "cuda"):
        s = random_scene(case["n"], w, h, seed=seed, n_cameras=case["n_cameras"])
        s = {
            k: (v.detach().to(dev).requires_grad_() if k in INPUTS else (v.to(dev) if torch.is_tensor(v) else v))
            for k, v in s.items()
        }
        bg = None
        if case.get("backgrounds"):
            bg = torch.rand(case["n_cameras"], 3, generator=torch.Generator().manual_seed(seed)).to(dev).requires_grad_()
        col, alp, meta = rasterization(
            **s, backgrounds=bg, rasterize_mode=case["rasterize_mode"], render_mode=case["render_mode"]
        )
        meta["means2d"].retain_grad()
        g = torch.Generator().manual_seed(seed + 1)
        wc = torch.randn(col.shape, generator=g).to(dev)
        wa = torch.randn(alp.shape, generator=g).to(dev)
        ((col * wc).sum() + (alp * wa).sum()).backward()
        out = {"colors": col.detach().cpu(), "alphas": alp.detach().cpu(), "radii": meta["radii"].cpu()}
        out.update({f"d_{k}": s[k].grad.detach().cpu() for k in INPUTS})
        out["d_means2d"] = meta["means2d"].grad.detach().cpu()
        if bg is not None:
            out["d_backgrounds"] = bg.grad.detach().cpu()
        res[dev] = out
    rows = {}
    for k in res["cpu"]:
        a, b = res["cpu"][k].double(), res["cuda"][k].double()
        if k in ("colors", "alphas"):
            # depth channels of D modes are in scene units: compare relative to their magnitude
            err = float((a - b).abs().max()) / max(1.0, float(b.abs().max()))
            rows[k] = {"max_abs_err": err, "ok": err <= 1e-4}
        elif k == "radii":
            same = float((a == b).double().mean())
            rows[k] = {"fraction_equal": same, "ok": same >= 0.999}
        else:
            if k == "d_means2d":  # gsplat leaves invisible entries undefined; compare the visible ones
                vis = (res["cuda"]["radii"] > 0).all(-1)
                a, b = a[vis], b[vis]
            err = float((a - b).norm() / b.norm().clamp_min(1e-12))
            rows[k] = {"rel_err": err, "ok": err <= 1e-3}
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", type=int, default=len(CASES), help="how many of the cases to run")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "raster_gpu_check.json")
    a = ap.parse_args()
    if not torch.cuda.is_available():
        print("no CUDA GPU: nothing checked", file=sys.stderr)
        return 2
    report = {"device": torch.cuda.get_device_name(0), "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "cases": []}
    ok = True
    for i, case in enumerate(CASES[: a.scenes]):
        t0 = time.time()
        rows = run_case(case, a.seed + i)
        report["cases"].append({"case": {k: v for k, v in case.items()}, "results": rows, "s": time.time() - t0})
        for k, r in rows.items():
            ok &= r["ok"]
            val = {kk: vv for kk, vv in r.items() if kk != "ok"}
            print(f"case {i} {k:14s} {'ok ' if r['ok'] else 'BAD'} {val}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(report, indent=1, default=str))
    os.replace(tmp, a.out)
    print("all ok" if ok else "FAILED", f"(wrote {a.out})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
