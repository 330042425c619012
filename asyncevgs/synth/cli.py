"""``asyncevgs simulate``: write a synthetic blurred-RGB + event scene folder with ground truth."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from asyncevgs.errors import InputError


@dataclass
class Simulate:
    """Generate a synthetic asynchronous RGB + event scene (blurred RGB, events, sharp test views, gt/)."""

    out: Path | None = None  # output scene folder (must be empty or absent unless --overwrite)
    preset: str = "room"  # scene preset; see --list
    list: bool = False  # list the presets and exit
    severity: float | None = None  # mean blur extent of the training frames, RGB pixels (default 12; tiny 4)
    seed: int = 0  # seed of everything (same seed -> same bytes)
    rgb_scale: float = 1.0  # RGB resolution factor (e.g. 0.5)
    noise: Literal["clean", "realistic"] = "realistic"  # event-camera noise preset (realistic: v2e-like noise, RGB sensor noise)
    format: Literal["h5", "evt3"] = "h5"  # event file: events.h5 or events.raw (EVT 3.0)
    duration: float | None = None  # seconds of training sweep (default 2.0; tiny 0.4)
    width: int | None = None  # sensor width of both cameras before --rgb-scale (default 320; tiny 96)
    height: int | None = None  # sensor height (default 180; tiny 64)
    fps: float = 15.0  # RGB frame rate of the sweep
    contrast: float = 0.2  # mean event contrast threshold C (log units)
    n_test: int | None = None  # sharp test views (default 8; tiny 2)
    flow_px: float = 0.5
    """event sub-frame spacing: max image motion per sample, event pixels (smaller = more honest crossing times, slower)"""
    refine: float = 0.5  # per-pixel refinement: re-sample a pixel between sub-frames while its log intensity changes by more than this x C (0 = off)
    overwrite: bool = False  # replace a non-empty output folder
    quiet: bool = False  # no progress bars

    def run(self) -> int:
        from asyncevgs.synth.scenes import PRESETS, build_preset
        from asyncevgs.synth.simulate import SimConfig, simulate

        if self.list:
            w = max(map(len, PRESETS))
            for name in PRESETS:
                p = build_preset(name, 0)
                print(f"{name:{w}s} {p.description} ({len(p.geometry.kind)} primitives)")
            return 0
        if self.out is None:
            raise InputError("give --out DIR (or --list)")
        if self.preset not in PRESETS:
            raise InputError(f"unknown preset {self.preset!r} (known: {', '.join(PRESETS)})")
        cfg = SimConfig.tiny() if self.preset == "tiny" else SimConfig()
        rgb, ev = cfg.rgb, cfg.event
        if self.width is not None:
            rgb, ev = replace(rgb, width=self.width), replace(ev, width=self.width)
        if self.height is not None:
            rgb, ev = replace(rgb, height=self.height), replace(ev, height=self.height)
        rgb = replace(rgb, fps=self.fps)
        cfg = replace(
            cfg, preset=self.preset, seed=self.seed, severity_px=cfg.severity_px if self.severity is None else self.severity, rgb_scale=self.rgb_scale,
            noise=self.noise, format=self.format, contrast_threshold=self.contrast, rgb=rgb, event=ev,
            duration_s=cfg.duration_s if self.duration is None else self.duration,
            n_test=cfg.n_test if self.n_test is None else self.n_test, flow_px_per_sample=self.flow_px,
            refine_log_step=self.refine,
        )  # fmt: skip
        s = simulate(cfg, self.out, overwrite=self.overwrite, progress=not self.quiet)
        st, tm = s["stats"], s["timing"]
        print(
            f"wrote {self.out}: {st['rgb_frames']} rgb frames (blur {st['blur_px_mean']:.1f} px, exposure "
            f"{st['exposure_s'] * 1e3:.1f} ms), {s['events']:,} events from {s['event_subframes']} sub-frames, "
            f"{st['gt_event_frames']} gt event frames; {tm['total_s']:.1f} s "
            f"(render rgb {tm['render_rgb_s']:.1f} s, render events {tm['render_events_s']:.1f} s, refinement "
            f"{tm['refine_s']:.1f} s, esim {tm['esim_s']:.1f} s); pixel-steps over C after refinement: "
            f"{st['refined']['frac_dlog_gt_C']:.2%}"
        )
        return 0


COMMAND = Simulate
