"""The demo wires the existing stages end to end (tiny scene, a few seconds)."""

from __future__ import annotations

import json

from asyncevgs.cli import main


def test_demo_tiny_runs_every_built_stage(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--preset", "tiny", "--out", str(out), "--quiet", "--max-steps", "60"]) == 0
    summary = json.loads((out / "demo.json").read_text())
    ran = [s["stage"] for s in summary["stages"] if s["status"] == "ran"]
    assert ran == ["simulate", "scene check", "events to frames (learned E2V)", "poses (gt backend)",
                   "train 3dgs (cpu preset)", "evaluate (novel views)"]
    assert all(s["status"] == "not yet" for s in summary["stages"][6:]) and len(summary["stages"]) == 8
    sim, check = summary["stages"][0]["result"], summary["stages"][1]["result"]  # the check's line comes from its report's fields
    n_events = sim.split(" events")[0].rsplit(" ", 1)[-1]
    n_rgb = len(list((out / "scene" / "rgb").iterdir()))
    assert check.startswith(f"valid: {n_rgb} RGB + ") and f"with {n_events} events" in check, (sim, check)
    metrics = json.loads((out / "train_3dgs" / "metrics.json").read_text())
    assert metrics["steps"] == 60 and 5 < metrics["psnr"] < 60
    frames = json.loads((out / "e2v" / "frames.json").read_text())
    frames = frames["frames"] if isinstance(frames, dict) else frames
    assert len(frames) == len(list((out / "scene" / "rgb").iterdir()))
    assert "not yet" in capsys.readouterr().out
