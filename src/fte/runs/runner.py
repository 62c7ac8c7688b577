"""Run the shards of a run: in this process, one after the other, or on Ray (:mod:`.ray_backend`).

``work(arg, start, stop, folder)`` is the per-shard job (the pipeline's
:func:`fte.pipeline.synth_shard`: synthesize, render and write demos ``start .. stop - 1`` into
``folder``); it must be a module-level function, so Ray can send it to other processes and nodes
by name. :func:`run_one` gives it a fresh folder and marks the shard complete afterwards.

A failing shard is tried ``1 + retries`` times; one that fails for good is reported with its demo
range after the others have finished (:class:`ShardFailure`); completed shards stay, so a rerun
with ``--resume`` redoes only the failed ones. Out of space is not retried.

``FTE_FAIL_SHARDS`` (comma-separated shard start indices) makes those shards raise, to exercise
the retry and report path in tests.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import FteError
from .folder import is_no_space
from .shards import Shard, ShardFailure, attempts, run_one, shard_complete

__all__ = ["run_one", "run_shards", "ShardFailure"]


def run_shards(work, arg, shards: list[Shard], root: Path, key: str, *, workers: int | None = None,
               ray_address: str | None = None, retries: int = 2, reporter=None,
               on_complete=None) -> list[ShardFailure]:
    """Run every shard not already complete; returns the shards that failed for good.

    ``workers`` / ``ray_address``: run on a local Ray instance with that many CPUs, or on the Ray
    cluster at that address; neither: in this process. ``on_complete(shard)``, optional, is
    called for every shard once it is complete (first for those a resumed run finds complete, in
    order; then as they finish, in this process in order, on Ray in any order).
    """
    todo = [s for s in shards if not shard_complete(root / s.name, s, key)]
    if on_complete is not None:
        for s in shards:
            if s not in todo:
                on_complete(s)
    for s in todo:
        (root / f"{s.name}.attempts").unlink(missing_ok=True)
    n_all = sum(s.n for s in shards)
    done_shards = len(shards) - len(todo)
    bar = reporter.bar(n_all, "shards") if reporter is not None else None

    def tick(s: Shard | None):
        nonlocal done_shards
        if s is not None:
            done_shards += 1
            if on_complete is not None:
                on_complete(s)
        if bar is not None:
            if s is not None:
                bar.update(s.n)
            bar.set_description(f"[fte] shards {done_shards}/{len(shards)}, demos")

    if bar is not None:
        bar.update(n_all - sum(s.n for s in todo))
        tick(None)
    if reporter is not None and len(todo) < len(shards):
        reporter.info(f"resuming: {len(shards) - len(todo)} of {len(shards)} shards complete and verified")
    failures: list[ShardFailure] = []
    try:
        if workers is None and ray_address is None:
            for s in todo:
                for k in range(retries + 1):
                    try:
                        run_one(work, arg, s, str(root), key)
                    except (KeyboardInterrupt, FteError):
                        raise
                    except Exception as e:
                        if is_no_space(e):
                            raise
                        if k == retries:
                            failures.append(ShardFailure(s, f"{type(e).__name__}: {e}", attempts(root, s)))
                        continue
                    tick(s)  # outside the try: a failure of on_complete is not the shard's
                    break
        else:
            from .ray_backend import run_on_ray

            failures = run_on_ray(work, arg, todo, root, key, workers=workers, address=ray_address,
                                  retries=retries, on_done=tick)
    finally:
        if bar is not None:
            bar.close()
    return failures
