"""Facts about this machine printed beside every timing (the speed of one job differs between CPUs)."""

from __future__ import annotations

import functools
import platform
from pathlib import Path

# numba's target for AVX2 code on an AVX-512 machine (bench/raster.py, bench/e2v_stage.py --avx2-code, with
# NUMBA_CPU_NAME=haswell; the name alone keeps the host's features): Haswell's features (no ADX: Broadwell's),
# every AVX-512 extension off
NUMBA_AVX2_FEATURES = (
    "+64bit,+aes,+avx,+avx2,+bmi,+bmi2,+cmov,+cx16,+f16c,+fma,+fsgsbase,+lzcnt,+mmx,+movbe,+pclmul,+popcnt,"
    "+rdrnd,+sahf,+sse,+sse2,+sse3,+sse4.1,+sse4.2,+ssse3,+xsave,+xsaveopt,-avx512f,-avx512bw,-avx512cd,-avx512dq,"
    "-avx512vl,-avx512vnni,-avx512bf16,-avx512vbmi,-avx512vbmi2,-avx512bitalg,-avx512vpopcntdq,-avx512ifma,"
    "-avx512fp16,-avx512vp2intersect"
)


def parse_cpu_flags(cpuinfo: str) -> frozenset[str]:
    """The feature flags of /proc/cpuinfo's text: its first line named exactly ``flags`` (x86; empty if none)."""
    for line in cpuinfo.splitlines():
        name, sep, value = line.partition(":")
        if sep and name.strip() == "flags":
            return frozenset(value.split())
    return frozenset()


@functools.cache
def cpu_flags() -> frozenset[str]:
    """The x86 CPU's feature flags from /proc/cpuinfo (empty where there are none: not Linux, or not x86:
    an ARM CPU's ``Features`` are not read, so its bf16 goes undetected)."""
    try:
        return parse_cpu_flags(Path("/proc/cpuinfo").read_text())
    except OSError:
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


# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc's ceiling on 64-bit systems
TRIM_THRESHOLD = 1024 * 1024 * 1024


@functools.cache
def keep_freed_memory() -> bool:
    """Make glibc's malloc keep the memory a process frees for its next allocations: blocks up to 32 MB come
    from the heap instead of fresh ``mmap`` regions, and up to 1 GB of free memory at the heap's top stays
    mapped (``mallopt(M_MMAP_THRESHOLD)``, ``mallopt(M_TRIM_THRESHOLD)``; the environment's
    ``MALLOC_MMAP_THRESHOLD_`` and ``MALLOC_TRIM_THRESHOLD_`` in-process).

    Why: a 320x180 batch of 4 float32 feature maps is 15 MB, and every tensor of that size that torch
    allocated was a new mapping whose 3,700 pages the kernel faulted in and zeroed on first touch: 2,900-7,400
    page faults per int8 FireNet step at batch 4 (360-1,440 after this), 1.1-1.2x its time. The cost: the process's
    resident memory stays near its peak instead of shrinking after each step. Once per process; returns
    whether it took effect (glibc only; ``ASYNCEVGS_MALLOC=system`` in the environment leaves malloc alone)."""
    import ctypes
    import os

    if os.environ.get("ASYNCEVGS_MALLOC", "").lower() == "system" or platform.system() != "Linux":
        return False
    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "mallopt") or not hasattr(libc, "gnu_get_libc_version"):
            return False  # not glibc (musl has no such tuning)
        ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX) == 1
        return libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and ok
    except OSError:
        return False
