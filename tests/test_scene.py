"""`asyncevgs scene check`: a valid folder passes; every problem of a broken one is reported at once."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from asyncevgs.cli import main
from asyncevgs.events import Events, write_events
from asyncevgs.scene import check_scene, load_scene

from .events.encoders import random_events


def _frame(name: str, cam: str, w: int, h: int, **kw) -> dict:
    K = [[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]]
    T = np.eye(4).tolist()
    return {"name": name, "camera": cam, "width": w, "height": h, "K": K, "camera_from_world": T, **kw}


@pytest.fixture
def scene(tmp_path):
    root = tmp_path / "scene"
    for sub, n in (("rgb", 3), ("rgb_test", 2)):
        (root / sub).mkdir(parents=True)
        for i in range(n):
            Image.fromarray(np.full((24, 32, 3), 40 * i, np.uint8)).save(root / sub / f"{i:04d}.png")
    write_events(root / "events.h5", Events(*random_events(1000, 40, 30, seed=5)), 40, 30)
    (root / "scene.json").write_text(
        json.dumps(
            {
                "format_version": 1,
                "rgb_camera": {"width": 32, "height": 24},
                "event_camera": {"width": 40, "height": 30, "contrast_threshold": 0.2},
                "notes": "test",
            }
        )
    )
    (root / "gt").mkdir()
    frames = [_frame(f"rgb_{i}", "rgb", 32, 24, file=f"rgb/{i:04d}.png") for i in range(3)]
    frames += [_frame("ev_0", "event", 40, 30, t_us=1000)]
    (root / "gt" / "cameras.json").write_text(json.dumps(frames))
    return root


def test_valid_scene_passes(scene, capsys):
    rep = check_scene(scene)
    assert rep.ok, rep.problems
    assert rep.summary["rgb"]["frames"] == 3 and rep.summary["events"]["count"] == 1000
    assert rep.summary["gt_cameras"] == {"rgb": 3, "event": 1}
    assert main(["scene", "check", str(scene)]) == 0
    out = capsys.readouterr().out
    assert "rgb/: 3 frames, 32x24" in out and "OK" in out
    s = load_scene(scene)
    assert len(s.rgb) == 3 and s.event_size == (40, 30) and s.contrast_threshold == 0.2


def test_every_problem_reported_in_one_pass(scene, capsys):
    Image.fromarray(np.zeros((10, 10, 3), np.uint8)).save(scene / "rgb" / "0009.png")  # mixed sizes
    (scene / "rgb_test" / "0001.png").write_bytes((scene / "rgb_test" / "0001.png").read_bytes()[:60])  # truncated
    frames = json.loads((scene / "gt" / "cameras.json").read_text())
    frames[0]["file"] = "../../etc/passwd"
    frames[1]["camera_from_world"][0][0] = 2.0
    del frames[3]["t_us"]
    frames[2]["camera"] = "depth"
    frames.append(dict(frames[0]))  # duplicate name
    (scene / "gt" / "cameras.json").write_text(json.dumps(frames))
    meta = json.loads((scene / "scene.json").read_text())
    meta["event_camera"]["width"] = 41
    (scene / "scene.json").write_text(json.dumps(meta))
    rep = check_scene(scene)
    text = "\n".join(rep.problems)
    for needle in (
        "mixed frame sizes",
        "unreadable image",
        "escapes the scene folder",
        "not orthonormal",
        "integer 't_us'",
        "'camera' must be",
        "duplicate name",
        "but scene.json says event_camera 41x30",
    ):
        assert needle in text, needle
    assert main(["scene", "check", str(scene)]) == 1
    assert "problem(s)" in capsys.readouterr().out


def test_missing_pieces_and_bad_json(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "scene.json").write_text("{not json")
    rep = check_scene(tmp_path / "s")
    text = "\n".join(rep.problems)
    assert "invalid JSON at line 1" in text and "rgb/: missing" in text and "no event file" in text
    assert not check_scene(tmp_path / "nope").ok


def test_corrupt_event_file_is_a_problem_not_a_crash(scene):
    (scene / "events.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 50)
    rep = check_scene(scene)
    assert any("events.h5" in p and "HDF5" in p for p in rep.problems)
