"""Shards as Ray tasks: a local Ray instance (``ray.init(num_cpus=N)``) or an existing cluster.

Only imported when a run asks for workers or a Ray address (``pip install
'follow-the-expert[ray]'``); the single-process path never imports ray. Each shard is one task
(one CPU; numba renders single-threaded inside it, so N tasks fill N cores). Ray retries a
task that raises (``max_retries``, ``retry_exceptions=True``) or whose worker dies; a shard
that still fails is reported with its demo range once every other shard has finished. On a
cluster the output folder must be a path every node can reach (a shared file system): each task
writes its shard folder there itself.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import FteError
from ..extras import require
from .shards import Shard, ShardFailure, attempts, run_one

__all__ = ["run_on_ray"]


def _task(work, arg, shard: Shard, root: str, key: str) -> int:
    import numba

    numba.set_num_threads(1)  # one CPU per task
    return run_one(work, arg, shard, root, key)


def run_on_ray(work, arg, shards: list[Shard], root: Path, key: str, *, workers: int | None, address: str | None,
               retries: int, on_done) -> list[ShardFailure]:
    """Run ``shards`` as Ray tasks; returns the ones that failed for good."""
    ray = require("ray", "ray", "running shards on Ray (--workers / --ray-address)")
    started = False
    if not ray.is_initialized():
        import os

        env = {k: os.environ[k] for k in ("OMP_WAIT_POLICY", "FTE_FAIL_SHARDS", "PYTHONPATH") if k in os.environ}
        kw = dict(include_dashboard=False, logging_level="ERROR", log_to_driver=False,
                  runtime_env={"env_vars": env} if env else None)
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(address="local", num_cpus=int(workers or 1), **kw)
        started = True
    failures: list[ShardFailure] = []
    try:
        remote = ray.remote(num_cpus=1, max_retries=int(retries), retry_exceptions=True)(_task)
        refs = {remote.remote(work, arg, s, str(Path(root).resolve()), key): s for s in shards}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                s = refs[r]
                try:
                    ray.get(r)
                    on_done(s)
                except ray.exceptions.RayError as e:
                    cause = getattr(e, "cause", None) or e
                    if isinstance(cause, FteError):
                        raise cause from None
                    failures.append(ShardFailure(s, f"{type(cause).__name__}: {cause}", attempts(root, s)))
    finally:
        if started:
            ray.shutdown()
    return failures
