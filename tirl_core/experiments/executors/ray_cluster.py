"""Sweep points as Ray tasks (``tirl sweep --executor ray``), same outcomes as local processes.

(Named ``ray_cluster``, not ``ray``: a module must not shadow the library it wraps.)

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

from tirl_core.spec.text import ConfigError
from tirl_core.experiments.sweep import GridPoint, RunOutcome, unit_failed


def _ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray needs the ray extra: pip install 'tirl[ray]'") from None
    return ray


def _apply(task: Callable[[GridPoint], RunOutcome], point: GridPoint) -> RunOutcome:
    return task(point)


class RayExecutor:
    """Ray tasks, one CPU each, on the cluster at ``address`` (None: a local Ray with ``num_cpus``).

    The task's callables (sink factory, lock, is_complete) must hold absolute paths: Ray workers do
    not share the driver's working directory.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        self.address, self.num_cpus = address, num_cpus

    def run(self, task: Callable[[GridPoint], RunOutcome], points: list[GridPoint],
            on_outcome: Callable[[RunOutcome], None]) -> tuple[list[RunOutcome], bool]:
        """Submit every point, collect outcomes as they finish; Ctrl-C cancels what has not started."""
        ray = _ray()
        outcomes: list[RunOutcome] = []
        if not points:
            return outcomes, False
        started_here = not ray.is_initialized()
        if started_here:
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no network calls from a closed machine
            kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(num_cpus=self.num_cpus or os.cpu_count(), **kwargs)
        remote = ray.remote(num_cpus=1, max_retries=0)(_apply)
        by_ref = {remote.remote(task, p): p for p in points}
        pending = list(by_ref)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        outcome = ray.get(ref)
                    except Exception as exc:  # the worker died or the task raised: report, go on
                        why = f"ray: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                        outcome = unit_failed(by_ref[ref], why)   # a shared group: several points
                    outcomes.append(outcome)
                    on_outcome(outcome)
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref)
            return outcomes, True
        finally:
            if started_here:
                ray.shutdown()
        return outcomes, False
