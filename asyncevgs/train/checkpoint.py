"""Kill-safe training checkpoints: model, optimisers, strategy state, RNG states, step.

Written atomically (temporary file + rename) and loaded with ``weights_only=True``: a checkpoint
holds tensors, numbers, strings and dicts / lists of them only.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from asyncevgs.errors import InputError
from asyncevgs.fileio import atomic_path


def rng_state() -> dict[str, Any]:
    """Every global RNG the loop may draw from (torch CPU, numpy, python)."""
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "key": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached": float(np_state[4]),
        },
        "python": repr(random.getstate()),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(s: dict[str, Any]) -> None:
    import ast

    torch.set_rng_state(s["torch"])
    n = s["numpy"]
    np.random.set_state((n["key"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    random.setstate(ast.literal_eval(s["python"]))
    if s.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(s["cuda"])


def save(path: Path, obj: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def load(path: Path) -> dict[str, Any]:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise InputError("checkpoint not found", path) from None
    except Exception as e:  # a truncated or foreign file
        raise InputError(f"not a readable checkpoint ({type(e).__name__}: {e})", path) from None
