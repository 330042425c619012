"""Loading and saving E2V checkpoints (``torch.load(..., weights_only=True)`` only).

Accepted layouts:

- rpg_e2vid: ``{"arch": "E2VIDRecurrent" | "FireNet", "model": {config}, "state_dict": {...}}``
  (what ``E2VID_lightweight.pth.tar`` holds); also ours, with extra metadata keys.
- event_cnn_minimal-style: ``{"arch": ..., "config": {"arch": {"type": ..., "args": {...}}}, "state_dict"}``
  when the config is a plain dict (a pickled ``ConfigParser`` cannot be loaded with weights_only; the
  error says so).
- A bare state dict: the architecture is inferred from the key names (``unetrecurrent.*`` -> E2VID,
  ``G1.*`` -> FireNet) with the released default configs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import torch

from asyncevgs.e2v.models import E2VModel, build_model, num_parameters
from asyncevgs.errors import InputError
from asyncevgs.fileio import atomic_path

WEIGHTS_DIR = Path(__file__).parent / "weights"
SHIPPED_WEIGHTS = WEIGHTS_DIR / "firenet_asyncevgs.pt"  # the general network (clean and noisy streams)
SHIPPED_CLEAN_WEIGHTS = WEIGHTS_DIR / "firenet_asyncevgs_clean.pt"  # fine-tuned on noise-free streams only (``gate.py``)


def _infer_arch(state_dict: dict[str, Any]) -> str | None:
    keys = list(state_dict)
    if any(k.startswith("unetrecurrent.") for k in keys):
        return "E2VIDRecurrent"
    if any(k.startswith("G1.") for k in keys) and any(k.startswith("head.") for k in keys):
        return "FireNet"
    return None


def _config_from(ckpt: dict[str, Any]) -> dict[str, Any]:
    if isinstance(ckpt.get("model"), dict):
        return dict(ckpt["model"])
    cfg = ckpt.get("config")
    if isinstance(cfg, dict):
        arch = cfg.get("arch")
        if isinstance(arch, dict) and isinstance(arch.get("args"), dict):
            args = dict(arch["args"])
            args.update(args.pop("unet_kwargs", {}) or {})
            return args
        return dict(cfg)
    return {}


def model_from_checkpoint_dict(ckpt: Any, source: str | Path = "<checkpoint>") -> E2VModel:
    """Build the model a loaded checkpoint object describes and load its weights strictly."""
    if not isinstance(ckpt, dict):
        raise InputError(f"not an E2V checkpoint: expected a dict, got {type(ckpt).__name__}", source)
    if "state_dict" in ckpt and isinstance(ckpt["state_dict"], dict):
        sd = ckpt["state_dict"]
        arch = ckpt.get("arch")
        if isinstance(arch, dict):  # some configs store {"type": ...}
            arch = arch.get("type")
        if arch is None and isinstance(ckpt.get("config"), dict) and isinstance(ckpt["config"].get("arch"), dict):
            arch = ckpt["config"]["arch"].get("type")
        arch = arch or _infer_arch(sd)
        config = _config_from(ckpt)
    elif all(isinstance(v, torch.Tensor) for v in ckpt.values()) and ckpt:
        sd = ckpt
        arch = _infer_arch(sd)
        config = {}
    else:
        raise InputError(f"not an E2V checkpoint: no 'state_dict' among keys {sorted(map(str, ckpt))[:8]}", source)
    if arch is None:
        raise InputError(
            "cannot tell the architecture: no 'arch' key and the state-dict keys match neither E2VID nor FireNet", source
        )
    if not isinstance(arch, str):
        raise InputError(f"'arch' must be a string, got {type(arch).__name__}", source)
    sd = {k[len("module.") :] if k.startswith("module.") else k: v for k, v in sd.items()}  # DataParallel saves
    if "num_bins" not in config:
        w = sd.get("unetrecurrent.head.conv2d.weight", sd.get("head.conv2d.weight"))
        if isinstance(w, torch.Tensor) and w.ndim == 4:
            config["num_bins"] = int(w.shape[1])
    model = build_model(arch, config)
    want = model.state_dict()
    missing = sorted(set(want) - set(sd))
    unexpected = sorted(set(sd) - set(want))
    if missing or unexpected:
        raise InputError(
            f"state dict does not match {arch} with config {config}: {len(missing)} missing keys "
            f"(e.g. {missing[:3]}), {len(unexpected)} unexpected (e.g. {unexpected[:3]})",
            source,
        )
    bad = [(k, tuple(sd[k].shape), tuple(v.shape)) for k, v in want.items() if tuple(sd[k].shape) != tuple(v.shape)]
    if bad:
        k, got, exp = bad[0]
        raise InputError(f"{len(bad)} tensors have the wrong shape for {arch} {config}: {k} is {got}, expected {exp}", source)
    model.load_state_dict(sd, strict=True)
    model.eval()
    return model


def load_checkpoint(path: str | Path) -> E2VModel:
    """Load an E2VID / FireNet checkpoint (released or ours) as an eval-mode model on CPU."""
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint file not found", path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # pickle errors, truncated zip, non-tensor objects refused by weights_only
        msg = str(e).splitlines()[0][:300] if str(e) else type(e).__name__
        raise InputError(
            f"cannot load with torch.load(weights_only=True): {msg}. Released event_cnn_minimal checkpoints pickle a "
            "ConfigParser; re-save them as {'arch', 'model': dict, 'state_dict'} in a trusted environment",
            path,
        ) from None
    return model_from_checkpoint_dict(ckpt, path)


def shipped_path(which: Literal["general", "clean"] = "general") -> Path:
    """File of a shipped network: ``general`` (any stream) or ``clean`` (noise-free streams)."""
    if which == "general":
        return SHIPPED_WEIGHTS
    elif which == "clean":
        return SHIPPED_CLEAN_WEIGHTS
    else:
        raise InputError(f"unknown shipped network {which!r} (general | clean)")


def load_shipped(which: Literal["general", "clean"] = "general") -> E2VModel:
    """A FireNet trained in this project (``asyncevgs/e2v/weights/``, see ``shipped_path``)."""
    path = shipped_path(which)
    if not path.is_file():
        raise InputError("the shipped E2V weights are missing from this installation; use --method hpf or --checkpoint", path)
    return load_checkpoint(path)


def average_checkpoints(paths: list[str | Path]) -> E2VModel:
    """Uniform average of the weights of checkpoints of one architecture and config (a "model soup":
    runs fine-tuned from one starting point stay in one basin, and the mean of their weights is
    usually better than each). Raises InputError when they do not match."""
    if len(paths) < 2:
        raise InputError(f"averaging needs at least two checkpoints, got {len(paths)}")
    models = [load_checkpoint(p) for p in paths]
    first = models[0]
    for p, m in zip(paths[1:], models[1:]):
        if m.arch != first.arch or m.config_dict() != first.config_dict():
            raise InputError(f"architecture or config differs from {paths[0]}'s: {m.arch} {m.config_dict()}", p)
    sds = [m.state_dict() for m in models]
    mean = {k: (sum(sd[k].double() for sd in sds) / len(sds)).to(v.dtype) for k, v in sds[0].items()}
    first.load_state_dict(mean)
    return first.eval()


def save_checkpoint(path: str | Path, model: E2VModel, meta: dict[str, Any] | None = None) -> None:
    """Write ``{"arch", "model": config, "state_dict", **meta}`` atomically (loadable by rpg_e2vid too).

    ``meta`` must hold only plain types (str, int, float, lists, dicts) so weights_only loading works."""
    sd = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    obj: dict[str, Any] = {"arch": model.arch, "model": model.config_dict(), "state_dict": sd}
    obj["num_parameters"] = num_parameters(model)
    if meta:
        obj.update(meta)
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
