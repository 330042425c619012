"""CPU facts printed beside timings and used by e2v run's --precision auto."""

from __future__ import annotations

from asyncevgs import sysinfo

INTEL = """processor\t: 0
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: fpu vme sse4_2 avx avx2 avx512f avx512_bf16 amx_bf16
vmx flags\t: vnmi preemption_timer
bugs\t\t: spectre_v1
"""
AVX2 = "processor\t: 0\nflags\t\t: fpu sse4_2 avx avx2 fma\n"
ARM = "processor\t: 0\nFeatures\t: fp asimd bf16 i8mm\nCPU implementer\t: 0x41\n"


def test_flags_come_from_the_first_flags_line_only(monkeypatch) -> None:
    assert sysinfo.parse_cpu_flags(INTEL) >= {"avx512f", "avx512_bf16", "amx_bf16"}
    assert "vnmi" not in sysinfo.parse_cpu_flags(INTEL) and ":" not in sysinfo.parse_cpu_flags(INTEL)
    assert sysinfo.parse_cpu_flags(ARM) == frozenset()
    for text, isa, bf16 in ((INTEL, "AVX512", True), (AVX2, "AVX2", False)):
        monkeypatch.setattr(sysinfo, "cpu_flags", lambda t=text: sysinfo.parse_cpu_flags(t))
        assert sysinfo.cpu_isa() == isa and sysinfo.has_native_bf16() is bf16
    monkeypatch.setattr(sysinfo, "cpu_flags", lambda: frozenset())
    assert sysinfo.cpu_isa() == sysinfo.platform.machine() and not sysinfo.has_native_bf16()
