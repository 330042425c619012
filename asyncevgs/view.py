"""``asyncevgs view RUN``: a run in the browser (viser).

What the page shows: the trained splats (``add_gaussian_splats``: centres, covariances R S S^T R^T,
base colours from the degree-0 SH, opacities), the RGB cameras' frusta in orange and the event
views' in blue (cameras.json's ``camera``), the initial points of the poses folder (``points.ply``,
found through summary.json's ``poses_dir``) and, where the run has event views, a time slider over
their ``t_us``: the event view nearest the chosen time is marked by a larger white frustum that shows
its E2V frame. viser's frustum takes OpenCV camera axes, as ours. The server listens on 127.0.0.1
unless ``--host`` says otherwise.

``--screenshot PNG`` serves, photographs the page in headless Chromium (Debian's ``chromium``:
software WebGL through SwiftShader) and exits: what the tests use, and a quick look without a browser.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from asyncevgs.errors import AsyncEvGSError

RGB_COLOUR = (240, 130, 20)  # orange
EVENT_COLOUR = (30, 110, 240)  # blue
CURRENT_COLOUR = (255, 255, 255)
BROWSERS = ("chromium", "chromium-browser", "google-chrome")


@dataclass
class Camera:
    name: str
    camera: str  # rgb | event
    wxyz: np.ndarray  # world_from_camera rotation (OpenCV axes)
    position: np.ndarray  # camera centre in the world
    fov: float  # vertical field of view, radians
    aspect: float  # width / height
    t_us: int | None = None
    image: Path | None = None  # its picture where it is on disk


@dataclass
class ViewData:
    """Everything the page shows, as plain arrays (see the module docstring)."""

    centers: np.ndarray  # [N, 3] float32
    covariances: np.ndarray  # [N, 3, 3] float32
    rgbs: np.ndarray  # [N, 3] float32 in [0, 1]
    opacities: np.ndarray  # [N, 1] float32 in [0, 1]
    cameras: list[Camera] = field(default_factory=list)
    points: tuple[np.ndarray, np.ndarray] | None = None  # ([M, 3] xyz, [M, 3] uint8 colours)
    scale: float = 1.0  # extent of the camera centres (frustum size)

    def event_cameras(self) -> list[Camera]:
        return sorted((c for c in self.cameras if c.camera == "event"), key=lambda c: c.t_us or 0)


def covariances(log_scales: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """[N, 3, 3] world covariances R diag(s^2) R^T of Gaussians with log scales and wxyz quaternions."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(quats, np.float64)
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy: xyzw, normalises
    s2 = np.exp(2.0 * np.asarray(log_scales, np.float64))
    return np.einsum("nij,nj,nkj->nik", R, s2, R)


def camera_of(frame: dict[str, Any], image: Path | None) -> Camera:
    from scipy.spatial.transform import Rotation

    T = np.asarray(frame["camera_from_world"], np.float64)
    R_wc = T[:3, :3].T
    x, y, z, w = Rotation.from_matrix(R_wc).as_quat()
    K = np.asarray(frame["K"], np.float64)
    fov = 2.0 * np.arctan(0.5 * frame["height"] / K[1, 1])
    return Camera(
        frame["name"],
        frame["camera"],
        np.array([w, x, y, z]),
        -R_wc @ T[:3, 3],
        float(fov),
        frame["width"] / frame["height"],
        frame.get("t_us"),
        image if image is not None and image.is_file() else None,
    )


def view_data(run_dir: str | Path) -> ViewData:
    """The page's content of a run folder (``asyncevgs.export.run_folder.load_run``)."""
    from asyncevgs.export.colmap import SH_C0
    from asyncevgs.export.run_folder import load_run
    from asyncevgs.poses.ply import read_points_ply

    run = load_run(run_dir)
    p = {k: v.detach().cpu().double().numpy() for k, v in run.params.items()}
    rgbs = np.clip(0.5 + SH_C0 * p["sh0"].reshape(-1, 3), 0.0, 1.0)
    cams = [camera_of(f, run.image_path(f)) for f in run.frames]
    centres = np.array([c.position for c in cams])
    scale = float(np.linalg.norm(np.ptp(centres, axis=0))) or 1.0
    points = None
    if run.points_path() is not None:
        pc = read_points_ply(run.points_path())
        points = (np.asarray(pc.xyz, np.float32), np.asarray(pc.rgb, np.uint8))
    return ViewData(
        p["means"].astype(np.float32),
        covariances(p["scales"], p["quats"]).astype(np.float32),
        rgbs.astype(np.float32),
        (1.0 / (1.0 + np.exp(-p["opacities"]))).reshape(-1, 1).astype(np.float32),
        cams,
        points,
        scale,
    )


def _image(path: Path | None) -> np.ndarray | None:
    if path is None:
        return None
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def build_scene(server: Any, data: ViewData) -> dict[str, Any]:
    """Add the data's nodes and controls to a viser server; returns the handles by name."""
    h: dict[str, Any] = {}
    if len(data.centers):
        h["splats"] = server.scene.add_gaussian_splats("/splats", data.centers, data.covariances, data.rgbs, data.opacities)
    if data.points is not None and len(data.points[0]):
        h["points"] = server.scene.add_point_cloud(
            "/initial_points", data.points[0], data.points[1], point_size=0.004 * data.scale, visible=False
        )
        h["points_toggle"] = server.gui.add_checkbox("initial points", initial_value=False)
        h["points_toggle"].on_update(lambda _: setattr(h["points"], "visible", h["points_toggle"].value))
    size = 0.04 * data.scale
    for c in data.cameras:
        colour = RGB_COLOUR if c.camera == "rgb" else EVENT_COLOUR
        server.scene.add_camera_frustum(
            f"/cameras/{c.camera}/{c.name}",
            fov=c.fov,
            aspect=c.aspect,
            scale=size,
            color=colour,
            wxyz=c.wxyz,
            position=c.position,
            thickness=0.02 * size,
        )
    ev = data.event_cameras()
    if ev:
        times = np.array([c.t_us for c in ev], np.int64)
        label = server.gui.add_text("event view", initial_value="", disabled=True)
        slider = server.gui.add_slider(
            "t_us (event clock)",
            min=int(times[0]),
            max=int(max(times[-1], times[0] + 1)),
            step=1,
            initial_value=int(times[0]),
        )
        h["time_slider"], h["event_label"] = slider, label

        def show(t: int) -> None:
            c = ev[int(np.argmin(np.abs(times - t)))]
            h["current"] = server.scene.add_camera_frustum(
                "/cameras/current",
                fov=c.fov,
                aspect=c.aspect,
                scale=2.0 * size,
                color=CURRENT_COLOUR,
                wxyz=c.wxyz,
                position=c.position,
                image=_image(c.image),
                thickness=0.03 * size,
            )
            label.value = f"{c.name} at {c.t_us} us"

        slider.on_update(lambda _: show(int(slider.value)))
        show(int(times[0]))
    rgb = [c for c in data.cameras if c.camera == "rgb"]
    if rgb:  # start behind the first RGB camera, looking where it looks, its up (-y) up
        from scipy.spatial.transform import Rotation

        c = rgb[0]
        R = Rotation.from_quat(np.r_[c.wxyz[1:], c.wxyz[0]]).as_matrix()
        target = np.median(data.centers, axis=0) if len(data.centers) else c.position + R[:, 2] * data.scale
        server.initial_camera.position = tuple(c.position - 0.5 * data.scale * R[:, 2])
        server.initial_camera.look_at = tuple(target)
        server.initial_camera.up = tuple(-R[:, 1])
        server.scene.set_up_direction(tuple(-R[:, 1]))
    return h


def serve(data: ViewData, host: str = "127.0.0.1", port: int = 8080) -> Any:
    """A running viser server showing ``data`` (``server.get_port()`` says where; ``server.stop()`` ends it)."""
    import viser

    server = viser.ViserServer(host=host, port=port, verbose=False)
    build_scene(server, data)
    return server


def find_browser() -> str | None:
    """The headless-capable Chromium on PATH, None where there is none."""
    return next((b for b in map(shutil.which, BROWSERS) if b), None)


def screenshot(url: str, png: str | Path, size: tuple[int, int] = (1024, 768), budget_ms: int = 10000) -> Path:
    """Photograph ``url`` in headless Chromium (software WebGL) into ``png``, giving the page
    ``budget_ms`` of virtual time to load. AsyncEvGSError where no Chromium is installed or it fails."""
    browser = find_browser()
    if browser is None:
        raise AsyncEvGSError("no Chromium found for --screenshot (Debian: apt-get install chromium)")
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="asyncevgs-chromium-") as profile:
        shot = Path(profile) / "shot.png"
        cmd = [
            browser,
            "--headless",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--hide-scrollbars",
            "--no-first-run",
            f"--user-data-dir={profile}/user",
            f"--window-size={size[0]},{size[1]}",
            f"--virtual-time-budget={budget_ms}",
            f"--screenshot={shot}",
            url,
        ]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=120 + budget_ms / 1000)
        except subprocess.TimeoutExpired:
            raise AsyncEvGSError(f"{browser} did not finish the screenshot of {url} in time") from None
        if r.returncode != 0 or not shot.is_file():
            raise AsyncEvGSError(f"{browser} failed on {url} (exit {r.returncode}): {r.stderr.strip()[-300:]}")
        os.replace(shot, png) if shot.stat().st_dev == png.parent.stat().st_dev else shutil.move(shot, png)
    return png


@dataclass
class View:
    """Show a run in the browser: splats, RGB (orange) and event (blue) camera frusta, the initial points
    and a time slider over the event views.

    Serves until Ctrl-C on 127.0.0.1 (only this machine) unless --host says otherwise (0.0.0.0: every
    interface). --screenshot PNG photographs the page in headless Chromium instead and exits.
    """

    run_dir: tyro.conf.Positional[Path]
    """The run folder (asyncevgs train --out)."""
    host: str = "127.0.0.1"
    """Interface to listen on."""
    port: int = 8080
    """Port to listen on (viser takes the next free one where it is taken)."""
    screenshot: Path | None = None
    """Write a screenshot of the page (headless Chromium) to this PNG and exit."""

    def run(self) -> int:
        data = view_data(self.run_dir)
        server = serve(data, self.host, self.port)
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        url = f"http://{host}:{server.get_port()}/"
        try:
            if self.screenshot is not None:
                screenshot(url, self.screenshot)
                print(f"wrote {self.screenshot}")
                return 0
            n_ev = len(data.event_cameras())
            print(
                f"viewing {self.run_dir}: {len(data.centers):,} splats, {len(data.cameras) - n_ev} RGB and {n_ev} event "
                f"cameras at {url} (Ctrl-C to stop)",
                file=sys.stderr,
            )
            while True:
                time.sleep(3600)
        finally:
            server.stop()


COMMAND = View
