"""Facts about this machine printed beside every timing (the speed of one job differs between CPUs)."""

from __future__ import annotations

import platform
from pathlib import Path


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none: not Linux)."""
    try:
        return frozenset(Path("/proc/cpuinfo").read_text().split("flags", 2)[1].split("\n", 1)[0].split(":", 1)[-1].split())
    except (OSError, IndexError):
        return frozenset()


def has_native_bf16() -> bool:
    """Whether the CPU computes bf16 dot products natively (AVX512_BF16 or AMX-BF16); elsewhere oneDNN
    emulates bf16 and it is no faster than float32."""
    return bool({"avx512_bf16", "amx_bf16"} & cpu_flags())


def cpu_isa() -> str:
    """The widest x86 vector ISA this CPU reports (AVX512, AVX2, AVX, SSE4_2), else the machine name."""
    flags = cpu_flags()
    if not flags:
        return platform.machine()
    for isa in ("avx512f", "avx2", "avx", "sse4_2"):
        if isa in flags:
            return isa.upper().replace("F", "") if isa == "avx512f" else isa.upper()
    return platform.machine()
