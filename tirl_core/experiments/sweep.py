"""Grids of runs: expansion, resumable execution on any executor, progress.

A grid is presets x sparsities x seeds x every ``--set key=v1,v2`` (cartesian product). Each point
is resolved to a validated RunConfig whose run id is derived from the config and seed
(``runner.run_id_for``), so re-running a grid skips complete runs and redoes failed or partial
ones. The store is reached only through three callables the composition root passes in
(``sink_factory``, ``is_complete``, ``lock``): this module never imports tirl_logging. Where the
runs execute is an ``Executor`` (``tirl_core.experiments.executors``), also chosen by the composition root:
this module never names one.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Callable, ContextManager, Iterable

from tirl_core.spec.config import RunConfig, load_config
from tirl_core.spec.text import ConfigError
from tirl_core.engine.runner import run, run_id_for

MAX_GRID_POINTS = 100_000  # each point is a resolved config in memory and a run folder in the store


# ----------------------------------------------------------------------------- grid

def split_values(text: str) -> list[str]:
    """Split ``v1,v2`` on commas outside brackets, braces and quotes (TOML arrays stay whole)."""
    out, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur))
    return [v.strip() for v in out if v.strip()]


@dataclass
class GridPoint:
    preset: str | None
    sparsity: float | None
    seed: int
    sets: tuple[str, ...]
    config: RunConfig
    run_id: str
    sink_options: dict = field(default_factory=dict)  # keyword arguments for the sink factory of this point

    @property
    def experiment(self) -> str:
        return self.config.experiment


def expand_grid(presets: Iterable[str | None], sparsities: Iterable[float | None], seeds: Iterable[int],
                set_axes: Iterable[str] = (), fixed_sets: Iterable[str] = (),
                config_file: str | None = None) -> list[GridPoint]:
    """Every combination, resolved and validated; duplicates (same run id) are kept once."""
    presets, sparsities = list(presets), list(sparsities)
    seeds = seeds if isinstance(seeds, range) else list(seeds)  # a range is counted, never listed first
    axes = []
    for assignment in set_axes:
        if "=" not in assignment:
            raise ConfigError(f"--set {assignment!r}: expected key=v1,v2,...")
        key, values = assignment.split("=", 1)
        vals = split_values(values)
        if not vals:
            raise ConfigError(f"--set {key}: no values given")
        axes.append([f"{key}={v}" for v in vals])
    size = len(presets) * len(sparsities) * len(seeds) * math.prod(len(a) for a in axes)
    if size > MAX_GRID_POINTS:
        raise ConfigError(f"the sweep grid has {size:,} points, at most {MAX_GRID_POINTS:,} are supported "
                          "(fewer seeds, sparsities or --set values)")
    points, seen = [], set()
    for preset, sparsity, combo, seed in itertools.product(presets, sparsities,
                                                           list(itertools.product(*axes)), seeds):
        sets = tuple(fixed_sets) + tuple(combo)
        cfg = load_config(preset, config_file, list(sets), sparsity, seed)
        if cfg.env.is_gym:   # as tirl run --env: the env's experiment folder, zones fitted
            from tirl_core.env.gym_tasks import for_env
            cfg = for_env(cfg)
        rid = run_id_for(cfg)
        if rid in seen:
            continue
        seen.add(rid)
        points.append(GridPoint(preset, sparsity, seed, sets, cfg, rid, {}))
    if not points:
        raise ConfigError("the sweep grid expands to zero runs")
    return points


# ----------------------------------------------------------------------------- one run in a worker

@dataclass
class RunOutcome:
    run_id: str
    status: str          # a runner status, or failed / skipped_locked / skipped_complete
    total_steps: int = 0
    wall_time_s: float = 0.0
    error: str = ""


def execute_point(point: GridPoint, sink_factory: Callable, is_complete: Callable[[GridPoint], bool] | None,
                  lock: Callable[[GridPoint], ContextManager[bool]]) -> RunOutcome:
    """Run one grid point under its store lock; never raises (errors become a failed outcome).

    ``lock(point)`` is a context manager yielding whether the lock is held (False: another sweep
    runs it). ``is_complete`` is asked again once the lock is held: another sweep may have finished
    the run between this sweep's start and now, and must not see it redone.
    """
    with ExitStack() as stack:
        try:
            held = stack.enter_context(lock(point))
        except Exception as exc:  # noqa: BLE001 - the lock's one-line reason becomes the outcome
            return RunOutcome(point.run_id, "failed", error=str(exc))
        if not held:
            return RunOutcome(point.run_id, "skipped_locked")
        if is_complete is not None and is_complete(point):
            return RunOutcome(point.run_id, "skipped_complete")
        try:
            result = run(point.config, sink_factory(**point.sink_options), run_id=point.run_id)
        except Exception as exc:  # reported per run; the sweep goes on
            return RunOutcome(point.run_id, "failed", error=f"{type(exc).__name__}: {exc}")
        return RunOutcome(point.run_id, result.status, result.total_steps, result.wall_time_s)


# ----------------------------------------------------------------------------- the sweep

@dataclass
class SweepResult:
    outcomes: list[RunOutcome]
    skipped_complete: list[str]
    wall_time_s: float
    interrupted: bool = False

    @property
    def failed(self) -> list[RunOutcome]:
        return [o for o in self.outcomes if o.status == "failed"]


def run_sweep(points: list[GridPoint], executor, *, sink_factory: Callable,
              is_complete: Callable[[GridPoint], bool], lock: Callable[[GridPoint], ContextManager[bool]],
              progress=None, on_outcome: Callable[[RunOutcome], None] | None = None) -> SweepResult:
    """Run every point not yet complete in the store on ``executor`` (an ``executors.Executor``).

    ``sink_factory``, ``is_complete`` and ``lock`` must be picklable (module-level functions or
    partials of them): workers call them, under the run's lock. ``progress``: a
    ``progress.ProgressBar`` over the points (skipped ones count as done), or None.
    ``on_outcome``: called in this process with each run's outcome as it lands (the CLI publishes
    the sweep's state with it).
    """
    t0 = time.perf_counter()
    todo = [p for p in points if not is_complete(p)]
    skipped = [p.run_id for p in points if p not in todo]
    done = failures = 0

    def landed(outcome: RunOutcome) -> None:
        nonlocal done, failures
        done += 1
        failures += outcome.status == "failed"
        if progress is not None:
            progress.update(len(skipped) + done, f"({len(skipped)} already complete)  failures {failures}")
        if on_outcome is not None:
            on_outcome(outcome)

    if progress is not None:
        progress.update(len(skipped), f"({len(skipped)} already complete)  failures 0")
    task = functools.partial(execute_point, sink_factory=sink_factory, is_complete=is_complete, lock=lock)
    outcomes, interrupted = executor.run(task, todo, landed) if todo else ([], False)
    if progress is not None:
        progress.close()
    return SweepResult(outcomes, skipped, time.perf_counter() - t0, interrupted)
