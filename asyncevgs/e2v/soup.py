"""Recipes that average runs: a "model soup" trained end to end by one command (``asyncevgs e2v train``).

A soup trains its ``init`` preset once (with that preset's own first stages, back to round 1, unless a
checkpoint of it is given), fine-tunes each member from those weights, and writes the uniform mean of
the members' weights (``checkpoint.average_checkpoints``). The shipped clean network
(``weights/firenet_asyncevgs_clean.pt``) is the soup ``firenet-3d-clean-cpu``.
"""

from __future__ import annotations

import hashlib
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from asyncevgs.e2v.checkpoint import average_checkpoints, save_checkpoint
from asyncevgs.e2v.presets import PRESETS
from asyncevgs.e2v.train import build, evaluate, init_stage, stages, train_preset, validation_set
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
    "firenet-3d-clean-cpu": SoupRecipe(init="firenet-3d-clean-b-cpu", members=(("firenet-3d-clean-d-cpu", 1000), ("firenet-3d-clean-c-cpu", 2000))),
    # for tests: two short runs from a smoke stage
    "smoke-soup": SoupRecipe(init="smoke-hpf", members=(("smoke-hpf", 1), ("smoke-hpf", None))),
}


def soup_stages(recipe: SoupRecipe) -> list[str]:
    """The presets a soup trains before its members: its init, then that one's stages (``train.stages``)."""
    return [recipe.init, *stages(recipe.init)]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def train_soup(recipe: SoupRecipe, out_dir: str | Path, seed: int = 0, threads: int = 1, progress: bool = True,
               init_checkpoint: str | Path | None = None, scene_cache: str | Path | None = None,
               stage_checkpoints: dict[str, Path] | None = None, device: str = "cpu") -> dict:  # fmt: skip
    """Train ``recipe`` into ``out_dir``: ``init/`` (unless ``init_checkpoint`` holds its result),
    ``member<i>/`` per member, and ``model.pt`` (their mean) + ``train_log.json``; returns the log.
    ``seed``, ``threads`` and ``device`` apply to every stage; ``scene_cache`` and ``stage_checkpoints`` (results of
    the init's own stages, or of the init itself) as in :func:`train.train`. The log's ``val`` is the
    mean's score on the first member's held-out set (each member's own is in ``members``)."""
    for name in (recipe.init, *(m for m, _ in recipe.members)):
        if name not in PRESETS:
            raise InputError(f"soup recipe names an unknown preset {name!r}")
    if len(recipe.members) < 2:
        raise InputError(f"a soup needs at least two members, got {len(recipe.members)}")
    with torch.random.fork_rng():  # fresh models only to compare architectures; the caller's RNG state stays
        shapes = {name: (m.arch, m.config_dict()) for name in (recipe.init, *(n for n, _ in recipe.members)) for m in [build(PRESETS[name])]}
    for name, _ in recipe.members:
        if PRESETS[name].init not in (None, recipe.init):  # it would silently start elsewhere than its preset says
            raise InputError(f"soup member {name!r} starts from {PRESETS[name].init!r}, not from the soup's start {recipe.init!r}")
        if shapes[name] != shapes[recipe.init]:  # found now, not after hours of training
            raise InputError(f"soup member {name!r} has another architecture than the soup's start {recipe.init!r}: {shapes[name]} vs {shapes[recipe.init]}")
    out_dir = Path(out_dir)
    t_start = time.time()

    init_checkpoint, init_info = init_stage(recipe.init, out_dir, seed, threads, progress, scene_cache, init_checkpoint, stage_checkpoints, device=device)
    members = []
    for i, (name, stop_after) in enumerate(recipe.members):
        print(f"[e2v train] soup member {i + 1}/{len(recipe.members)}: {name}" + (f", stopped after {stop_after} steps" if stop_after else ""),
              file=sys.stderr, flush=True)  # fmt: skip
        log = train_preset(name, out_dir / f"member{i}", seed, threads, progress, scene_cache, device, stop_after=stop_after, init_checkpoint=init_checkpoint)
        path = out_dir / f"member{i}" / "model.pt"
        members.append({"preset": name, "stop_after": stop_after, "file": str(path), "sha256": _sha256(path), "val": log["val"][-1],
                        "train_seconds": log["train_seconds"]})  # fmt: skip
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
