"""``asyncevgs capture``: a video made from a simulated scene's frames (ffmpeg, imageio-ffmpeg's binary)
becomes a valid scene folder with the frames' times; real EVT3 recordings come in by link or
conversion; rotated videos, timestamp-less variable rates and unknown sensor sizes are refused."""

from __future__ import annotations

import json
import subprocess
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asyncevgs.capture.folder import CaptureConfig, capture, select_frames
from asyncevgs.capture.video import Frame, estimate_K, frame_times
from asyncevgs.cli import main
from asyncevgs.errors import InputError
from asyncevgs.events import open_events
from asyncevgs.scene import check_scene

FPS = 15


def ffmpeg(*args: str) -> None:
    import imageio_ffmpeg

    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", *args], check=True)


@pytest.fixture(scope="module")
def sim(event_scene: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the simulated scene, an H.264 mp4 of its rgb/ frames at 15 fps)."""
    scene = event_scene[0]
    video = tmp_path_factory.mktemp("video") / "sim.mp4"
    ffmpeg(
        "-framerate",
        str(FPS),
        "-i",
        str(scene / "rgb" / "%06d.png"),
        "-c:v",
        "libx264",
        "-crf",
        "8",
        "-pix_fmt",
        "yuv420p",
        str(video),
    )
    return scene, video


def _frames(out: Path) -> list[dict]:
    return json.loads((out / "scene.json").read_text())["rgb_camera"]["frames"]


def test_simulated_video_gives_a_valid_scene_with_the_frame_times(sim: tuple[Path, Path], tmp_path: Path) -> None:
    scene, video = sim
    out = tmp_path / "scene"
    meta = capture(video, scene / "events.h5", out)
    rep = check_scene(out)  # full scan of the linked event file
    assert rep.ok, rep.problems
    src = sorted((scene / "rgb").glob("*.png"))
    frames = _frames(out)
    assert [f["file"] for f in frames] == [f"rgb/{i:06d}.png" for i in range(len(src))]
    t = np.array([f["t_s"] for f in frames])
    assert t[0] == 0.0 and np.allclose(np.diff(t), 1 / FPS, atol=1e-6)
    rc, ec = meta["rgb_camera"], meta["event_camera"]
    assert rc["fps"] == pytest.approx(FPS) and rc["t_s_at"] == "exposure_start" and "exposure_s" not in frames[0]
    assert "K" not in rc and rc["K_source"].startswith("estimate") and np.allclose(rc["K_estimate"], estimate_K(96, 64))
    sim_meta = json.loads((scene / "scene.json").read_text())["event_camera"]
    assert (ec["width"], ec["height"], ec["size_source"]) == (sim_meta["width"], sim_meta["height"], "file")
    assert (out / "events.h5").is_symlink() and (out / "events.h5").resolve() == (scene / "events.h5").resolve()
    # the same pictures in the same order, but for the codec's loss (4:2:0 chroma at 96x64)
    A = [np.asarray(Image.open(a).convert("RGB"), float) for a in src]
    B = [np.asarray(Image.open(b), float) for b in sorted((out / "rgb").glob("*.png"))]
    err = np.array([[np.abs(a - b).mean() for b in B] for a in A])
    assert err.diagonal().max() < 10 and (err.argmin(axis=1) == np.arange(len(A))).all(), err.round(1)


def test_fps_max_start_end_and_exposure(sim: tuple[Path, Path], tmp_path: Path) -> None:
    scene, video = sim
    capture(video, scene / "events.h5", tmp_path / "a", CaptureConfig(fps_max=FPS / 2, exposure_s=0.02))
    f = _frames(tmp_path / "a")
    assert [x["video_frame"] for x in f] == [0, 2, 4] and all(x["exposure_s"] == 0.02 for x in f)
    capture(video, scene / "events.h5", tmp_path / "b", CaptureConfig(start_s=0.1, end_s=0.3))
    assert [x["video_frame"] for x in _frames(tmp_path / "b")] == [2, 3, 4]  # [0.1, 0.3) s after the first frame
    assert check_scene(tmp_path / "b", scan_events=False).ok
    with pytest.raises(InputError, match="no frame"):
        capture(video, scene / "events.h5", tmp_path / "c", CaptureConfig(start_s=5.0))
    assert not (tmp_path / "c").exists()
    with pytest.raises(InputError, match="exists"):
        capture(video, scene / "events.h5", tmp_path / "a")


def test_real_evt3_recordings_link_and_convert(sim: tuple[Path, Path], real_events_dir: Path, tmp_path: Path) -> None:
    _, video = sim
    for name, size in (("evt3_1280x720_trigger.raw", (1280, 720)), ("evt3_640x480_triggers.raw", (640, 480))):
        src = real_events_dir / name
        out = tmp_path / name
        ec = capture(video, src, out)["event_camera"]
        assert (ec["width"], ec["height"], ec["size_source"], ec["format"]) == (*size, "file", "evt3")
        rep = check_scene(out)
        assert rep.ok, rep.problems
        assert (out / "events.raw").is_symlink() and rep.summary["events"]["count"] > 80_000
    src = real_events_dir / "evt3_1280x720_trigger.raw"
    capture(video, src, tmp_path / "h5", CaptureConfig(event_file="h5"))
    with open_events(src) as a, open_events(tmp_path / "h5" / "events.h5") as b:
        ea, eb = a.load(), b.load()
        assert len(eb.t) == 82_469 and np.array_equal(ea.t, eb.t) and np.array_equal(ea.x, eb.x)
        assert (b.width, b.height) == (1280, 720)
    local = tmp_path / "rec.raw"  # a hard link needs the same file system
    local.write_bytes(src.read_bytes())
    capture(video, local, tmp_path / "hard", CaptureConfig(event_file="hardlink"))
    link = tmp_path / "hard" / "events.raw"
    assert not link.is_symlink() and link.stat().st_ino == local.stat().st_ino


def test_metadata_focal_length_gives_K(sim: tuple[Path, Path], tmp_path: Path) -> None:
    scene, video = sim
    mov = tmp_path / "phone.mov"
    ffmpeg(
        "-i",
        str(video),
        "-c",
        "copy",
        "-movflags",
        "use_metadata_tags",
        "-metadata",
        "com.apple.quicktime.camera.focal_length.35mm_equivalent=52",
        "-metadata",
        "com.apple.quicktime.model=iPhone 15",
        str(mov),
    )
    rc = capture(mov, scene / "events.h5", tmp_path / "s")["rgb_camera"]
    f = 52 * np.hypot(96, 64) / np.hypot(36, 24)
    assert np.allclose(rc["K"], [[f, 0, 48], [0, f, 32], [0, 0, 1]]) and "K_estimate" not in rc
    assert "metadata" in rc["K_source"] and rc["video"]["metadata"]["com.apple.quicktime.model"] == "iPhone 15"


def test_refusals_rotation_timestamps_sensor_size(sim: tuple[Path, Path], tmp_path: Path, capsys) -> None:
    scene, video = sim
    rot = tmp_path / "rot.mp4"
    ffmpeg("-display_rotation", "90", "-i", str(video), "-c", "copy", str(rot))
    with pytest.raises(InputError, match="rotated video.*90 degrees"):
        capture(rot, scene / "events.h5", tmp_path / "a")
    raw = tmp_path / "raw.h264"  # an elementary stream: no timestamps, and the demuxer guesses its own rate
    ffmpeg("-i", str(video), "-c", "copy", "-f", "h264", str(raw))
    with pytest.raises(InputError, match="variable frame rate without timestamps"):
        capture(raw, scene / "events.h5", tmp_path / "a")
    capture(raw, scene / "events.h5", tmp_path / "b", CaptureConfig(fps=10))
    assert np.allclose(np.diff([f["t_s"] for f in _frames(tmp_path / "b")]), 0.1)
    npz = tmp_path / "ev.npz"  # an event file that states no sensor size
    np.savez(
        npz,
        x=np.array([1, 2], np.uint16),
        y=np.array([3, 4], np.uint16),
        t=np.array([10, 20]),
        p=np.array([1, -1], np.int8),
    )
    with pytest.raises(InputError, match="unknown event sensor size.*--width/--height"):
        capture(video, npz, tmp_path / "c")
    ec = capture(video, npz, tmp_path / "c", CaptureConfig(width=32, height=24))["event_camera"]
    assert (ec["width"], ec["height"], ec["size_source"]) == (32, 24, "given") and check_scene(tmp_path / "c").ok
    assert not (tmp_path / "a").exists()
    # the command line: one line, exit code 1
    assert main(["capture", str(rot), str(scene / "events.h5"), "--out", str(tmp_path / "d")]) == 1
    assert "rotated video" in capsys.readouterr().err
    assert main(["capture", str(video), str(scene / "events.h5"), "--out", str(tmp_path / "d"), "--fps-max", "0"]) == 1
    assert (
        main(
            [
                "capture",
                str(video),
                str(scene / "events.h5"),
                "--out",
                str(tmp_path / "d"),
                "--start",
                "2",
                "--end",
                "1",
            ]
        )
        == 1
    )
    assert main(["capture", str(video), str(scene / "events.h5"), "--out", str(tmp_path / "d")]) == 0
    assert "6 frames 96x64" in capsys.readouterr().out


def test_frame_times_and_selection_rules() -> None:
    tb, p = Fraction(1, 90000), Path("v.mov")
    assert list(frame_times([0, 3003, 6006], tb, [], None, p)) == pytest.approx([0, 3003 / 90000, 6006 / 90000])
    assert list(frame_times([None] * 3, tb, [Fraction(30), Fraction(30)], None, p)) == pytest.approx([0, 1 / 30, 2 / 30])
    with pytest.raises(InputError, match="variable frame rate"):
        list(frame_times([None] * 3, tb, [Fraction(24), Fraction(30)], None, p))
    with pytest.raises(InputError, match="frame 1 has no presentation timestamp"):
        list(frame_times([0, None], tb, [], None, p))
    with pytest.raises(InputError, match="does not increase"):
        list(frame_times([0, 3003, 3003], tb, [], None, p))
    # 30 fps with +-1 ms jitter, at most 15 fps: every second frame
    t = np.arange(12) / 30 + np.tile([0.0, 0.001, -0.001], 4)
    kept = [f.index for f in select_frames((Frame(i, float(x), None) for i, x in enumerate(t)), fps_max=15)]
    assert kept == [0, 2, 4, 6, 8, 10]
