"""The units of a bench's work, shipped as plain dicts (Ray pickles them): a scene's preparation (its
shared e2v and poses stages) and a (scene, method) job, and the plain loop that runs them in order.
:mod:`asyncevgs.bench.ray_exec` runs the same functions as Ray tasks."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from asyncevgs.errors import InputError


@dataclass(frozen=True)
class Plan:
    """The work of a bench: scene preparations and (scene, method) jobs, as plain dicts (Ray ships them)."""

    scenes: list[dict[str, Any]]  # {name, path, role: main | resolution}
    preps: list[dict[str, Any]]  # {scene, scene_dir, first, cfg, extra: [[backend, folder], ...]}
    jobs: list[dict[str, Any]]  # {scene, scene_dir, method, out, reuse, cfg}


def prepare_scene(prep: dict[str, Any], progress: bool = False) -> dict[str, Any]:
    """e2v and poses of a scene in its first method's folder, and poses of every further backend
    (e2v reused). Returns {scene, error (None or the message), backends: {backend: error or None}}."""
    from asyncevgs.pipeline import PipelineConfig, run_pipeline

    pcfg = PipelineConfig(**prep["cfg"])
    try:
        run_pipeline(prep["scene_dir"], prep["first"], pcfg, progress=progress, until="poses")
    except InputError as e:
        return {"scene": prep["scene"], "error": str(e), "backends": {}}
    backends: dict[str, str | None] = {}
    for backend, folder in prep["extra"]:
        try:
            run_pipeline(
                prep["scene_dir"],
                folder,
                dataclasses.replace(pcfg, pose_backend=backend),
                progress=progress,
                reuse=prep["first"],
                until="poses",
            )
            backends[backend] = None
        except InputError as e:
            backends[backend] = str(e)
    return {"scene": prep["scene"], "error": None, "backends": backends}


def run_job(job: dict[str, Any], prep: dict[str, Any], progress: bool = False) -> dict[str, Any]:
    """One (scene, method): the whole pipeline, reusing the scene's first run folder. ``prep`` is what
    :func:`prepare_scene` returned for its scene (a failed preparation leaves the job unrun)."""
    from asyncevgs.pipeline import PipelineConfig, run_pipeline

    head = {"scene": job["scene"], "method": job["method"]}
    if prep.get("error"):
        return head | {"error": f"not run: the scene's e2v / poses failed ({prep['error']})", "stages": []}
    try:
        s = run_pipeline(job["scene_dir"], job["out"], PipelineConfig(**job["cfg"]), progress=progress, reuse=job["reuse"])
    except InputError as e:
        return head | {"error": str(e), "stages": []}
    return head | {
        "error": None,
        "stages": [{k: st.get(k) for k in ("name", "state", "seconds", "result")} for st in s["stages"]],
    }


def execute_local(plan: Plan, progress: bool = True) -> tuple[list[dict], list[dict]]:
    """The plan as a plain loop: (preparation outcomes, job outcomes)."""
    preps = {}
    for p in plan.preps:
        print(f"== bench: {p['scene']}: e2v and poses", flush=True)
        preps[p["scene"]] = prepare_scene(p, progress)
    outcomes = []
    for j in plan.jobs:
        print(f"== bench: {j['scene']}: {j['method']}", flush=True)
        outcomes.append(run_job(j, preps[j["scene"]], progress))
    return list(preps.values()), outcomes
