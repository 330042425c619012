"""The ``e2v run`` stage and CLI on small synthetic streams and on a real recording."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from asyncevgs.cli import main
from asyncevgs.e2v.checkpoint import SHIPPED_WEIGHTS, save_checkpoint
from asyncevgs.e2v.models import FireNet, FireNetConfig
from asyncevgs.e2v.run import E2VRunConfig, run_e2v
from asyncevgs.e2v.training.data import SequenceConfig, make_sequence
from asyncevgs.events import write_events
from asyncevgs.fileio import write_image, write_json


@pytest.fixture(scope="module")
def stream(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    seq = make_sequence(1, SequenceConfig(width=40, height=30, num_windows=8, noise="clean"), "heldout")
    path = tmp_path_factory.mktemp("ev") / "events.h5"
    write_events(path, seq.events, 40, 30)
    return path, len(seq.events)


def _frames(out: Path) -> list[dict]:
    meta = json.loads((out / "frames.json").read_text())
    return meta["frames"]


@pytest.mark.parametrize("method", ["hpf", "learned"])
def test_run_file_num_frames(stream: tuple[Path, int], tmp_path: Path, method: str) -> None:
    if method == "learned" and not SHIPPED_WEIGHTS.is_file():
        pytest.skip("shipped weights not built")
    path, n = stream
    rc = main(["e2v", "run", str(path), "--out", str(tmp_path), "--method", method, "--num-frames", "5"])
    assert rc == 0
    fr = _frames(tmp_path)
    assert len(fr) == 5
    ts = [f["t_us"] for f in fr]
    assert ts == sorted(ts) and len(set(ts)) == 5
    for f in fr:
        assert f["t0_us"] < f["t1_us"] == f["t_us"]
        img = np.array(Image.open(tmp_path / f["file"]))
        assert img.shape == (30, 40) and img.dtype == np.uint8 and img.std() > 1  # not constant


def test_run_checkpoint_duration_windows_every_window(stream: tuple[Path, int], tmp_path: Path) -> None:
    path, n = stream
    torch.manual_seed(0)
    ck = tmp_path / "fire.pt"
    save_checkpoint(ck, FireNet(FireNetConfig(final_activation="sigmoid")))
    out = tmp_path / "out"
    s = run_e2v(path, out, E2VRunConfig(method="checkpoint", checkpoint=ck, window_us=20_000, preprocess=False, progress=False))
    fr = _frames(out)
    assert s["num_frames"] == s["windows"] == len(fr)
    assert all(f["t1_us"] - f["t0_us"] == 20_000 for f in fr)
    assert sum(f["num_events"] for f in fr) == n  # every event in exactly one window
    # deterministic: same bytes again
    out2 = tmp_path / "out2"
    run_e2v(path, out2, E2VRunConfig(method="checkpoint", checkpoint=ck, window_us=20_000, preprocess=False, progress=False))
    assert (out / fr[-1]["file"]).read_bytes() == (out2 / fr[-1]["file"]).read_bytes()


def test_run_scene_folder(stream: tuple[Path, int], tmp_path: Path) -> None:
    path, _ = stream
    scene = tmp_path / "scene"
    (scene / "rgb").mkdir(parents=True)
    for i in range(4):
        write_image(scene / "rgb" / f"{i:03d}.png", np.zeros((8, 8, 3), np.uint8))
    (scene / "events.h5").write_bytes(path.read_bytes())
    write_json(
        scene / "scene.json", {"format_version": 1, "event_camera": {"width": 40, "height": 30, "contrast_threshold": 0.25}}
    )
    out = tmp_path / "frames"
    assert main(["e2v", "run", str(scene), "--out", str(out), "--method", "hpf"]) == 0
    meta = json.loads((out / "frames.json").read_text())
    assert len(meta["frames"]) == 4  # as many as RGB frames
    assert meta["hpf"]["contrast"] == 0.25
    # derived files never go into the scene folder
    assert main(["e2v", "run", str(scene), "--out", str(scene / "x"), "--method", "hpf"]) == 1


def test_run_errors(tmp_path: Path, stream: tuple[Path, int]) -> None:
    path, _ = stream
    assert main(["e2v", "run", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "o")]) == 1
    assert main(["e2v", "run", str(path), "--out", str(tmp_path / "o"), "--method", "checkpoint"]) == 1
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"junk")
    assert main(["e2v", "run", str(path), "--out", str(tmp_path / "o"), "--method", "checkpoint", "--checkpoint", str(bad)]) == 1
    assert main(["e2v", "run", str(path), "--out", str(tmp_path / "o"), "--num-frames", "0"]) == 1


def test_run_real_recording(real_events_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "real"
    s = run_e2v(real_events_dir / "evt3_640x480_triggers.raw", out, E2VRunConfig(method="hpf", num_frames=6, progress=False))
    assert s["num_frames"] == 6 and (s["width"], s["height"]) == (640, 480)
    for f in _frames(out):
        img = np.array(Image.open(out / f["file"])).astype(float)
        assert np.isfinite(img).all() and img.std() > 2 and (img >= 254).mean() < 0.5


def test_run_with_e2vid_checkpoint(stream: tuple[Path, int], tmp_path: Path) -> None:
    from asyncevgs.e2v.models import E2VIDConfig, E2VIDRecurrent

    torch.manual_seed(0)
    ck = tmp_path / "e2vid.pth.tar"
    save_checkpoint(ck, E2VIDRecurrent(E2VIDConfig(base_num_channels=8)).eval())
    path, _ = stream
    out = tmp_path / "o"
    assert (
        main(
            [
                "e2v",
                "run",
                str(path),
                "--out",
                str(out),
                "--method",
                "checkpoint",
                "--checkpoint",
                str(ck),
                "--num-frames",
                "3",
                "--threads",
                "1",
            ]
        )
        == 0
    )
    assert len(_frames(out)) == 3
