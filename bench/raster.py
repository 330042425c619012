"""Benchmark the CPU rasterizer: forward / backward ms and peak memory, numba vs pure torch.

Each configuration runs in a fresh subprocess so that its peak RSS is its own. End to end means
``rasterization()`` (projection, binning, compositing) and ``backward()`` of a loss over colours and
alphas with gradients for means, quats, scales, opacities, colours and viewmats.

    .venv/bin/python bench/raster.py                 # full table, JSON to bench/results/raster.json
    .venv/bin/python bench/raster.py --quick         # only 30k @ 320x180 (the goal) + its torch baseline

Per-stage breakdown (projection, binning, compositing forward / backward, reduction; wall and
process-CPU ms): ``bench/raster_profile.py`` (run it with ``NUMBA_NUM_THREADS=1`` to compare variants
on a shared machine).

AVX2 code on an AVX-512 machine: ``--avx2-code`` makes numba compile for a Haswell-class CPU with
AVX-512 switched off (``NUMBA_CPU_NAME=haswell`` and ``NUMBA_CPU_FEATURES`` = AVX2's features; the name
alone keeps the host's features, AVX-512 included). Each child checks that a small vectorised probe
loop then uses no 512-bit register (``zmm_in_probe`` in its row). It separates the code half of an AVX2
question from the hardware half, which needs an AVX2 CPU. The target is printed and stored (``codegen``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from asyncevgs.sysinfo import NUMBA_AVX2_FEATURES as AVX2_FEATURES  # noqa: E402
from asyncevgs.sysinfo import cpu_isa  # noqa: E402

SIZES = {"160x90": (160, 90), "320x180": (320, 180), "640x360": (640, 360)}
NS = (10_000, 30_000, 100_000)
TORCH_CONFIGS = [(10_000, "160x90"), (10_000, "320x180"), (30_000, "320x180")]


def zmm_in_probe() -> int:
    """512-bit register mentions in the machine code numba makes for a small vectorisable loop (0: no zmm
    registers; AVX-512 code tuned for 256-bit vectors could still read 0, so rows also store the features)."""
    import numba
    import numpy as np

    @numba.njit(fastmath=True)
    def dot(a, b):
        s = 0.0
        for i in range(a.shape[0]):
            s += a[i] * b[i]
        return s

    a = np.ones(64, np.float32)
    dot(a, a)
    return sum(asm.count("%zmm") for asm in dot.inspect_asm().values())  # registers, not symbol names


def run_one(n: int, size: str, backend: str, repeats: int, seed: int, warmup: int = 1) -> dict:
    """Time one configuration in this process (called in the child)."""
    import torch

    sys.path.insert(0, str(HERE))
    from raster_scenes import random_scene

    from asyncevgs.render import rasterization

    torch.manual_seed(seed)
    w, h = SIZES[size]
    scene = random_scene(n, w, h, seed=seed)
    leaves = [v for v in scene.values() if torch.is_tensor(v) and v.requires_grad]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    fwd, bwd, cpu = [], [], []
    info = {}
    for i in range(repeats + warmup):  # the first calls warm caches (numba's JIT cache load, the allocator)
        for v in leaves:
            v.grad = None
        t0, c0 = time.perf_counter(), time.process_time()
        col, alp, meta = rasterization(**scene, backend=backend)
        t1 = time.perf_counter()
        (col.sum() + 0.5 * alp.sum()).backward()
        t2, c2 = time.perf_counter(), time.process_time()
        if i >= warmup:
            fwd.append(1e3 * (t1 - t0))
            bwd.append(1e3 * (t2 - t1))
            cpu.append(1e3 * (c2 - c0))
        if i == 0:
            vis = (meta["radii"] > 0).all(-1)
            info = {"visible": int(vis.sum()), "n_isect": int(len(meta["flatten_ids"])) if "flatten_ids" in meta else None}
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tot = [a + b for a, b in zip(fwd, bwd)]
    return {
        "n": n,
        "size": size,
        "backend": backend,
        "repeats": repeats,
        "fwd_ms": statistics.median(fwd),
        "bwd_ms": statistics.median(bwd),
        "total_ms": statistics.median(tot),
        "total_min_ms": min(tot),
        "cpu_ms": statistics.median(cpu),  # process CPU time of fwd+bwd, all threads
        "peak_rss_mb": rss1 / 1024.0,
        "peak_rss_delta_mb": (rss1 - rss0) / 1024.0,
        "zmm_in_probe": zmm_in_probe() if backend == "numba" else None,
        **info,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="only the 30k @ 320x180 goal and its torch baseline")
    ap.add_argument("--repeats", type=int, default=15, help="timed repeats per numba configuration")
    ap.add_argument(
        "--warmup",
        type=int,
        default=3,
        help="untimed calls first (the first one loads numba's cache; the next two were still 10-20 %% slower than a training loop's steady state)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-torch", action="store_true", help="skip the (slow) pure-torch baseline")
    ap.add_argument("--avx2-code", action="store_true", help="numba compiles AVX2 code without AVX-512 (see above)")
    ap.add_argument(
        "--omp-active",
        action="store_true",
        help="keep the OpenMP default (spinning) wait policy; by default children run with "
        "OMP_WAIT_POLICY=PASSIVE, which stops torch's and numba's idle threads from spinning "
        "against each other on the 2 shared cores",
    )
    ap.add_argument("--out", type=Path, default=HERE / "results" / "raster.json")
    ap.add_argument("--child", nargs=3, metavar=("N", "SIZE", "BACKEND"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        n, size, backend = int(a.child[0]), a.child[1], a.child[2]
        reps = a.repeats if backend == "numba" else 1
        print(json.dumps(run_one(n, size, backend, reps, a.seed, a.warmup if backend == "numba" else 1)))
        return 0
    configs = [(30_000, "320x180", "numba")] if a.quick else [(n, s, "numba") for n in NS for s in SIZES]
    if not a.no_torch:
        configs += [(n, s, "torch") for n, s in ([(30_000, "320x180")] if a.quick else TORCH_CONFIGS)]
    load = os.getloadavg()
    isa = cpu_isa()
    if a.avx2_code:
        os.environ.update(NUMBA_CPU_NAME="haswell", NUMBA_CPU_FEATURES=AVX2_FEATURES)
    codegen = "haswell, AVX2 only" if a.avx2_code else os.environ.get("NUMBA_CPU_NAME") or "host"
    print(f"CPU vector ISA: {isa}, {os.cpu_count()} cores, numba code for: {codegen}", flush=True)
    rows = []
    for n, size, backend in configs:
        cmd = [sys.executable, __file__, "--child", str(n), size, backend, "--repeats", str(a.repeats), "--seed", str(a.seed),
               "--warmup", str(a.warmup)]  # fmt: skip
        env = dict(os.environ)
        if not a.omp_active:
            env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(
            f"{backend:6s} N={n:>7,d} {size:>8s}  fwd {r['fwd_ms']:8.1f} ms  bwd {r['bwd_ms']:8.1f} ms  "
            f"total {r['total_ms']:8.1f} ms (min {r['total_min_ms']:.1f}, cpu {r['cpu_ms']:.0f})  peak RSS {r['peak_rss_mb']:7.1f} MB "
            f"(+{r['peak_rss_delta_mb']:.1f})  isect {r['n_isect']}",
            flush=True,
        )
    by = {(r["n"], r["size"], r["backend"]): r for r in rows}
    speedups = {}
    for n, s in TORCH_CONFIGS:
        if (n, s, "torch") in by and (n, s, "numba") in by:
            speedups[f"{n}@{s}"] = by[(n, s, "torch")]["total_ms"] / by[(n, s, "numba")]["total_ms"]
            print(f"speed-up numba vs torch at N={n} {s}: {speedups[f'{n}@{s}']:.0f}x")
    load_after = os.getloadavg()
    print(f"load average before {load[0]:.2f}, after {load_after[0]:.2f} (2 shared cores)")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".json.tmp")
    tmp.write_text(
        json.dumps(
            {
                "isa": isa,
                "codegen": codegen,
                "numba_cpu_features": os.environ.get("NUMBA_CPU_FEATURES"),
                "cpu_count": os.cpu_count(),
                "warmup": a.warmup,
                "rows": rows,
                "speedups": speedups,
                "load_before": load,
                "load_after": load_after,
                "omp_wait_policy": "default" if a.omp_active else os.environ.get("OMP_WAIT_POLICY", "PASSIVE"),
                "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            },
            indent=1,
        )
    )
    os.replace(tmp, a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
