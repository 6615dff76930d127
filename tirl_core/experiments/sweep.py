"""Grids of runs: expansion, resumable execution on any executor, progress.

A grid is presets x sparsities x seeds x every ``--set key=v1,v2`` (cartesian product). Each point
is resolved to a validated RunConfig whose run id is derived from the config and seed
(``runner.run_id_for``), so re-running a grid skips complete runs and redoes failed or partial
ones. The store is reached only through three callables the composition root passes in
(``sink_factory``, ``is_complete``, ``lock``): this module never imports tirl_logging. Where the
runs execute is an ``Executor`` (``tirl_core.experiments.executors``), also chosen by the composition root:
this module never names one.

Grid points that share one trajectory (``engine.shared_runs.trajectory_key``: Exp 1-4 at sparsity 0
and the no-teacher baseline of one seed) are one unit of work, a ``SharedGroup``: computed once, each
point still stored as a run of its own experiment whose steps are the stored trajectory's (the
composition root's ``trajectory_sink`` writes it; without one every point is computed on its own).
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
from tirl_core.engine.shared_runs import Member, run_shared, trajectory_config, trajectory_id, trajectory_key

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


@dataclass
class SharedGroup:
    """Every grid point of one trajectory (``trajectory_key``), those already stored included: their
    stopping rules set how long the trajectory runs (``trajectory_id``), whichever are computed."""

    key: str
    points: list[GridPoint]
    pending: frozenset = frozenset()   # run ids not complete when the sweep started: each gets an outcome

    @property
    def run_id(self) -> str:   # what an executor names a unit of work by
        return trajectory_id(self.key, [p.config.train for p in self.points])


def work_units(points: list[GridPoint], share: bool) -> list:
    """The points as units of work: a ``SharedGroup`` per trajectory that two or more points share
    (at the position of its first point), every other point on its own."""
    if not share:
        return list(points)
    keys = [trajectory_key(p.config) for p in points]
    groups: dict[str, list[GridPoint]] = {}
    for p, key in zip(points, keys):
        if key is not None:
            groups.setdefault(key, []).append(p)
    units, placed = [], set()
    for p, key in zip(points, keys):
        if key is None or len(groups[key]) == 1:
            units.append(p)
        elif key not in placed:
            placed.add(key)
            units.append(SharedGroup(key, groups[key]))
    return units


def unit_points(unit) -> list[GridPoint]:
    return unit.points if isinstance(unit, SharedGroup) else [unit]


def unit_failed(unit, why: str) -> list[RunOutcome]:
    """An executor's own failure report for a unit (its worker died): every point of it failed."""
    return [RunOutcome(p.run_id, "failed", error=why) for p in unit_points(unit)]


def execute_unit(unit, sink_factory: Callable, is_complete: Callable[[GridPoint], bool] | None,
                 lock: Callable[[GridPoint], ContextManager[bool]],
                 trajectory_sink: Callable | None = None) -> list[RunOutcome]:
    """``execute_point`` of a point, ``execute_group`` of a shared group: the outcome of every point
    (never raises)."""
    if isinstance(unit, SharedGroup):
        return execute_group(unit, sink_factory, is_complete, lock, trajectory_sink)
    return [execute_point(unit, sink_factory, is_complete, lock)]


def execute_group(group: SharedGroup, sink_factory: Callable, is_complete: Callable[[GridPoint], bool] | None,
                  lock: Callable[[GridPoint], ContextManager[bool]], trajectory_sink: Callable) -> list[RunOutcome]:
    """Compute a shared group's trajectory once for its points not yet stored, each under its own lock
    (asked again once held, as ``execute_point``); never raises."""
    outcomes, todo = [], []
    with ExitStack() as stack:
        for p in group.points:
            if is_complete is not None and is_complete(p):   # stored: still sets the length
                if p.run_id in group.pending:
                    outcomes.append(RunOutcome(p.run_id, "skipped_complete"))
                continue
            try:
                held = stack.enter_context(lock(p))
            except Exception as exc:  # noqa: BLE001 - the lock's one-line reason becomes the outcome
                outcomes.append(RunOutcome(p.run_id, "failed", error=str(exc)))
                continue
            if not held:
                outcomes.append(RunOutcome(p.run_id, "skipped_locked"))
            elif is_complete is not None and is_complete(p):
                outcomes.append(RunOutcome(p.run_id, "skipped_complete"))
            else:
                todo.append(p)
        if not todo:
            return outcomes
        tid = group.run_id
        shared = {"trajectory": tid, "key": group.key}
        try:
            computed = {p.run_id for p in todo}
            members = [Member(p.config, p.run_id,
                              sink_factory(**p.sink_options, shared=shared) if p.run_id in computed else None)
                       for p in group.points]
            results = run_shared(trajectory_config(group.points[0].config), tid, members,
                                 trajectory_sink(key=group.key))
        except Exception as exc:  # every point of the attempt failed; the sweep goes on
            return outcomes + [RunOutcome(p.run_id, "failed", error=f"{type(exc).__name__}: {exc}") for p in todo]
    return outcomes + [RunOutcome(p.run_id, results[p.run_id].status, results[p.run_id].total_steps,
                                  results[p.run_id].wall_time_s) for p in todo]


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
              progress=None, on_outcome: Callable[[RunOutcome], None] | None = None,
              trajectory_sink: Callable | None = None) -> SweepResult:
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

    def landed(landed_outcomes: list[RunOutcome] | RunOutcome) -> None:
        nonlocal done, failures
        for outcome in _flat([landed_outcomes]):
            done += 1
            failures += outcome.status == "failed"
            if progress is not None:
                progress.update(len(skipped) + done, f"({len(skipped)} already complete)  failures {failures}")
            if on_outcome is not None:
                on_outcome(outcome)

    if progress is not None:
        progress.update(len(skipped), f"({len(skipped)} already complete)  failures 0")
    # A unit is run when one of its points is not complete; a group's complete points stay in it.
    pending = frozenset(p.run_id for p in todo)
    units = [u for u in work_units(points, trajectory_sink is not None)
             if any(p.run_id in pending for p in unit_points(u))]
    for u in units:
        if isinstance(u, SharedGroup):
            u.pending = pending & {p.run_id for p in u.points}
    task = functools.partial(execute_unit, sink_factory=sink_factory, is_complete=is_complete, lock=lock,
                             trajectory_sink=trajectory_sink)
    outcomes, interrupted = executor.run(task, units, landed) if units else ([], False)
    if progress is not None:
        progress.close()
    return SweepResult(_flat(outcomes), skipped, time.perf_counter() - t0, interrupted)


def _flat(outcomes: list) -> list[RunOutcome]:
    """Outcomes as executors hand them back: a unit's list, or one (an executor's own failure report)."""
    return [o for item in outcomes for o in (item if isinstance(item, list) else [item])]
