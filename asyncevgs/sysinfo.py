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
