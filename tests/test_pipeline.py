"""asyncevgs run on the simulator's tiny scene: every stage, skips on unchanged inputs (content, not
timestamps), reruns downstream of a change, eval only with test views, resume of a killed training."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from asyncevgs.errors import InputError
from asyncevgs.pipeline import PipelineConfig, run_pipeline


def _states(summary: dict) -> dict[str, str]:
    return {s["name"]: s["state"] for s in summary["stages"]}


@pytest.fixture(scope="module")
def scene_copy(event_scene, tmp_path_factory) -> Path:
    dst = tmp_path_factory.mktemp("pipe") / "scene"
    shutil.copytree(event_scene[0], dst)
    return dst


def test_run_skips_what_is_unchanged_and_reruns_downstream_of_a_change(scene_copy: Path, tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "run"
    cfg = PipelineConfig(method="3dgs", pose_backend="gt", max_steps=6)
    s = run_pipeline(scene_copy, out, cfg, progress=False)
    assert _states(s) == {"e2v": "ran", "poses": "ran", "train": "ran", "eval": "ran"}
    assert json.loads((out / "metrics.json").read_text()) == json.loads((out / "train" / "metrics.json").read_text())
    assert len(json.loads((out / "e2v" / "frames.json").read_text())["frames"]) == 2 * 6  # twice the RGB frames
    # unchanged: everything skipped, even after a touch (timestamps are not trusted either way)
    os.utime(scene_copy / "rgb" / "000000.png")
    s = run_pipeline(scene_copy, out, cfg, progress=False)
    assert set(_states(s).values()) == {"skipped"}
    # another method: e2v and poses are reused, training and eval rerun
    s = run_pipeline(scene_copy, out, PipelineConfig(method="deblurgs", pose_backend="gt", max_steps=6), progress=False)
    assert _states(s) == {"e2v": "skipped", "poses": "skipped", "train": "ran", "eval": "ran"}
    # a changed RGB frame (content): poses and everything after rerun, e2v does not
    p = scene_copy / "rgb" / "000001.png"
    from PIL import Image

    im = Image.open(p).convert("RGB")
    im.putpixel((0, 0), (255, 0, 0))
    im.save(p)
    s = run_pipeline(scene_copy, out, PipelineConfig(method="deblurgs", pose_backend="gt", max_steps=6), progress=False)
    assert _states(s) == {"e2v": "skipped", "poses": "ran", "train": "ran", "eval": "ran"}
    # the same preset name with another definition (a changed default): training and eval rerun
    from asyncevgs.train import config as C

    cpu = C.PRESETS["cpu"]
    monkeypatch.setitem(C.PRESETS, "cpu", lambda m: C.dataclasses.replace(cpu(m), init_opacity=0.2))
    s = run_pipeline(scene_copy, out, PipelineConfig(method="deblurgs", pose_backend="gt", max_steps=6), progress=False)
    assert _states(s) == {"e2v": "skipped", "poses": "skipped", "train": "ran", "eval": "ran"}
    # another E2V schedule (every window): e2v and everything after it rerun
    s = run_pipeline(
        scene_copy, out, PipelineConfig(method="deblurgs", pose_backend="gt", max_steps=6, e2v_fine_windows=None), progress=False
    )
    assert _states(s) == {"e2v": "ran", "poses": "ran", "train": "ran", "eval": "ran"}
    assert json.loads((out / "e2v" / "frames.json").read_text())["windows"]["fine_windows"] is None
    # the polarity balance turned off (auto decides by the noise gate): e2v reruns, frames.json says so
    s = run_pipeline(
        scene_copy,
        out,
        PipelineConfig(method="deblurgs", pose_backend="gt", max_steps=6, e2v_fine_windows=None, e2v_balance="off"),
        progress=False,
    )
    assert _states(s)["e2v"] == "ran" and json.loads((out / "e2v" / "frames.json").read_text())["balance"] is None


def test_run_without_test_views_writes_splats_and_says_so(scene_copy: Path, tmp_path: Path) -> None:
    bare = tmp_path / "bare"
    shutil.copytree(scene_copy, bare, ignore=shutil.ignore_patterns("rgb_test"))
    out = tmp_path / "run"
    s = run_pipeline(bare, out, PipelineConfig(method="3dgs", pose_backend="gt", max_steps=4), progress=False)
    assert s["metrics"] is None and "no rgb_test/" in s["eval_skipped"] and _states(s)["eval"] == "skipped"
    assert (out / "train" / "splats.ckpt").is_file() and not (out / "metrics.json").exists()


def test_killed_training_resumes_and_foreign_folders_are_refused(scene_copy: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    cfg = PipelineConfig(method="3dgs", pose_backend="gt", max_steps=12)
    run_pipeline(scene_copy, out, cfg, progress=False)
    first = json.loads((out / "train" / "summary.json").read_text())
    # as if killed during training: the record says running, the splats are gone, the checkpoint is there
    rec = json.loads((out / "pipeline.json").read_text())
    rec["stages"]["train"]["state"] = "running"
    (out / "pipeline.json").write_text(json.dumps(rec))
    (out / "train" / "splats.ckpt").unlink()
    s = run_pipeline(scene_copy, out, cfg, progress=False)
    assert _states(s)["train"] == "ran"
    again = json.loads((out / "train" / "summary.json").read_text())
    assert again["steps"] == first["steps"] == 12 and again["num_gaussians"] == first["num_gaussians"]
    other = tmp_path / "other"
    (other / "x").mkdir(parents=True)
    with pytest.raises(InputError, match="not an 'asyncevgs run' folder"):
        run_pipeline(scene_copy, other, cfg, progress=False)
    with pytest.raises(InputError, match="outside the scene"):
        run_pipeline(scene_copy, scene_copy / "out", cfg, progress=False)


def test_reuse_takes_a_siblings_e2v_and_poses_only_where_the_input_hashes_match(scene_copy: Path, tmp_path: Path) -> None:
    first = tmp_path / "3dgs"
    s = run_pipeline(
        scene_copy, first, PipelineConfig(method="3dgs", pose_backend="gt", max_steps=4), progress=False, until="poses"
    )
    assert _states(s) == {"e2v": "ran", "poses": "ran"} and s["metrics"] is None
    assert not (first / "train").exists()
    other = tmp_path / "deblurgs"
    cfg = PipelineConfig(method="deblurgs", pose_backend="gt", max_steps=4)
    s = run_pipeline(scene_copy, other, cfg, progress=False, reuse=first)
    assert _states(s) == {"e2v": "reused", "poses": "reused", "train": "ran", "eval": "ran"}
    a, b = first / "poses" / "points.ply", other / "poses" / "points.ply"
    assert a.read_bytes() == b.read_bytes() and os.stat(a).st_ino == os.stat(b).st_ino  # hard-linked
    assert sorted(p.name for p in (other / "e2v").iterdir()) == sorted(p.name for p in (first / "e2v").iterdir())
    # a reused stage counts as complete: a rerun skips it
    s = run_pipeline(scene_copy, other, cfg, progress=False, reuse=first)
    assert set(_states(s).values()) == {"skipped"}
    # another seed changes the poses hash (not e2v's): e2v is reused, poses are computed
    s = run_pipeline(
        scene_copy,
        tmp_path / "seed1",
        PipelineConfig(method="deblurgs", pose_backend="gt", max_steps=4, seed=1),
        progress=False,
        reuse=first,
        until="poses",
    )
    assert _states(s) == {"e2v": "reused", "poses": "ran"}
    # a sibling whose record does not match (another E2V method) gives nothing
    s = run_pipeline(
        scene_copy,
        tmp_path / "hpf",
        PipelineConfig(method="3dgs", pose_backend="gt", e2v_method="hpf"),
        progress=False,
        reuse=first,
        until="poses",
    )
    assert _states(s) == {"e2v": "ran", "poses": "ran"}
    with pytest.raises(InputError, match="until"):
        run_pipeline(scene_copy, tmp_path / "x", cfg, progress=False, until="train")  # type: ignore[arg-type]
