"""Event I/O benchmark: decode rate per format (million events/s), the `evt3` package on the same
EVT 3.0 data, and peak memory (RSS) when streaming a large file.

    .venv/bin/python bench/events_io.py                      # 20 M events per format
    .venv/bin/python bench/events_io.py --large 100000000    # plus streaming memory on 100 M events

Prints a table and writes bench/results/events_io.json. Rates include our validation (order and
sensor bounds) and conversion to the project's dtypes; evt3's rate is its bare decode.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from asyncevgs.events import EventWriter, Events, open_events  # noqa: E402

W, H = 1280, 720


def synth(n: int, seed: int, t0: int = 0) -> Events:
    """Sensor-like events: bursts of neighbouring pixels on a row sharing a timestamp, ~20 Mev/s."""
    rng = np.random.default_rng(seed)
    burst = rng.integers(1, 12, n // 4 + 1)
    starts = np.repeat(np.arange(len(burst)), burst)[:n]
    offs = np.arange(n) - np.repeat(np.cumsum(burst) - burst, burst)[:n]
    t = t0 + np.cumsum(rng.poisson(0.2, len(burst)))[starts].astype(np.int64)
    y = rng.integers(0, H, len(burst))[starts].astype(np.uint16)
    x = (rng.integers(0, W - 12, len(burst))[starts] + offs).astype(np.uint16)
    p = np.where(rng.random(len(burst)) < 0.5, 1, -1)[starts].astype(np.int8)
    return Events(x, y, t, p)


def write_evt2(path: Path, ev: Events) -> None:
    th = ev.t >> 6
    new = np.flatnonzero(np.r_[True, th[1:] != th[:-1]])
    cd = ((ev.p > 0).astype(np.uint32) << 28) | ((ev.t & 63).astype(np.uint32) << 22) | (ev.x.astype(np.uint32) << 11) | ev.y
    words = np.insert(cd, new, ((0x8 << 28) | (th[new] & 0xFFFFFFF)).astype(np.uint32))
    path.write_bytes(f"% format EVT2;height={H};width={W}\n% end\n".encode() + words.astype("<u4").tobytes())


def write_evt21(path: Path, ev: Events) -> None:
    """One event per vector word (valid mask with one bit): the worst case for EVT 2.1."""
    th = ev.t >> 6
    new = np.flatnonzero(np.r_[True, th[1:] != th[:-1]])
    base = ev.x.astype(np.uint64) & ~np.uint64(31)
    hi = (
        ((ev.p > 0).astype(np.uint64) << np.uint64(28))
        | ((ev.t & 63).astype(np.uint64) << np.uint64(22))
        | (base << np.uint64(11))
        | ev.y
    )
    cd = (hi << np.uint64(32)) | (np.uint64(1) << (ev.x.astype(np.uint64) - base))
    words = np.insert(cd, new, ((np.uint64(0x8 << 28) | (th[new].astype(np.uint64) & np.uint64(0xFFFFFFF))) << np.uint64(32)))
    path.write_bytes(f"% format EVT21;height={H};width={W}\n% end\n".encode() + words.astype("<u8").tobytes())


def write_dat(path: Path, ev: Events) -> None:
    rec = np.zeros(len(ev), dtype=[("t", "<u4"), ("d", "<u4")])
    rec["t"] = ev.t
    rec["d"] = ev.x.astype(np.uint32) | (ev.y.astype(np.uint32) << 14) | ((ev.p > 0).astype(np.uint32) << 28)
    path.write_bytes(f"% Width {W}\n% Height {H}\n".encode() + bytes([0, 8]) + rec.tobytes())


def write_txt(path: Path, ev: Events) -> None:
    with open(path, "w") as f:
        f.write(f"{W} {H}\n")
        np.savetxt(f, np.stack([ev.t / 1e6, ev.x, ev.y, (ev.p > 0)], 1), fmt=["%.6f", "%d", "%d", "%d"])


def read_rate(path: Path, repeat: int = 3) -> tuple[float, int]:
    best = 1e9
    n = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        with open_events(path) as r:
            n = sum(len(c) for c in r.chunks())
        best = min(best, time.perf_counter() - t0)
    return n / best / 1e6, n


def evt3_pkg_rate(path: Path, repeat: int = 3) -> float | None:
    try:
        import evt3
    except ImportError:
        return None
    best = 1e9
    n = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = sum(len(b) for b in evt3.decode_file_batches(str(path), batch_bytes=16 << 20))
        best = min(best, time.perf_counter() - t0)
    return n / best / 1e6


def streaming_peak_mb(path: Path) -> float:
    """Peak resident memory of a fresh process streaming ``path`` through ``event_info``.

    Read from VmHWM: ru_maxrss would include the forked parent's memory (Linux keeps it across exec)."""
    code = (
        "import sys; sys.path.insert(0, %r)\n"
        "from asyncevgs.events.stats import event_info\n"
        "i = event_info(%r)\n"
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]\n"
        "print(i.count, hwm)" % (str(ROOT), str(path))
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.split()
    return int(out[1]) / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--events", type=int, default=20_000_000, help="events per binary format")
    ap.add_argument("--text-events", type=int, default=1_000_000, help="events for the text format")
    ap.add_argument("--large", type=int, default=0, help="also measure streaming peak RSS on an EVT3 file of this many events")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "events_io.json")
    args = ap.parse_args()

    ev = synth(args.events, args.seed)
    rows = []
    with tempfile.TemporaryDirectory(dir=ROOT / "bench") as d:
        d = Path(d)
        files = {}
        with EventWriter(d / "e.raw", W, H) as w:
            w.append(ev)
        files["evt3"] = d / "e.raw"
        files["h5"] = d / "e.h5"
        with EventWriter(files["h5"], W, H) as w:
            w.append(ev)
        files["evt2"] = d / "e2.raw"
        write_evt2(files["evt2"], ev)
        files["evt21"] = d / "e21.raw"
        write_evt21(files["evt21"], ev)
        files["dat"] = d / "e.dat"
        write_dat(files["dat"], ev)
        files["npz"] = d / "e.npz"
        np.savez(files["npz"], x=ev.x, y=ev.y, t=ev.t, p=ev.p, width=W, height=H)
        files["txt"] = d / "e.txt"
        write_txt(files["txt"], ev[: args.text_events])
        read_rate(files["evt3"], 1)  # warm the numba cache
        for name, path in files.items():
            rate, n = read_rate(path)
            rows.append({"format": name, "events": n, "MB": path.stat().st_size / 1e6, "Mev_per_s": rate})
        pkg = evt3_pkg_rate(files["evt3"])
        if pkg is not None:
            rows.append(
                {
                    "format": "evt3 (evt3 package, same file)",
                    "events": args.events,
                    "MB": files["evt3"].stat().st_size / 1e6,
                    "Mev_per_s": pkg,
                }
            )
        large = None
        if args.large:
            big = d / "big.raw"
            with EventWriter(big, W, H) as w:
                step = 10_000_000
                for i in range(0, args.large, step):
                    w.append(synth(min(step, args.large - i), args.seed + i, t0=int(i * 0.06)))
            large = {"events": args.large, "MB": big.stat().st_size / 1e6, "peak_rss_MB": streaming_peak_mb(big)}

    print(f"{'format':34s} {'events':>12s} {'MB':>9s} {'Mev/s':>8s}")
    for r in rows:
        print(f"{r['format']:34s} {r['events']:12,d} {r['MB']:9.1f} {r['Mev_per_s']:8.1f}")
    ours = next(r["Mev_per_s"] for r in rows if r["format"] == "evt3")
    if pkg:
        print(f"EVT3 ours / evt3 package: {ours / pkg:.2f}x")
    if large:
        print(
            f"streaming 'events info' over {large['events']:,} EVT3 events ({large['MB']:.0f} MB): peak RSS {large['peak_rss_MB']:.0f} MB"
        )
    res = {
        "rows": rows,
        "evt3_ratio_ours_over_pkg": ours / pkg if pkg else None,
        "large": large,
        "cpus": os.cpu_count(),
        "load_avg": os.getloadavg(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
