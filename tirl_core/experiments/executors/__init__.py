"""Where a sweep's runs execute. ``sweep.run_sweep(points, executor, ...)`` takes any ``Executor``;
the CLI (the composition root) builds one from ``--executor/--jobs/--address``:

- ``local.LocalExecutor(jobs)``: this process (``jobs=1``) or a pool of spawned processes;
- ``ray_cluster.RayExecutor(address)``: Ray tasks on a local or remote Ray cluster.

Executors import the sweep's data types; the sweep never imports an executor.
"""

from __future__ import annotations

from typing import Callable, Protocol

from tirl_core.experiments.sweep import GridPoint, RunOutcome


class Executor(Protocol):
    def run(self, task: Callable[[GridPoint], RunOutcome], points: list[GridPoint],
            on_outcome: Callable[[RunOutcome], None]) -> tuple[list[RunOutcome], bool]:
        """``task(point)`` for every point (``task`` is picklable and never raises), ``on_outcome``
        called in this process as each finishes. Returns (outcomes, interrupted): on Ctrl-C, runs
        in flight finish and land whole, the others are not started, and interrupted is True.

        A "point" is a unit of work (``sweep.work_units``): a grid point, or a ``SharedGroup`` of
        points computed as one trajectory, whose task returns a list of outcomes; an executor's own
        failure report for a unit is ``sweep.unit_failed(unit, why)``: one outcome per point."""
        ...
