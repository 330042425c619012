"""The ``vggt`` pose backend: cameras and dense points from VGGT (facebookresearch/vggt).

VGGT estimates every frame of one batch jointly in one forward pass: per frame a pose encoding
(decoded by the package's ``pose_encoding_to_extri_intri`` into OpenCV camera_from_world [3, 4] and
K [3, 3] at network resolution), a depth map and its confidence. This module does what is ours:

- ``preprocess``: the official loader's 518 px geometry, re-implemented so each frame's
  ``Transform`` (original pixel -> network pixel) is known exactly. ``crop`` (default): width 518,
  height by aspect rounded to a multiple of 14, centre-cropped to 518 when taller. ``pad``: the
  longer side 518, the shorter by aspect rounded to a multiple of 14, centre-padded to 518 x 518.
  **Mixed aspect ratios** (RGB 16:9 beside an event camera's 4:3): VGGT takes one size per batch,
  so frames smaller than the largest are then centre-padded with white to the common size, as the
  official loader does. The padding is recorded in the offsets, K maps back exactly and padded
  pixels never become points.
- ``vggt_outputs_to_frames``: K rescaled to each camera's original resolution, cameras.json
  entries, and points from our own depth unprojection, kept where depth_conf reaches its
  ``conf_percentile`` percentile over all frames' image (non-padding) pixels. Colour: each point's
  own pixel (RGB frames in colour, event frames gray). Confidence ``1 - 1 / depth_conf``: VGGT's
  depth confidence is ``1 + exp(x) >= 1``, so this lies in [0, 1) and grows with it, and does not
  depend on the other frames. At most ``max_points`` are kept, the most confident (ties: frame and
  pixel order), so the result is deterministic.
- ``run_vggt``: the official package with a local checkpoint (``model.pt``, a state dict, loaded
  with ``weights_only=True``). With more frames than ``max_frames`` it raises, or with
  ``subsample=True`` runs an evenly spaced subset (first and last included) as one joint batch:
  chunks estimated separately would each have their own world frame and scale.

Pixel centres at ``(i + 0.5, j + 0.5)`` everywhere (CONVENTIONS; VGGT's own unprojection agrees).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from asyncevgs.errors import InputError, ShapeError, check_shape
from asyncevgs.poses.folder import camera_entry
from asyncevgs.poses.ply import PointCloud

VGGT_SIZE = 518
PATCH = 14
CHECKPOINT_ENV = "ASYNCEVGS_VGGT_CHECKPOINT"
INSTALL_HINT = (
    "the vggt backend needs the official vggt package: pip install "
    "git+https://github.com/facebookresearch/vggt (or a local clone: pip install -e /path/to/vggt), "
    f"and its checkpoint model.pt via --vggt-checkpoint or ${CHECKPOINT_ENV}"
)


@dataclass
class VggtInput:
    """One frame for VGGT: its image (RGB or gray, ``width`` x ``height``) and how cameras.json names it.
    ``file`` is written as the entry's ``file`` (relative to the scene or poses folder, the caller's
    choice; ``path`` as given when None); ``t_us`` only for event frames."""

    name: str
    path: Path
    camera: str  # "rgb" | "event"
    width: int
    height: int
    file: str | None = None
    t_us: int | None = None

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.camera not in ("rgb", "event"):
            raise InputError(f"frame {self.name!r}: camera must be 'rgb' or 'event', got {self.camera!r}")
        if not all(isinstance(v, (int, np.integer)) and v > 0 for v in (self.width, self.height)):
            raise InputError(f"frame {self.name!r}: width and height must be positive integers")


@dataclass(frozen=True)
class Transform:
    """Original pixel coordinates -> network pixel coordinates (continuous, pixel centres at i + 0.5):
    ``u_net = scale_x * u + offset_x``, ``v_net = scale_y * v + offset_y``. ``width``/``height``: the
    original image, ``net_width``/``net_height``: the network image."""

    scale_x: float
    scale_y: float
    offset_x: float
    offset_y: float
    width: int
    height: int
    net_width: int
    net_height: int

    def matrix(self) -> np.ndarray:
        """[3, 3] homogeneous map of pixel coordinates, original -> network."""
        return np.array([[self.scale_x, 0, self.offset_x], [0, self.scale_y, self.offset_y], [0, 0, 1.0]])

    def to_original(self, uv_net: np.ndarray) -> np.ndarray:
        """Network pixel coordinates [..., 2] -> original ones [..., 2]."""
        uv = np.asarray(uv_net, np.float64)
        return np.stack([(uv[..., 0] - self.offset_x) / self.scale_x, (uv[..., 1] - self.offset_y) / self.scale_y], -1)

    def valid_mask(self) -> np.ndarray:
        """[net_height, net_width] bool: network pixels whose centre falls inside the original image."""
        u = self.to_original(np.stack([np.arange(self.net_width) + 0.5, np.zeros(self.net_width)], -1))[:, 0]
        v = self.to_original(np.stack([np.zeros(self.net_height), np.arange(self.net_height) + 0.5], -1))[:, 1]
        return ((v >= 0) & (v < self.height))[:, None] & ((u >= 0) & (u < self.width))[None, :]


def network_to_original_K(K_net: np.ndarray, transform: Transform) -> np.ndarray:
    """K [3, 3] at network resolution -> K [3, 3] of the original image: ``inv(A) @ K_net``."""
    check_shape("K_net", K_net, (3, 3))
    return np.linalg.solve(transform.matrix(), np.asarray(K_net, np.float64))


def original_to_network_K(K: np.ndarray, transform: Transform) -> np.ndarray:
    """K [3, 3] of the original image -> K [3, 3] at network resolution: ``A @ K``."""
    check_shape("K", K, (3, 3))
    return transform.matrix() @ np.asarray(K, np.float64)


def _network_size(w: int, h: int, mode: str, size: int) -> tuple[int, int]:
    """Resized (width, height) before cropping / padding, as the official loader computes it."""
    if mode == "crop" or w >= h:
        return size, max(PATCH, round(h * (size / w) / PATCH) * PATCH)
    return max(PATCH, round(w * (size / h) / PATCH) * PATCH), size


def preprocess(images: Sequence[np.ndarray], mode: str = "crop", size: int = VGGT_SIZE) -> tuple[Any, list[Transform]]:
    """Images [H, W, 3] or [H, W] uint8 (sizes may differ) -> (tensor [S, 3, H', W'] float32 in [0, 1],
    one ``Transform`` per image). Bicubic resize (PIL), then crop or pad per ``mode`` (module
    docstring), then white centre-padding to the batch's largest size. Gray becomes 3 channels."""
    import torch
    from PIL import Image

    if mode not in ("crop", "pad"):
        raise InputError(f"VGGT preprocessing mode must be 'crop' or 'pad', got {mode!r}")
    if size % PATCH:
        raise InputError(f"VGGT input size must be a multiple of {PATCH}, got {size}")
    if not images:
        raise InputError("VGGT needs at least one image")
    staged = []  # (float image [h, w, 3], sx, sy, ox, oy, w0, h0)
    for i, im in enumerate(images):
        im = np.asarray(im)
        if im.dtype != np.uint8:
            raise ShapeError(f"images[{i}]: expected uint8, got {im.dtype}")
        if im.ndim == 2:
            im = np.repeat(im[..., None], 3, -1)
        h0, w0 = check_shape(f"images[{i}]", im, ("H", "W", 3)).values()
        nw, nh = _network_size(w0, h0, mode, size)
        a = np.asarray(Image.fromarray(im).resize((nw, nh), Image.Resampling.BICUBIC), np.float32) / 255.0
        ox = oy = 0
        if mode == "crop" and nh > size:
            oy = -((nh - size) // 2)
            a = a[-oy : -oy + size]
        elif mode == "pad":
            ox, oy = (size - nw) // 2, (size - nh) // 2
            a = np.pad(a, ((oy, size - nh - oy), (ox, size - nw - ox), (0, 0)), constant_values=1.0)
        staged.append((a, nw / w0, nh / h0, ox, oy, w0, h0))
    H = max(s[0].shape[0] for s in staged)
    W = max(s[0].shape[1] for s in staged)
    out, transforms = np.ones((len(staged), H, W, 3), np.float32), []
    for k, (a, sx, sy, ox, oy, w0, h0) in enumerate(staged):
        py, px = (H - a.shape[0]) // 2, (W - a.shape[1]) // 2
        out[k, py : py + a.shape[0], px : px + a.shape[1]] = a
        transforms.append(Transform(sx, sy, float(ox + px), float(oy + py), w0, h0, W, H))
    return torch.from_numpy(out).permute(0, 3, 1, 2).contiguous(), transforms


def _np(x: Any) -> np.ndarray:
    """numpy float64 copy of an array or (any-device, any-dtype) tensor."""
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    return np.asarray(x, np.float64)


def unproject_depth(depth: np.ndarray, K: np.ndarray, camera_from_world: np.ndarray) -> np.ndarray:
    """World points [H, W, 3] of a z-depth map [H, W] seen through K [3, 3] (pixel centres at i + 0.5)
    from camera_from_world [3, 4] or [4, 4]."""
    h, w = check_shape("depth", depth, ("H", "W")).values()
    check_shape("K", K, (3, 3))
    T = np.asarray(camera_from_world, np.float64)
    if T.shape not in ((3, 4), (4, 4)):
        raise ShapeError(f"camera_from_world: expected shape (3, 4) or (4, 4), got {T.shape}")
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(np.asarray(K, np.float64)).T  # z = 1
    xc = rays * np.asarray(depth, np.float64)[..., None]
    R, t = T[:3, :3], T[:3, 3]
    return (xc - t) @ R  # R^T (x_c - t)


def vggt_outputs_to_frames(
    extrinsic: Any,
    intrinsic: Any,
    depth: Any,
    depth_conf: Any,
    images_net: Any,
    transforms: Sequence[Transform],
    inputs: Sequence[VggtInput],
    conf_percentile: float = 50.0,
    max_points: int = 200_000,
    report: dict[str, Any] | None = None,
) -> tuple[list[dict[str, Any]], PointCloud]:
    """VGGT's outputs for one batch -> (cameras.json entries in ``inputs`` order, PointCloud).

    extrinsic: [S, 3, 4] camera_from_world (OpenCV); intrinsic: [S, 3, 3] at network resolution;
    depth: [S, H', W'] (or [S, H', W', 1]) z-depth; depth_conf: [S, H', W']; images_net: [S, 3, H', W']
    in [0, 1] (``preprocess``'s tensor); numpy or torch. Entries carry K at each camera's original
    resolution. Points: module docstring. ``report`` (if given) receives conf_threshold, n_valid_pixels,
    n_points_above_threshold, n_points.
    """
    ext, K_net, conf, img = _np(extrinsic), _np(intrinsic), _np(depth_conf), _np(images_net)
    d = _np(depth)
    if d.ndim == 4 and d.shape[-1] == 1:
        d = d[..., 0]
    s, h, w = check_shape("depth", d, ("S", "H", "W")).values()
    check_shape("extrinsic", ext, (s, 3, 4))
    check_shape("intrinsic", K_net, (s, 3, 3))
    check_shape("depth_conf", conf, (s, h, w))
    check_shape("images_net", img, (s, 3, h, w))
    if len(transforms) != s or len(inputs) != s:
        raise ShapeError(f"need one transform and one input per frame ({s}), got {len(transforms)} and {len(inputs)}")
    if not 0 <= conf_percentile <= 100:
        raise InputError(f"conf_percentile must lie in [0, 100], got {conf_percentile}")
    frames, valid = [], np.zeros((s, h, w), bool)
    for k, (t, inp) in enumerate(zip(transforms, inputs)):
        if (t.net_width, t.net_height) != (w, h) or (t.width, t.height) != (inp.width, inp.height):
            raise ShapeError(
                f"frame {inp.name!r}: transform is {t.width}x{t.height} -> {t.net_width}x{t.net_height}, "
                f"but the frame is {inp.width}x{inp.height} and the outputs {w}x{h}"
            )
        T = np.eye(4)
        T[:3] = ext[k]
        frames.append(
            camera_entry(
                inp.name,
                inp.camera,
                network_to_original_K(K_net[k], t),
                T,
                inp.width,
                inp.height,
                inp.file if inp.file is not None else str(inp.path),
                inp.t_us,
            )
        )
        valid[k] = t.valid_mask() & np.isfinite(d[k]) & (d[k] > 1e-8) & np.isfinite(conf[k])
    rep = report if report is not None else {}
    rep.update(n_valid_pixels=int(valid.sum()), conf_threshold=None, n_points_above_threshold=0, n_points=0)
    if not valid.any():
        return frames, PointCloud.empty()
    thr = float(np.percentile(conf[valid], conf_percentile))
    keep = valid & (conf >= thr)
    idx = np.flatnonzero(keep)  # frame-major, then row, then column
    cval = np.clip(1.0 - 1.0 / np.maximum(conf.reshape(-1)[idx], 1e-12), 0.0, 1.0)
    top = np.sort(np.argsort(-cval, kind="stable")[:max_points])  # the most confident, in pixel order
    idx, cval = idx[top], cval[top]
    fk, pix = np.divmod(idx, h * w)
    row, col = np.divmod(pix, w)
    xyz = np.zeros((len(idx), 3))
    for k in np.unique(fk):
        sel = fk == k
        xyz[sel] = unproject_depth(d[k], K_net[k], ext[k])[row[sel], col[sel]]
    rgb = img[fk, :, row, col]  # [N, 3]
    event = np.array([inp.camera == "event" for inp in inputs])[fk]
    rgb[event] = rgb[event].mean(-1, keepdims=True)
    rgb8 = np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)
    rep.update(conf_threshold=thr, n_points_above_threshold=int(keep.sum()), n_points=len(idx))
    return frames, PointCloud(xyz, rgb8, cval.astype(np.float32))


def _import_vggt() -> tuple[Any, Any]:
    """(VGGT class, pose_encoding_to_extri_intri) from the official package, or a one-line InputError."""
    try:
        from vggt.models.vggt import VGGT
        from vggt.utils.pose_enc import pose_encoding_to_extri_intri
    except ImportError as e:
        dep = getattr(e, "name", None) or "vggt"  # a dependency of vggt missing: say which
        why = "" if dep.split(".")[0] == "vggt" else f" (import failed: {' '.join(str(e).split())})"
        raise InputError(INSTALL_HINT + why) from None
    return VGGT, pose_encoding_to_extri_intri


def resolve_checkpoint(checkpoint: str | Path | None) -> Path:
    """The checkpoint file: ``checkpoint``, else $ASYNCEVGS_VGGT_CHECKPOINT; a folder means its
    ``model.pt`` (or ``model.safetensors``). One-line InputError naming the path when missing."""
    given = checkpoint if checkpoint is not None else os.environ.get(CHECKPOINT_ENV) or None
    if given is None:
        raise InputError(
            f"the vggt backend needs a local checkpoint (model.pt, a state dict): "
            f"give it with --vggt-checkpoint or ${CHECKPOINT_ENV}"
        )
    p = Path(given).expanduser()
    if p.is_dir():
        for name in ("model.pt", "model.safetensors"):
            if (p / name).is_file():
                return p / name
        raise InputError("VGGT checkpoint folder holds no model.pt (or model.safetensors)", p)
    if not p.is_file():
        raise InputError(f"VGGT checkpoint not found (a local model.pt: --vggt-checkpoint or ${CHECKPOINT_ENV})", p)
    return p


def load_vggt(checkpoint: str | Path | None, device: str = "cpu") -> Any:
    """The official VGGT model with the checkpoint's weights, in eval mode on ``device``."""
    import torch

    VGGT, _ = _import_vggt()
    path = resolve_checkpoint(checkpoint)
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch / pickle / zip errors: many types
        raise InputError(f"unreadable VGGT checkpoint ({type(e).__name__}: {e})".replace("\n", " "), path) from None
    if isinstance(state, dict) and isinstance(state.get("model"), dict):
        state = state["model"]  # a training checkpoint wrapping the state dict
    model = VGGT()
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as e:
        msg = " ".join(str(e).split())
        raise InputError(f"checkpoint does not fit the VGGT model: {msg[:300]}", path) from None
    return model.eval().to(device)


def _evenly_spaced(n: int, k: int) -> list[int]:
    """k indices of range(n), evenly spaced, first and last included."""
    return sorted({int(i) for i in np.round(np.linspace(0, n - 1, k))})


def _load_image(inp: VggtInput) -> np.ndarray:
    """The frame's image as uint8 [H, W, 3] (RGB) or [H, W] (gray or 16-bit gray, scaled to 8 bits)."""
    from PIL import Image

    if not inp.path.is_file():
        raise InputError(f"image of frame {inp.name!r} does not exist", inp.path)
    try:
        with Image.open(inp.path) as im:
            im.load()
            if im.size != (inp.width, inp.height):
                raise InputError(
                    f"image is {im.size[0]}x{im.size[1]} but frame {inp.name!r} says {inp.width}x{inp.height}", inp.path
                )
            if im.mode.startswith("I") or im.mode == "F":
                a = np.asarray(im, np.float64) / (1.0 if im.mode == "F" else 65535.0)
                return np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)
            return np.asarray(im.convert("L" if im.mode in ("1", "L", "LA") else "RGB"))
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - PIL raises many types for bad files
        raise InputError(f"unreadable image ({type(e).__name__}: {e})", inp.path) from None


def run_vggt(
    inputs: Sequence[VggtInput],
    checkpoint: str | Path | None = None,
    device: str = "cpu",
    dtype: Any = None,
    mode: str = "crop",
    max_frames: int | None = None,
    subsample: bool = False,
    conf_percentile: float = 50.0,
    max_points: int = 200_000,
    report: dict[str, Any] | None = None,
    model: Any = None,
) -> tuple[list[dict[str, Any]], PointCloud]:
    """Cameras and points for ``inputs`` from the official VGGT (one joint forward pass).

    checkpoint: local model.pt or a folder holding it (else $ASYNCEVGS_VGGT_CHECKPOINT). dtype: autocast
    dtype on CUDA (default bfloat16 where supported, else float16); CPU runs float32 without autocast.
    More than ``max_frames`` frames: InputError, or with ``subsample`` an evenly spaced subset (only its
    frames are returned; ``report["dropped"]`` names the others). ``model``: an already loaded VGGT
    (skips loading). ``report`` (if given) receives the counts, sizes and timings.
    Returns ``vggt_outputs_to_frames``'s (frames, points).
    """
    import torch

    if not inputs:
        raise InputError("the vggt backend needs at least one frame")
    if len({i.name for i in inputs}) != len(inputs):
        raise InputError("frame names must be unique")
    rep = report if report is not None else {}
    rep.update(backend="vggt", n_frames=len(inputs), dropped=[])
    if max_frames is not None and len(inputs) > max_frames:
        if not subsample:
            raise InputError(
                f"{len(inputs)} frames exceed max_frames={max_frames} (VGGT estimates all frames "
                "jointly; its memory grows with them): pass fewer frames, raise the limit or subsample"
            )
        keep = _evenly_spaced(len(inputs), max_frames)
        rep["dropped"] = [inp.name for i, inp in enumerate(inputs) if i not in keep]
        inputs = [inputs[i] for i in keep]
    _, decode = _import_vggt()
    t0 = time.perf_counter()
    if model is None:
        model = load_vggt(checkpoint, device)
    t1 = time.perf_counter()
    images, transforms = preprocess([_load_image(i) for i in inputs], mode=mode)
    images = images.to(device)
    cuda = torch.device(device).type == "cuda"
    if cuda and dtype is None:
        dtype = torch.bfloat16 if torch.cuda.get_device_capability(torch.device(device))[0] >= 8 else torch.float16
    amp = torch.autocast("cuda", dtype=dtype) if cuda else contextlib.nullcontext()
    with torch.no_grad(), amp:
        pred = model(images)
    extrinsic, intrinsic = decode(pred["pose_enc"].float(), images.shape[-2:])
    t2 = time.perf_counter()
    frames, points = vggt_outputs_to_frames(
        extrinsic[0],
        intrinsic[0],
        pred["depth"][0],
        pred["depth_conf"][0],
        images.cpu(),
        transforms,
        inputs,
        conf_percentile=conf_percentile,
        max_points=max_points,
        report=rep,
    )
    rep.update(
        n_frames_used=len(inputs),
        mode=mode,
        network_size=[int(images.shape[-1]), int(images.shape[-2])],
        device=str(device),
        dtype=str(dtype) if cuda else "float32",
        seconds_load=round(t1 - t0, 3),
        seconds_inference=round(t2 - t1, 3),
        seconds_points=round(time.perf_counter() - t2, 3),
    )
    return frames, points
