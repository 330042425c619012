"""Training views: the RGB frames of a poses folder as tensors at the training resolution.

Frames wider than ``max_width`` are downscaled by the smallest integer factor that fits (box
filter); K is scaled with them (pixel centres at +0.5, so ``K' = diag(1/f, 1/f, 1) K``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from asyncevgs.errors import InputError


@dataclass
class Views:
    """A set of views at one resolution: images [M,H,W,3] in [0,1], viewmats [M,4,4], Ks [M,3,3]."""

    names: list[str]
    images: Tensor
    viewmats: Tensor
    Ks: Tensor
    factor: int  # downscale factor from the files' resolution

    @property
    def width(self) -> int:
        return int(self.images.shape[2])

    @property
    def height(self) -> int:
        return int(self.images.shape[1])

    def __len__(self) -> int:
        return len(self.names)

    def camera_centres(self) -> Tensor:
        """Camera centres [M,3] in world coordinates."""
        R, t = self.viewmats[:, :3, :3], self.viewmats[:, :3, 3]
        return -(R.transpose(1, 2) @ t[..., None])[..., 0]


def downscale_factor(width: int, max_width: int) -> int:
    return 1 if max_width <= 0 or width <= max_width else math.ceil(width / max_width)


def load_image(path: Path, factor: int = 1, size: tuple[int, int] | None = None) -> np.ndarray:
    """An RGB image as float32 [H,W,3] in [0,1], box-downscaled by ``factor``; ``size`` (w, h) is checked."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im = im.convert("RGB")
            if size is not None and im.size != size:
                raise InputError(f"image is {im.size[0]}x{im.size[1]}, cameras.json says {size[0]}x{size[1]}", path)
            if factor > 1:
                im = im.resize((im.size[0] // factor, im.size[1] // factor), Image.Resampling.BOX)
            return np.asarray(im, dtype=np.float32) / 255.0
    except InputError:
        raise
    except Exception as e:  # PIL raises many types for bad files
        raise InputError(f"unreadable image ({type(e).__name__}: {e})", path) from None


def scale_K(K: np.ndarray, factor: int) -> np.ndarray:
    K = np.array(K, np.float64)
    K[:2] /= factor
    return K


def load_views(frames: list[dict], paths: list[Path], max_width: int) -> Views:
    """Views from cameras.json frames and their image paths (one camera size for all)."""
    if not frames:
        raise InputError("no views to load")
    sizes = {(f["width"], f["height"]) for f in frames}
    if len(sizes) > 1:
        raise InputError(f"views of several sizes {sorted(sizes)}; one camera expected")
    w, h = sizes.pop()
    factor = downscale_factor(w, max_width)
    imgs = np.stack([load_image(p, factor, (w, h)) for p in paths])
    Ks = np.stack([scale_K(f["K"], factor) for f in frames])
    vm = np.stack([np.asarray(f["camera_from_world"], np.float64) for f in frames])
    return Views(
        [f["name"] for f in frames], torch.from_numpy(imgs), torch.from_numpy(vm).float(), torch.from_numpy(Ks).float(), factor
    )
