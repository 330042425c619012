"""``asyncevgs view``: what the page holds (splats, two kinds of frusta, points, the time slider), and a
screenshot in headless Chromium that shows the splats (pixel variance well above an empty scene's)."""

from __future__ import annotations

import json
import shutil
import socket
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asyncevgs.cli import main
from asyncevgs.view import (
    EVENT_COLOUR,
    RGB_COLOUR,
    ViewData,
    build_scene,
    covariances,
    find_browser,
    screenshot,
    view_data,
)
from asyncevgs.view import serve as serve_view


@pytest.fixture(scope="module")
def run_with_events(trained_toy_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The toy run with event views added to its cameras.json (the toy scene has no events)."""
    run = tmp_path_factory.mktemp("view") / "run"
    shutil.copytree(trained_toy_run, run)
    cams = json.loads((run / "cameras.json").read_text())
    events = [
        {
            **f,
            "name": f"event/{i:06d}",
            "camera": "event",
            "t_us": 1000 + 33_000 * i,
            "file": f"event_frames/{i:06d}.png",
        }
        for i, f in enumerate(cams)
    ]
    (run / "cameras.json").write_text(json.dumps(cams + events))
    return run


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_data_holds_splats_cameras_points(run_with_events: Path) -> None:
    import torch

    from asyncevgs.train import checkpoint as ckpt

    d = view_data(run_with_events)
    p = ckpt.load(run_with_events / "splats.ckpt")["params"]
    n = len(p["means"])
    assert d.centers.shape == (n, 3) and d.covariances.shape == (n, 3, 3) and d.opacities.shape == (n, 1)
    assert np.allclose(d.opacities[:, 0], torch.sigmoid(p["opacities"]).numpy(), atol=1e-6)
    assert (np.linalg.eigvalsh(d.covariances.astype(np.float64)) > 0).all()
    assert [c.camera for c in d.cameras].count("rgb") == 6 and len(d.event_cameras()) == 6
    assert d.points is not None and len(d.points[0]) > 0  # the poses folder's points.ply, via summary.json
    f = json.loads((run_with_events / "cameras.json").read_text())[0]
    T = np.asarray(f["camera_from_world"])
    assert np.allclose(d.cameras[0].position, -T[:3, :3].T @ T[:3, 3])
    # R diag(s^2) R^T: an axis-aligned Gaussian rotated 90 degrees about z swaps its x and y variances
    q = np.array([[np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]])
    assert np.allclose(covariances(np.log([[1.0, 2.0, 3.0]]), q)[0], np.diag([4.0, 1.0, 9.0]), atol=1e-12)
    assert RGB_COLOUR != EVENT_COLOUR


class _Recorder:
    """Stands in for a viser server: records the nodes and controls added."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str, dict]] = []
        outer = self

        class Handle:
            def __init__(self, **kw) -> None:
                self.__dict__.update(kw)
                self.value = kw.get("initial_value")

            def on_update(self, fn) -> None:
                self.callback = fn

        class Api:
            def __getattr__(self, kind):
                def add(name="", *args, **kw):
                    outer.calls.append((kind, name, kw))
                    return Handle(**kw)

                return add

        self.scene, self.gui = Api(), Api()
        self.initial_camera = Handle()


def test_build_scene_adds_two_colours_of_frusta_and_a_time_slider(run_with_events: Path) -> None:
    rec = _Recorder()
    h = build_scene(rec, view_data(run_with_events))
    kinds = [c[0] for c in rec.calls]
    assert kinds.count("add_gaussian_splats") == 1 and kinds.count("add_point_cloud") == 1
    frusta = [c for c in rec.calls if c[0] == "add_camera_frustum" and c[1] != "/cameras/current"]
    assert {c[2]["color"] for c in frusta if c[1].startswith("/cameras/rgb/")} == {RGB_COLOUR}
    assert {c[2]["color"] for c in frusta if c[1].startswith("/cameras/event/")} == {EVENT_COLOUR}
    assert len(frusta) == 12
    s = h["time_slider"]
    assert (s.min, s.max, s.initial_value) == (1000, 1000 + 5 * 33_000, 1000)
    s.value = 1000 + 2 * 33_000 + 10_000  # the nearest event view is number 2
    s.callback(None)
    assert h["event_label"].value == f"event/000002 at {1000 + 2 * 33_000} us"


def _variance(png: Path) -> float:
    return float(np.asarray(Image.open(png).convert("RGB"), np.float64).var())


@pytest.mark.slow
def test_screenshot_in_headless_chromium_shows_the_splats(run_with_events: Path, tmp_path: Path) -> None:
    if find_browser() is None:
        pytest.skip("no chromium (Debian: apt-get install chromium)")
    shot = tmp_path / "run.png"
    assert main(["view", str(run_with_events), "--port", str(_free_port()), "--screenshot", str(shot)]) == 0
    empty = ViewData(*(np.zeros(s, np.float32) for s in ((0, 3), (0, 3, 3), (0, 3), (0, 1))))
    server = serve_view(empty, port=_free_port())
    try:
        screenshot(f"http://127.0.0.1:{server.get_port()}/", tmp_path / "empty.png")
    finally:
        server.stop()
    v_run, v_empty = _variance(shot), _variance(tmp_path / "empty.png")
    assert Image.open(shot).size == (1024, 768)
    assert v_run > 2.0 * v_empty, (v_run, v_empty)
