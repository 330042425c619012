"""Training an E2V recipe end to end (``asyncevgs e2v train``): its chain of stages, then its own run.

A preset (``presets.py``) may start from another preset's result (its ``init``), and that one from
another, back to a first run on fresh weights; an ``init`` may also name a soup (``soup.py``: runs
fine-tuned from one start and averaged), whose start is again a preset. :func:`train` walks that
chain: each stage not given as a checkpoint is trained first (same seed, threads and device) into
``init/`` below the run's folder, then the run itself (``loop.fit``: one optimiser run from given
weights). The chain is recursive across presets and soups, so it lives here, above both ``loop.py``
and ``soup.py``, which import neither this module nor each other's callers.
"""

from __future__ import annotations

import hashlib
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from asyncevgs.e2v.training.loop import check_config, fit
from asyncevgs.e2v.training.presets import PRESETS, TrainConfig
from asyncevgs.e2v.training.soup import SOUPS, SoupRecipe, average_members, check_recipe, member_entry
from asyncevgs.errors import InputError


def stages(name: str) -> list[str]:
    """The presets a preset's training runs before its own, nearest first (its ``init``, that one's ...).
    An ``init`` may name a soup (``soup.SOUPS``): the soup, then the stages it trains before its members."""
    out: list[str] = []
    cur = PRESETS[name].init if name in PRESETS else None
    while cur is not None:
        if cur in out or (cur not in PRESETS and cur not in SOUPS):
            raise InputError(f"preset {name!r}: its chain of init stages names {cur!r}, unknown or repeated")
        out.append(cur)
        if cur in SOUPS:
            rest = soup_stages(SOUPS[cur])
            if set(rest) & set(out):
                raise InputError(f"preset {name!r}: its chain of init stages repeats {sorted(set(rest) & set(out))}")
            return out + rest
        cur = PRESETS[cur].init
    return out


def soup_stages(recipe: SoupRecipe) -> list[str]:
    """The presets a soup trains before its members: its init, then that one's stages (:func:`stages`)."""
    return [recipe.init, *stages(recipe.init)]


def parse_stage_checkpoints(items: tuple[str, ...] | list[str], chain: list[str]) -> dict[str, Path]:
    """``NAME=PATH`` strings -> {stage: checkpoint}; every NAME must be one of ``chain`` (the stages run)."""
    out: dict[str, Path] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise InputError(f"stage checkpoint {item!r}: expected NAME=PATH")
        if name not in chain:
            raise InputError(
                f"stage checkpoint {item!r}: {name!r} is not a stage of this recipe (its stages: {', '.join(chain) or 'none'})"
            )
        if not Path(path).is_file():
            raise InputError("stage checkpoint file not found", path)
        out[name] = Path(path)
    return out


def train(cfg: TrainConfig, out_dir: str | Path, progress: bool = True, stop_after: int | None = None, init_checkpoint: str | Path | None = None,
          scene_cache: str | Path | None = None, stage_checkpoints: dict[str, Path] | None = None) -> dict:  # fmt: skip
    """Simulate the data, train, write ``model.pt`` and ``train_log.json`` into ``out_dir``; return the log.

    ``stop_after`` ends the run after that many steps of the ``cfg.iterations``-step schedule (same
    weights as the full run's at that step: the learning-rate schedule is unchanged). A config with
    ``init`` first trains that preset (same seed and threads) into ``out_dir/init`` and starts from its
    weights; ``init_checkpoint`` skips that stage and starts from a file holding its result instead.
    ``stage_checkpoints`` ({preset: file}) does so for any stage of the chain: the nearest one found
    there ends it. ``scene_cache`` keeps the simulated 3D scenes of a ``scenes`` config there and reuses
    them (one folder per scene config)."""
    check_config(cfg, stop_after, scene_cache)  # before an init stage trains for hours
    init = None
    if cfg.init is not None or init_checkpoint is not None:
        init = init_stage(
            cfg.init, out_dir, cfg.seed, cfg.threads, progress, scene_cache, init_checkpoint, stage_checkpoints, device=cfg.device
        )
    return fit(cfg, out_dir, progress, stop_after, init, scene_cache)


def init_stage(name: str | None, out_dir: str | Path, seed: int, threads: int, progress: bool = True, scene_cache: str | Path | None = None,
               init_checkpoint: str | Path | None = None, stage_checkpoints: dict[str, Path] | None = None, device: str = "cpu") -> tuple[Path, dict]:  # fmt: skip
    """The weights a run starts from: ``init_checkpoint``, else ``stage_checkpoints[name]``, else stage ``name``
    (a preset or a soup, ``soup.SOUPS``) trained into ``out_dir/init`` with this seed, thread count and device.
    Returns the file and its log entry (preset, trained_here, seconds or checkpoint, sha256)."""
    stage_checkpoints = stage_checkpoints or {}
    if init_checkpoint is None and name in stage_checkpoints:
        init_checkpoint = stage_checkpoints[name]
    if init_checkpoint is None:
        t = time.time()
        if name in SOUPS:
            train_soup(
                SOUPS[name],
                Path(out_dir) / "init",
                seed,
                threads,
                progress,
                scene_cache=scene_cache,
                stage_checkpoints=stage_checkpoints,
                device=device,
            )
        elif name in PRESETS:
            train_preset(
                name,
                Path(out_dir) / "init",
                seed,
                threads,
                progress,
                scene_cache,
                stage_checkpoints=stage_checkpoints,
                device=device,
            )
        else:
            raise InputError(f"unknown init preset {name!r}")
        init_checkpoint = Path(out_dir) / "init" / "model.pt"
        info = {"preset": name, "trained_here": True, "seconds": time.time() - t}
    else:
        info = {"preset": name, "trained_here": False, "checkpoint": str(init_checkpoint)}
    info["sha256"] = hashlib.sha256(Path(init_checkpoint).read_bytes()).hexdigest()
    return Path(init_checkpoint), info


def train_preset(name: str, out_dir: str | Path, seed: int, threads: int, progress: bool = True, scene_cache: str | Path | None = None,
                 device: str = "cpu", **kwargs: Any) -> dict:  # fmt: skip
    """:func:`train` on preset ``name`` with this seed, thread count and device; ``scene_cache`` reaches it only if
    it trains on 3D scenes (a chain of stages mixes planar and 3D presets). ``kwargs``: the rest of :func:`train`'s."""
    cfg = replace(PRESETS[name], seed=seed, threads=threads, device=device)
    return train(cfg, out_dir, progress, scene_cache=scene_cache if cfg.scenes is not None else None, **kwargs)


def train_soup(recipe: SoupRecipe, out_dir: str | Path, seed: int = 0, threads: int = 1, progress: bool = True,
               init_checkpoint: str | Path | None = None, scene_cache: str | Path | None = None,
               stage_checkpoints: dict[str, Path] | None = None, device: str = "cpu") -> dict:  # fmt: skip
    """Train ``recipe`` into ``out_dir``: ``init/`` (unless ``init_checkpoint`` holds its result),
    ``member<i>/`` per member, and ``model.pt`` (their mean) + ``train_log.json``; returns the log.
    ``seed``, ``threads`` and ``device`` apply to every stage; ``scene_cache`` and ``stage_checkpoints`` (results of
    the init's own stages, or of the init itself) as in :func:`train`. The log's ``val`` is the
    mean's score on the first member's held-out set (each member's own is in ``members``)."""
    check_recipe(recipe)
    out_dir = Path(out_dir)
    t_start = time.time()
    init_checkpoint, init_info = init_stage(
        recipe.init, out_dir, seed, threads, progress, scene_cache, init_checkpoint, stage_checkpoints, device=device
    )
    members = []
    for i, (name, stop_after) in enumerate(recipe.members):
        print(f"[e2v train] soup member {i + 1}/{len(recipe.members)}: {name}" + (f", stopped after {stop_after} steps" if stop_after else ""),
              file=sys.stderr, flush=True)  # fmt: skip
        log = train_preset(
            name,
            out_dir / f"member{i}",
            seed,
            threads,
            progress,
            scene_cache,
            device,
            stop_after=stop_after,
            init_checkpoint=init_checkpoint,
        )
        members.append(member_entry(name, stop_after, out_dir / f"member{i}" / "model.pt", log))
    return average_members(recipe, members, out_dir, seed, threads, progress, scene_cache, init_info, t_start)
