"""Recipes that average runs: a "model soup" trained end to end by one command (``asyncevgs e2v train``).

A soup trains its ``init`` preset once (with that preset's own first stages, back to round 1, unless a
checkpoint of it is given), fine-tunes each member from those weights, and writes the uniform mean of
the members' weights (``checkpoint.average_checkpoints``). The shipped clean network
(``weights/firenet_asyncevgs_clean.pt``) is the soup ``firenet-3d-clean-cpu``. This module holds the
recipes, their checks and the averaging; ``train.train_soup`` trains one (its init and members are
stages of a chain, and a chain may hold a soup, so the chain lives in one place: ``train.py``).
"""

from __future__ import annotations

import hashlib
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from asyncevgs.e2v.checkpoint import average_checkpoints, save_checkpoint
from asyncevgs.e2v.training.loop import build, evaluate, validation_set
from asyncevgs.e2v.training.presets import PRESETS
from asyncevgs.errors import InputError
from asyncevgs.fileio import write_json


@dataclass(frozen=True)
class SoupRecipe:
    """Runs fine-tuned from one start, then averaged."""

    init: str  # preset trained first, once; every member starts from its weights
    members: tuple[tuple[str, int | None], ...]  # (preset, stop_after) per member; stop_after None: its whole schedule


SOUPS: dict[str, SoupRecipe] = {
    # round 6 (issue 4, the shipped clean network): from stage b, stage d (2000-step schedule at 1.5e-4
    # on 48 clean scenes, taken after 1000 steps) and stage c (4000-step schedule at 2e-4 on 96 clean
    # scenes, taken after 2000); the shorter run goes first
    "firenet-3d-clean-cpu": SoupRecipe(
        init="firenet-3d-clean-b-cpu", members=(("firenet-3d-clean-d-cpu", 1000), ("firenet-3d-clean-c-cpu", 2000))
    ),
    # for tests: two short runs from a smoke stage
    "smoke-soup": SoupRecipe(init="smoke-hpf", members=(("smoke-hpf", 1), ("smoke-hpf", None))),
}


def check_recipe(recipe: SoupRecipe) -> None:
    """InputError unless ``recipe`` can be trained: known presets, two members or more, each starting where
    the soup starts and of the start's architecture (found now, not after hours of training)."""
    for name in (recipe.init, *(m for m, _ in recipe.members)):
        if name not in PRESETS:
            raise InputError(f"soup recipe names an unknown preset {name!r}")
    if len(recipe.members) < 2:
        raise InputError(f"a soup needs at least two members, got {len(recipe.members)}")
    with torch.random.fork_rng():  # fresh models only to compare architectures; the caller's RNG state stays
        shapes = {
            name: (m.arch, m.config_dict())
            for name in (recipe.init, *(n for n, _ in recipe.members))
            for m in [build(PRESETS[name])]
        }
    for name, _ in recipe.members:
        if PRESETS[name].init not in (None, recipe.init):  # it would silently start elsewhere than its preset says
            raise InputError(
                f"soup member {name!r} starts from {PRESETS[name].init!r}, not from the soup's start {recipe.init!r}"
            )
        if shapes[name] != shapes[recipe.init]:
            raise InputError(
                f"soup member {name!r} has another architecture than the soup's start {recipe.init!r}: {shapes[name]} vs {shapes[recipe.init]}"
            )


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def member_entry(name: str, stop_after: int | None, path: Path, log: dict) -> dict:
    """A trained member's entry in the soup's log: its preset, file (``path``), sha256 and last held-out score."""
    return {"preset": name, "stop_after": stop_after, "file": str(path), "sha256": _sha256(path), "val": log["val"][-1],
            "train_seconds": log["train_seconds"]}  # fmt: skip


def average_members(recipe: SoupRecipe, members: list[dict], out_dir: Path, seed: int, threads: int, progress: bool, scene_cache: str | Path | None,
                    init_info: dict, t_start: float) -> dict:  # fmt: skip
    """The soup of trained ``members`` (:func:`member_entry`): their mean written to ``out_dir/model.pt``,
    scored on the first member's held-out set, and ``train_log.json``; returns the log."""
    model = average_checkpoints([m["file"] for m in members])
    first_cfg = replace(PRESETS[recipe.members[0][0]], seed=seed, threads=threads)
    va_vox, va_gt = validation_set(first_cfg, progress, scene_cache)
    val = evaluate(model, va_vox, va_gt, first_cfg.loss.burn_in)
    model.eval()
    meta = {"average_of": [{"file": f"member{i}/model.pt", "preset": m["preset"], "sha256": m["sha256"]} for i, m in enumerate(members)], "seed": seed,
            "val_ssim": val["ssim"]}  # fmt: skip
    save_checkpoint(out_dir / "model.pt", model, meta)
    log = {"recipe": asdict(recipe), "seed": seed, "threads": threads, "init": init_info, "members": members, "val": [val],
           "train_seconds": time.time() - t_start}  # fmt: skip
    write_json(out_dir / "train_log.json", log)
    each = ", ".join(f"{m['val']['ssim']:.4f}" for m in members)
    print(f"[e2v train] soup of {len(members)}: held-out SSIM {val['ssim']:.4f} (members {each})", file=sys.stderr, flush=True)
    return log
