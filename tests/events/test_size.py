"""One rule for the sensor size (asyncevgs.events.size): the file's header, then --width/--height, then
scene.json, then a reader's default (reported as assumed); sources that state a size must agree."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asyncevgs.cli import main
from asyncevgs.errors import InputError
from asyncevgs.events import Events, open_events, write_events
from asyncevgs.events.size import SensorSize, SensorSizeError, resolve_sensor_size, scene_sensor_size
from asyncevgs.events.stats import event_info
from asyncevgs.scene import check_scene, load_scene

from .encoders import encode_dat, encode_evt2, encode_rpg_text, random_events, write_dsec

W, H = 346, 260  # a DAVIS346: neither DSEC's 640x480 nor a Prophesee size


def _events(w: int = W, h: int = H, n: int = 500) -> Events:
    return Events(*random_events(n, w, h, seed=3))


def _evt3(path: Path, w: int = W, h: int = H) -> Path:
    write_events(path, _events(w, h), w, h)  # EVT 3.0 header states the size
    return path


def _headerless_raw(path: Path) -> Path:
    ev = _events(64, 48)
    path.write_bytes(b"% evt 2.0\n% end\n" + encode_evt2(ev.x, ev.y, ev.t, ev.p))  # no geometry, no plugin
    return path


def _dsec(path: Path, size: tuple[int, int] | None = None, w: int = 640, h: int = 480) -> Path:
    pytest.importorskip("h5py")
    ev = _events(w, h)
    return write_dsec(path, ev.x, ev.y, ev.t, ev.p, t_offset=int(ev.t[0]), size=size)


def _meta(w: int, h: int) -> dict:
    return {"format_version": 1, "event_camera": {"width": w, "height": h}}


# --- precedence ---------------------------------------------------------------------------------


def test_file_header_alone(tmp_path):
    assert resolve_sensor_size(_evt3(tmp_path / "e.raw")) == SensorSize(W, H, "file")


def test_all_sources_agree_file_named(tmp_path):
    s = resolve_sensor_size(_evt3(tmp_path / "e.raw"), _meta(W, H), W, H)
    assert s == SensorSize(W, H, "file") and tuple(s) == (W, H) and str(s) == "346x260"


def test_without_header_option_then_scene_json(tmp_path):
    p = _headerless_raw(tmp_path / "old.raw")
    assert resolve_sensor_size(p, None, W, H) == SensorSize(W, H, "given")
    assert resolve_sensor_size(p, _meta(W, H)) == SensorSize(W, H, "scene.json")
    assert resolve_sensor_size(p, _meta(W, H), W, H).source == "given"


# --- conflicts ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "file_size, given, scene, says",
    [
        ((W, H), (640, 480), None, ["the file header says 346x260", "--width/--height say 640x480"]),
        ((W, H), None, (640, 480), ["the file header says 346x260", "scene.json says event_camera 640x480"]),
        (None, (W, H), (640, 480), ["--width/--height say 346x260", "scene.json says event_camera 640x480"]),
    ],
    ids=["file-vs-option", "file-vs-scene.json", "option-vs-scene.json"],
)
def test_conflicts_name_both_sizes_and_sources(tmp_path, file_size, given, scene, says):
    p = _evt3(tmp_path / "e.raw") if file_size else _headerless_raw(tmp_path / "old.raw")
    with pytest.raises(SensorSizeError, match="conflict") as e:
        resolve_sensor_size(p, None if scene is None else _meta(*scene), *(given or (None, None)))
    assert isinstance(e.value, InputError) and e.value.path == str(p)
    for s in says:
        assert s in str(e.value)


def test_reader_refuses_a_size_that_contradicts_its_header(tmp_path):
    p = _evt3(tmp_path / "e.raw")
    with pytest.raises(InputError, match="file header says 346x260 but --width/--height say 640x480"):
        open_events(p, 640, 480)
    with open_events(p, W, H) as r:
        assert r.size_source == "file"


def test_half_and_non_positive_sizes(tmp_path):
    p = _headerless_raw(tmp_path / "old.raw")
    with pytest.raises(SensorSizeError, match="without height"):
        resolve_sensor_size(p, None, W, None)
    with pytest.raises(SensorSizeError, match="positive"):
        resolve_sensor_size(p, None, 0, H)
    with pytest.raises(SensorSizeError, match="scene.json event_camera.*positive"):
        resolve_sensor_size(p, _meta(-1, H))
    with pytest.raises(SensorSizeError, match="without width"):
        resolve_sensor_size(p, {"event_camera": {"height": H}})


# --- defaults and unknown sizes -----------------------------------------------------------------


def test_dsec_default_is_assumed_and_logged(tmp_path, caplog):
    p = _dsec(tmp_path / "dsec.h5")
    with open_events(p) as r:
        assert r.format == "dsec-h5" and (r.width, r.height, r.size_source) == (640, 480, "assumed")
    with caplog.at_level(logging.WARNING, logger="asyncevgs.events.size"):
        s = resolve_sensor_size(p)
    assert s == SensorSize(640, 480, "assumed")
    assert "assumed" in caplog.text and "--width/--height" in caplog.text and "scene.json" in caplog.text
    assert event_info(p).size_source == "assumed"
    # any stated size overrides the default, silently
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="asyncevgs.events.size"):
        assert resolve_sensor_size(p, _meta(800, 600)) == SensorSize(800, 600, "scene.json")
        assert resolve_sensor_size(p, None, 1280, 720) == SensorSize(1280, 720, "given")
    assert "assumed" not in caplog.text


def test_events_info_reports_the_source(tmp_path, capsys):
    p = _dsec(tmp_path / "dsec.h5")
    assert main(["events", "info", str(p), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["size_source"] == "assumed"
    assert main(["events", "info", str(_evt3(tmp_path / "e.raw"))]) == 0
    assert "346x260 (file)" in capsys.readouterr().out


def test_dsec_root_attributes_state_the_size(tmp_path):
    p = _dsec(tmp_path / "dsec.h5", size=(1280, 720), w=1280, h=720)
    with open_events(p) as r:
        assert (r.width, r.height, r.size_source) == (1280, 720, "file")
        assert len(r.load()) == 500  # x up to 1279 is inside the sensor
    assert resolve_sensor_size(p) == SensorSize(1280, 720, "file")
    with pytest.raises(SensorSizeError, match="file header says 1280x720 but scene.json says event_camera 640x480"):
        resolve_sensor_size(p, _meta(640, 480))


@pytest.mark.parametrize("kind", ["raw", "txt", "npz"])
def test_unknown_size_says_how_to_state_it(tmp_path, kind):
    if kind == "raw":
        p = _headerless_raw(tmp_path / "old.raw")
    elif kind == "txt":  # rpg text without its 'W H' line
        ev = _events()
        p = tmp_path / "e.txt"
        p.write_bytes(encode_rpg_text(ev.x, ev.y, ev.t, ev.p, W, H).split(b"\n", 1)[1])
    else:
        ev = _events()
        p = tmp_path / "e.npz"
        np.savez(p, x=ev.x, y=ev.y, t=ev.t, p=ev.p)
    with open_events(p) as r:
        assert r.width is None and r.size_source is None
    with pytest.raises(SensorSizeError, match=r"unknown.*give --width/--height or put event_camera.width/height in scene.json"):
        resolve_sensor_size(p)
    assert resolve_sensor_size(p, required=False) is None
    assert resolve_sensor_size(p, None, W, H) == SensorSize(W, H, "given")


@pytest.mark.parametrize("kind", ["dat", "txt", "npz", "h5"])
def test_346x260_in_other_formats(tmp_path, kind):
    ev = _events()
    if kind == "dat":
        p = tmp_path / "e.dat"
        p.write_bytes(encode_dat(ev.x, ev.y, ev.t, ev.p, W, H))
    elif kind == "txt":
        p = tmp_path / "e.txt"
        p.write_bytes(encode_rpg_text(ev.x, ev.y, ev.t, ev.p, W, H))
    elif kind == "npz":
        p = tmp_path / "e.npz"
        np.savez(p, x=ev.x, y=ev.y, t=ev.t, p=ev.p, width=W, height=H)
    else:
        p = tmp_path / "e.h5"
        write_events(p, ev, W, H)
    assert resolve_sensor_size(p, _meta(W, H)) == SensorSize(W, H, "file")
    with pytest.raises(SensorSizeError, match="346x260 but scene.json says event_camera 640x480"):
        resolve_sensor_size(p, _meta(640, 480))


def test_convert_refuses_a_contradicting_option(tmp_path, capsys):
    src = _evt3(tmp_path / "e.raw")
    assert main(["events", "convert", str(src), str(tmp_path / "o.h5"), "--width", "640", "--height", "480"]) == 1
    assert "conflict" in capsys.readouterr().err
    assert main(["events", "convert", str(_headerless_raw(tmp_path / "old.raw")), str(tmp_path / "o.h5")]) == 1
    assert "--width/--height" in capsys.readouterr().err
    assert main(["events", "convert", str(src), str(tmp_path / "o.h5")]) == 0
    assert resolve_sensor_size(tmp_path / "o.h5") == SensorSize(W, H, "file")


# --- stages: scene check, e2v run --------------------------------------------------------------


def _scene(root: Path, event_file: Path, meta: dict) -> Path:
    (root / "rgb").mkdir(parents=True)
    for i in range(2):
        Image.fromarray(np.zeros((24, 32, 3), np.uint8)).save(root / "rgb" / f"{i:04d}.png")
    (root / f"events{event_file.suffix}").write_bytes(event_file.read_bytes())
    (root / "scene.json").write_text(json.dumps({"rgb_camera": {"width": 32, "height": 24}, **meta}))
    return root


def test_check_scene_reports_a_conflict_and_still_scans(tmp_path):
    root = _scene(tmp_path / "s", _dsec(tmp_path / "d.h5", size=(1280, 720), w=1280, h=720), _meta(640, 480))
    rep = check_scene(root)
    assert any(p.startswith("events.h5: sensor size conflict") and "1280x720" in p and "640x480" in p for p in rep.problems), (
        rep.problems
    )
    assert rep.summary["events"]["count"] == 500 and rep.summary["events"]["size_source"] == "file"
    assert any("conflict" in p for p in check_scene(root, scan_events=False).problems)
    with pytest.raises(SensorSizeError, match="conflict"):
        scene_sensor_size(load_scene(root))


def test_check_scene_lists_assumed_and_scene_json_sizes(tmp_path):
    root = _scene(tmp_path / "a", _dsec(tmp_path / "d.h5"), {"format_version": 1})
    rep = check_scene(root)
    assert any("640x480 assumed" in line for line in rep.listing), rep.listing
    assert rep.summary["events"]["size_source"] == "assumed"
    root = _scene(tmp_path / "b", _headerless_raw(tmp_path / "old.raw"), _meta(64, 48))
    rep = check_scene(root)
    assert rep.ok, rep.problems
    assert any("64x48 (scene.json)" in line for line in rep.listing), rep.listing
    assert scene_sensor_size(load_scene(root)) == SensorSize(64, 48, "scene.json")


def test_e2v_run_refuses_a_conflicting_scene_json(tmp_path):
    from asyncevgs.e2v.run import E2VRunConfig, _resolve_input, run_e2v

    root = _scene(tmp_path / "s", _evt3(tmp_path / "e.raw"), _meta(640, 480))
    cfg = E2VRunConfig(method="hpf", progress=False)
    with pytest.raises(SensorSizeError, match="file header says 346x260 but scene.json says event_camera 640x480"):
        _resolve_input(root, cfg)
    with pytest.raises(InputError, match="conflict"):
        run_e2v(root, tmp_path / "out", cfg)
    assert not (tmp_path / "out" / "frames.json").exists()
    # scene.json wins over the option no more: they must agree too
    ok = _scene(tmp_path / "t", _headerless_raw(tmp_path / "old.raw"), _meta(64, 48))
    with pytest.raises(SensorSizeError, match="--width/--height say 80x60 but scene.json says event_camera 64x48"):
        _resolve_input(ok, E2VRunConfig(width=80, height=60))
    ev_path, size, n_frames, _ = _resolve_input(ok, cfg)
    assert ev_path.name == "events.raw" and size == SensorSize(64, 48, "scene.json") and n_frames == 2


def test_e2v_run_records_the_size_source(tmp_path):
    from asyncevgs.e2v.run import E2VRunConfig, run_e2v

    root = _scene(tmp_path / "s", _headerless_raw(tmp_path / "old.raw"), _meta(64, 48))
    s = run_e2v(root, tmp_path / "out", E2VRunConfig(method="hpf", preprocess=False, progress=False))
    meta = json.loads((tmp_path / "out" / "frames.json").read_text())
    assert (s["width"], s["height"], s["size_source"]) == (64, 48, "scene.json")
    assert (meta["width"], meta["height"], meta["size_source"]) == (64, 48, "scene.json")
