"""Run sweep points as Ray tasks (``tirl sweep --executor ray``), same outcomes as local processes.

Workers write their run folders themselves, with the same temporary-folder-then-rename finalize as
local runs, so on a real cluster the store root must be a path every node sees (a shared
filesystem). Returning whole run folders to the driver instead would move every Parquet byte
through Ray's object store and serialise the finalize on the driver; docs/cluster.md measures and
explains the choice.

A task is never retried by Ray (``max_retries=0``): a worker killed mid-run leaves a folder whose
manifest says ``running``, which the store does not count as complete, so the next sweep redoes it.
"""

from __future__ import annotations

import os
from typing import Callable

from .sweep import GridPoint, RunOutcome, SweepProgress, execute_point


def _ray():
    try:
        import ray
    except ImportError:
        from .config import ConfigError
        raise ConfigError("--executor ray needs the ray extra: pip install 'tirl[ray]'") from None
    return ray


def run_points_ray(todo: list[GridPoint], root: str, sink_factory: Callable, bar: SweepProgress,
                   address: str | None = None, num_cpus: int | None = None,
                   is_complete: Callable | None = None) -> tuple[list[RunOutcome], bool]:
    """Submit every point, collect outcomes as they finish; Ctrl-C cancels what has not started."""
    ray = _ray()
    outcomes: list[RunOutcome] = []
    if not todo:
        return outcomes, False
    started_here = not ray.is_initialized()
    if started_here:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no network calls from a closed machine
        kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=num_cpus or os.cpu_count(), **kwargs)
    task = ray.remote(num_cpus=1, max_retries=0)(execute_point)
    root_abs = os.path.abspath(root)
    by_ref = {task.remote(p, root_abs, sink_factory, is_complete): p for p in todo}
    pending = list(by_ref)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    outcome = ray.get(ref)
                except Exception as exc:  # the worker died or the task raised: report, go on
                    outcome = RunOutcome(by_ref[ref].run_id, "failed", error=f"ray: {type(exc).__name__}: "
                                         f"{str(exc).splitlines()[0] if str(exc) else ''}")
                outcomes.append(outcome)
                bar.update(outcome)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)
        return outcomes, True
    finally:
        if started_here:
            ray.shutdown()
    return outcomes, False
