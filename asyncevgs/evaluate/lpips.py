"""LPIPS (Zhang et al. 2018), AlexNet variant, version 0.1 -- without torchvision or the lpips package.

Two weight files are needed, neither shipped: torchvision's ImageNet AlexNet
``alexnet-owt-7be5be79.pth`` (a state dict; ``features.*`` used, ``classifier.*`` ignored) and the
lpips package's linear heads ``weights/v0.1/alex.pth`` (keys ``lin0.model.1.weight`` ..
``lin4.model.1.weight``). :func:`load_lpips` never substitutes anything: without both files it
returns ``(None, reason)`` and the caller reports LPIPS as unavailable.

Per image pair: inputs in [0, 1] -> [-1, 1] -> ``(x - shift) / scale``; AlexNet relu1..relu5
features; each unit-normalised over channels (eps 1e-10); squared difference; 1x1 conv (no bias)
to one channel; spatial mean; summed over the five layers.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from asyncevgs.errors import InputError, ShapeError, check_shape

ALEXNET_FILE = "alexnet-owt-7be5be79.pth"
LIN_FILE = "alex.pth"
CHANNELS = (64, 192, 384, 256, 256)
MIN_SIZE = 31  # smallest H, W for which relu5 exists
_TAPS = (1, 4, 7, 9, 11)  # indices of relu1..relu5 in AlexNet.features
_ALEX_SHAPES = {
    "features.0": (64, 3, 11, 11),
    "features.3": (192, 64, 5, 5),
    "features.6": (384, 192, 3, 3),
    "features.8": (256, 384, 3, 3),
    "features.10": (256, 256, 3, 3),
}


class AlexNetFeatures(nn.Module):
    """torchvision's AlexNet ``features`` (same state-dict keys, final max-pool dropped).

    forward: x [B, 3, H, W] (already scaled) -> [relu1, ..., relu5], each [B, C_k, H_k, W_k]."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 64, 11, stride=4, padding=2), nn.ReLU(),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(),
            nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(),
        )  # fmt: skip

    def forward(self, x: Tensor) -> list[Tensor]:
        out = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in _TAPS:
                out.append(x)
        return out


class _Lin(nn.Module):
    """lpips' NetLinLayer at eval: (dropout = identity) then a 1x1 conv to one channel, no bias."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.model = nn.Sequential(nn.Identity(), nn.Conv2d(c, 1, 1, bias=False))

    def forward(self, x: Tensor) -> Tensor:
        return self.model(x)


class LPIPS(nn.Module):
    """LPIPS-Alex v0.1. forward(x, y): x, y [B, 3, H, W] in [0, 1] (H, W >= 31) -> distances [B].

    Parameters are frozen and the module is in eval mode; gradients still flow to the inputs."""

    def __init__(self) -> None:
        super().__init__()
        self.net = AlexNetFeatures()
        for k, c in enumerate(CHANNELS):
            self.add_module(f"lin{k}", _Lin(c))
        self.register_buffer("shift", torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1))
        self.requires_grad_(False)
        self.eval()

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        d = check_shape("x", x, ("B", 3, "H", "W"))
        check_shape("y", y, (d["B"], 3, d["H"], d["W"]))
        if d["H"] < MIN_SIZE or d["W"] < MIN_SIZE:
            raise ShapeError(f"LPIPS: images must be at least {MIN_SIZE} x {MIN_SIZE}, got {d['H']} x {d['W']}")
        dtype = self.shift.dtype
        xy = torch.cat([x, y]).to(dtype)  # one pass over both images
        feats = self.net(((2 * xy - 1) - self.shift) / self.scale)
        total = x.new_zeros(d["B"], dtype=dtype)
        for k, f in enumerate(feats):
            a, b = _unit(f).split(d["B"])
            diff = (a - b) ** 2
            total = total + getattr(self, f"lin{k}")(diff).mean(dim=(1, 2, 3))
        return total


def _unit(f: Tensor, eps: float = 1e-10) -> Tensor:
    return f / (torch.sqrt((f * f).sum(dim=1, keepdim=True)) + eps)


def _lpips_package_dir() -> Path | None:
    """Folder of the installed ``lpips`` package, found without importing it (it needs torchvision)."""
    try:
        spec = importlib.util.find_spec("lpips")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def _torch_checkpoint_dirs() -> list[Path]:
    dirs = []
    if os.environ.get("TORCH_HOME"):
        dirs.append(Path(os.environ["TORCH_HOME"]) / "hub" / "checkpoints")
    if os.environ.get("XDG_CACHE_HOME"):
        dirs.append(Path(os.environ["XDG_CACHE_HOME"]) / "torch" / "hub" / "checkpoints")
    dirs.append(Path.home() / ".cache" / "torch" / "hub" / "checkpoints")
    return dirs


def _search() -> tuple[Path | None, Path | None, str, str]:
    """(AlexNet file, lin file, why the AlexNet file is missing, why the lin file is missing)."""
    alex_dirs: list[Path] = []
    lin_dirs: list[Path] = []
    if os.environ.get("ASYNCEVGS_LPIPS_DIR"):
        d = Path(os.environ["ASYNCEVGS_LPIPS_DIR"])
        alex_dirs.append(d)
        lin_dirs.append(d)
    alex_dirs += _torch_checkpoint_dirs()
    pkg = _lpips_package_dir()
    if pkg is not None:
        lin_dirs.append(pkg / "weights" / "v0.1")
    alex = next((d / ALEXNET_FILE for d in alex_dirs if (d / ALEXNET_FILE).is_file()), None)
    lin = next((d / LIN_FILE for d in lin_dirs if (d / LIN_FILE).is_file()), None)
    why_alex = "" if alex else f"{ALEXNET_FILE} (looked in {', '.join(map(str, alex_dirs))})"
    where = ", ".join(map(str, lin_dirs)) or "nowhere: ASYNCEVGS_LPIPS_DIR unset, lpips package not installed"
    why_lin = "" if lin else f"{LIN_FILE} (looked in {where})"
    return alex, lin, why_alex, why_lin


def _reason(missing: list[str]) -> str:
    return (
        "LPIPS weights not found: "
        + "; ".join(missing)
        + f". Put {ALEXNET_FILE} (torchvision) and {LIN_FILE} (lpips weights/v0.1) in $ASYNCEVGS_LPIPS_DIR."
    )


def find_lpips_weights() -> tuple[Path | None, Path | None, str]:
    """Locate (AlexNet file, lpips linear-head file, reason); reason is "" when both were found.

    Looks in ``$ASYNCEVGS_LPIPS_DIR`` (both files) first, then for the AlexNet file in
    ``$TORCH_HOME/hub/checkpoints``, ``$XDG_CACHE_HOME/torch/hub/checkpoints`` and
    ``~/.cache/torch/hub/checkpoints``, and for ``alex.pth`` in an installed lpips package's
    ``weights/v0.1/`` (found without importing it)."""
    alex, lin, why_alex, why_lin = _search()
    missing = [w for w in (why_alex, why_lin) if w]
    return alex, lin, _reason(missing) if missing else ""


def _read_state(path: Path) -> Mapping[str, Tensor]:
    if not path.is_file():
        raise InputError("no such file", path=path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # pickle, zip and torch errors all mean: not a usable checkpoint
        raise InputError(f"not a readable torch state dict ({type(e).__name__}: {e})", path=path) from e
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise InputError(f"expected a state dict of tensors, got {type(state).__name__}", path=path)
    return state


def _check_state(
    path: Path, state: Mapping[str, Tensor], want: dict[str, tuple[int, ...]], ignore: str | None
) -> dict[str, Tensor]:
    keys = {k for k in state if not (ignore and k.startswith(ignore))}
    missing, extra = sorted(set(want) - keys), sorted(keys - set(want))
    if missing or extra:
        raise InputError(f"state dict keys do not match: missing {missing[:6]}, unexpected {extra[:6]}", path=path)
    for k, shape in want.items():
        v = state[k]
        if tuple(v.shape) != shape:
            raise InputError(f"{k} has shape {tuple(v.shape)}, expected {shape}", path=path)
        if not v.is_floating_point() or not torch.isfinite(v).all():
            raise InputError(f"{k} must be finite floats (dtype {v.dtype})", path=path)
    return {k: state[k].float() for k in want}


def load_lpips(alex_path: str | Path | None = None, lin_path: str | Path | None = None) -> tuple[LPIPS | None, str | None]:
    """``(model, None)`` with both weight files loaded, or ``(None, reason)`` when one is not found.

    Paths left None are looked up with :func:`find_lpips_weights`. A file that exists (or was named)
    but is unreadable or has the wrong keys / shapes raises InputError naming it. The model is on CPU,
    float32, eval mode."""
    if alex_path is None or lin_path is None:
        found_alex, found_lin, why_alex, why_lin = _search()
        missing = []
        if alex_path is None:
            alex_path = found_alex
            missing += [why_alex] if found_alex is None else []
        if lin_path is None:
            lin_path = found_lin
            missing += [why_lin] if found_lin is None else []
        if missing:
            return None, _reason(missing)
    alex_path, lin_path = Path(alex_path), Path(lin_path)
    want_alex = {f"{p}.{n}": (s if n == "weight" else (s[0],)) for p, s in _ALEX_SHAPES.items() for n in ("weight", "bias")}
    want_lin = {f"lin{k}.model.1.weight": (1, c, 1, 1) for k, c in enumerate(CHANNELS)}
    alex = _check_state(alex_path, _read_state(alex_path), want_alex, ignore="classifier.")
    lin = _check_state(lin_path, _read_state(lin_path), want_lin, ignore=None)
    model = LPIPS()
    model.net.load_state_dict(alex)
    model.load_state_dict(lin, strict=False)  # keys checked above: only the lin heads are set here
    return model, None


def lpips_value(model: LPIPS, pred: Any, gt: Any) -> float:
    """LPIPS of display images pred, gt [H, W, 3] (or gray [H, W] / [H, W, 1]), numpy or torch.

    Values are clipped to [0, 1] first, as for PSNR / SSIM; run on the model's device."""
    from asyncevgs.evaluate.metrics import to_display

    p, g = to_display(pred), to_display(gt)
    if p.shape != g.shape:
        raise ShapeError(f"pred and gt must have the same shape, got {p.shape} and {g.shape}")
    if p.ndim == 2:
        p, g = p[..., None], g[..., None]
    check_shape("pred", p, (None, None, None))
    if p.shape[-1] not in (1, 3):
        raise ShapeError(f"pred: expected 1 or 3 channels, got shape {p.shape}")
    dev = model.shift.device

    def prep(a: Any) -> Tensor:
        t = torch.from_numpy(a).to(dev, torch.float32).permute(2, 0, 1)[None]
        return t.expand(1, 3, *t.shape[2:])

    with torch.no_grad():
        return float(model(prep(p), prep(g))[0])
