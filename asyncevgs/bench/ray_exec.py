"""A bench plan as Ray tasks (the optional ``ray`` extra; nothing else imports Ray).

One task per scene prepares its shared stages (e2v, poses of every backend); one task per (scene,
method) then trains and evaluates, started by Ray only once its scene's preparation has finished (the
preparation's result is the task's argument), so no two tasks write the same folder. On an existing
cluster (``address`` = ``ray://...`` or ``host:port``) every node must see the scene and bench folders
at the same paths (a shared file system) and have asyncevgs installed; ``local`` starts a cluster on
this machine for the call's length.
"""

from __future__ import annotations

from typing import Any

from asyncevgs.bench.jobs import Plan, prepare_scene, run_job
from asyncevgs.errors import InputError


def execute_ray(address: str, plan: Plan, cpus_per_task: float = 1.0) -> tuple[list[dict], list[dict]]:
    """Run ``plan`` on the Ray cluster at ``address`` ('local': a new local one); returns what
    :func:`asyncevgs.bench.jobs.execute_local` returns, in the plan's order."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray, an optional extra: pip install 'asyncevgs[ray]'") from None
    owned = not ray.is_initialized()
    if owned:
        kw: dict[str, Any] = {"include_dashboard": False} if address == "local" else {}
        try:
            ray.init(address=address, log_to_driver=False, **kw)
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise InputError(f"--ray {address}: cannot connect to a Ray cluster ({e})") from None
    threads = _thread_counts()
    try:
        # Ray starts workers with OMP_NUM_THREADS=1; give them the driver's larger thread count instead, the
        # one environment difference found between driver and worker (torch / numba counts are set below)
        opts: dict[str, Any] = {"num_cpus": cpus_per_task, "runtime_env": {"env_vars": {"OMP_NUM_THREADS": str(max(threads))}}}
        prep_task = ray.remote(**opts)(_with_threads(prepare_scene, threads))
        job_task = ray.remote(**opts)(_with_threads(run_job, threads))
        prep_refs = {p["scene"]: prep_task.remote(p) for p in plan.preps}
        job_refs = [job_task.remote(j, prep_refs[j["scene"]]) for j in plan.jobs]
        return ray.get(list(prep_refs.values())), ray.get(job_refs)
    finally:
        if owned:
            ray.shutdown()


def _thread_counts() -> tuple[int, int]:
    """(torch, numba) thread counts of this process: Ray workers start with OMP_NUM_THREADS=1, and a
    different count changes the order of floating-point sums, so results would differ in the last digits."""
    import numba
    import torch

    return torch.get_num_threads(), numba.get_num_threads()


def _with_threads(fn, threads: tuple[int, int]):
    """``fn`` run with the driver's thread counts (a picklable wrapper for a Ray task)."""
    import functools

    @functools.wraps(fn)
    def run(*args, **kwargs):
        import numba
        import torch

        torch.set_num_threads(threads[0])
        numba.set_num_threads(min(threads[1], numba.config.NUMBA_NUM_THREADS))
        return fn(*args, **kwargs)

    return run
