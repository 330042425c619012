"""``export_run``: one run folder to one standard format (the library behind ``asyncevgs export``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from asyncevgs.errors import InputError
from asyncevgs.export.run_folder import RunFolder, load_run, matrices

Format = Literal["ply", "colmap", "nerfstudio", "mp4"]
Cameras = Literal["all", "rgb", "event"]


@dataclass
class ExportConfig:
    cameras: Cameras = "all"  # colmap / nerfstudio: which cameras go in
    scene: Path | None = None  # the scene folder, where the poses folder does not record it (nerfstudio paths)
    num_frames: int = 120  # mp4: frames of the fly-through
    fps: float = 30.0  # mp4
    width: int | None = None  # mp4 width (default: the run's training width)
    smooth: float = 2.0  # mp4: Gaussian smoothing of the camera path, in cameras (0: none)
    overwrite: bool = False


def output_path(fmt: Format, out: Path) -> Path:
    """The file the format writes: colmap writes cameras.txt (and the rest) into the folder ``out``;
    nerfstudio writes ``out`` when it ends in .json, else ``out``/transforms.json."""
    if fmt == "colmap":
        return out / "cameras.txt"
    if fmt == "nerfstudio" and out.suffix.lower() != ".json":
        return out / "transforms.json"
    return out


def chosen(run: RunFolder, cameras: Cameras) -> list[dict[str, Any]]:
    frames = run.frames if cameras == "all" else [f for f in run.frames if f["camera"] == cameras]
    if not frames:
        raise InputError(f"has no {cameras} camera", run.root / "cameras.json")
    return frames


def export_run(run_dir: str | Path, fmt: Format, out: str | Path, cfg: ExportConfig | None = None) -> dict[str, Any]:
    """Write ``fmt`` of the run folder ``run_dir`` to ``out``; returns what was written (path, counts)."""
    cfg = cfg or ExportConfig()
    out = Path(out)
    target = output_path(fmt, out)
    if target.exists() and not cfg.overwrite:
        raise InputError("exists (use --overwrite to replace it)", target)
    run = load_run(run_dir, cfg.scene)
    if fmt == "ply":
        from asyncevgs.export.ply import write_inria_ply

        return {"path": str(target), "gaussians": write_inria_ply(target, run.params)}
    if fmt == "colmap":
        from asyncevgs.export.colmap import dc_colours, write_colmap

        frames = chosen(run, cfg.cameras)
        means = run.params["means"].numpy()
        write_colmap(out, frames, means, dc_colours(run.params["sh0"].numpy()))
        return {"path": str(out), "images": len(frames), "points": len(means)}
    if fmt == "nerfstudio":
        return _nerfstudio(run, target, cfg)
    if fmt == "mp4":
        return _mp4(run, target, cfg)
    raise InputError(f"unknown export format {fmt!r} (ply, colmap, nerfstudio, mp4)")


def _nerfstudio(run: RunFolder, target: Path, cfg: ExportConfig) -> dict[str, Any]:
    from asyncevgs.export.nerfstudio import transforms_json
    from asyncevgs.fileio import write_json

    frames = chosen(run, cfg.cameras)
    paths = [run.image_path(f) for f in frames]
    missing = [f["name"] for f, p in zip(frames, paths) if p is None]
    if missing:
        where = (
            "scene folder (give --scene)"
            if any(f["camera"] == "rgb" for f in frames if f["name"] in missing)
            else "poses folder (summary.json's poses_dir)"
        )
        raise InputError(f"cannot locate the images of {len(missing)} camera(s) ({missing[0]}, ...): unknown {where}", run.root)
    base = target.parent.resolve()
    obj = transforms_json(frames, paths, base)
    write_json(target, obj)
    return {"path": str(target), "frames": len(frames)}


def _mp4(run: RunFolder, target: Path, cfg: ExportConfig) -> dict[str, Any]:
    from asyncevgs.export.flythrough import render_path, smooth_path, video_size, write_mp4

    rgb = run.rgb_frames()
    T, Ks = matrices(rgb)
    w, h = int(rgb[0]["width"]), int(rgb[0]["height"])
    train_w = (run.summary.get("resolution") or [None])[0]
    W, H = video_size(w, h, cfg.width or train_w)
    path = smooth_path(T, cfg.num_frames, cfg.smooth)
    n = write_mp4(target, render_path(run.params, run.sh_degree, path, Ks[0], w, h, W, H), (W, H), cfg.fps)
    return {"path": str(target), "frames": n, "size": [W, H], "fps": cfg.fps}
