"""Runs that share one trajectory: what determines a trajectory (``trajectory_key``), and computing
a group of runs that share it once (``run_shared``).

A silent teacher (it never speaks: sparsity 0, or a schedule of silent phases) draws no random
number (``teacher_signals``), so a run whose teachers are all silent is, step for step, the run
without them: Exp 1-4 at sparsity 0 and the no-teacher baseline of one maze and seed are one
trajectory. Its records add only what a silent teacher records (``records.SILENT_TEACHER_VALUES``,
its zones at s), and only under a reading where nothing but feedback moves H and trust
(``no_feedback = "skip"``, ``trust`` "model" or "off"): under ``no_feedback = "zero"`` a silent
teacher's H is still updated with f = 0 and its trust moves with the actor, under ``trust =
"oracle"`` its recorded trust is its correctness; such runs are computed on their own.

The stopping fields (``train.episodes``, ``success_streak``, ``max_episodes``,
``stop_after_cut_episodes``) decide where a run stops, never what it does before: runs that differ
only there are prefixes of one trajectory. ``run_shared`` runs the trajectory until every run of
the group has stopped by its own rule (``stopping.Tally``, counted on its own episodes), so the
longest is computed once and each run is the trajectory cut at its own last episode.

The sinks see exactly what a fresh run of each member would hand them (``tests`` check this bitwise),
except that the steps go once to the trajectory's sink and each member's sink is told, by the
composition root, to keep none of its own (docs/schema.md, "Shared runs").
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from tirl_core.spec.config import HUMAN, RunConfig, TrainConfig
from tirl_core.spec.records import (BEHAVIOUR_NAMES, COUNTER_NAMES, SILENT_TEACHER_VALUES, TEACHER_COLUMNS,
                                    step_column_names, teacher_column)
from tirl_core.teachers.behaviours import build_teachers

from . import kernel as K
from .runner import Engine, RunMeta, RunResult, Sink, digest, result_data, zone_trust_means
from .stopping import Tally

STOPPING_FIELDS = ("episodes", "success_streak", "max_episodes", "stop_after_cut_episodes")
# Reading fields that only act through a teacher's signals (replay_* drive the agent and stay).
TEACHER_READING_FIELDS = ("td_gate", "no_feedback", "trust_state", "wrong_instruction", "trust")
SHAREABLE_READING = {"no_feedback": ("skip",), "trust": ("model", "off")}   # silent records are constants
TRAJECTORY_PREFIX = "traj-"


def is_silent(teacher) -> bool:
    """The teacher never speaks: it draws no instruction and no feedback (a person is never simulated)."""
    if teacher.kind == HUMAN:
        return False
    never_drawn = teacher.p_instruction <= 0 and teacher.p_feedback <= 0
    return never_drawn or all(phase.behaviour == "silent" for phase in teacher.schedule)


def trajectory_key(cfg: RunConfig) -> str | None:
    """What determines the trajectory of ``cfg``, as a digest, when its records can be derived from
    that trajectory (every teacher silent, under a shareable reading), else None (computed alone).

    The key is the run's config (``runner.result_data``: seed, maze, env, agent, replay_*, the step
    cut) without what cannot act: its experiment name, its silent teachers, the reading fields that
    act only through teachers' signals, and the stopping fields (they cut the trajectory, see the
    module docstring)."""
    if not all(is_silent(t) for t in cfg.teachers):
        return None
    if cfg.teachers and any(getattr(cfg.reading, f) not in ok for f, ok in SHAREABLE_READING.items()):
        return None
    return digest(result_data(trajectory_config(cfg)))


def trajectory_config(cfg: RunConfig) -> RunConfig:
    """The config the shared trajectory is computed with: no teacher, the reading's teacher fields at
    their defaults, no experiment of its own, the stopping fields at their defaults (never read)."""
    reading = dataclasses.replace(cfg.reading, **{f: getattr(type(cfg.reading)(), f) for f in TEACHER_READING_FIELDS})
    train = dataclasses.replace(cfg.train, **{f: getattr(TrainConfig(), f) for f in STOPPING_FIELDS})
    return dataclasses.replace(cfg, experiment="trajectory", teachers=[], reading=reading, train=train)


def trajectory_id(key: str, rules: list[TrainConfig]) -> str:
    """The stored trajectory of ``key`` run until every one of ``rules`` stops: a longer group of
    rules is another trajectory (a stored one is never cut shorter under its readers)."""
    stops = sorted({tuple(getattr(r, f) for f in STOPPING_FIELDS) for r in rules})
    return f"{TRAJECTORY_PREFIX}{key[:16]}-{digest({'stops': stops})[:8]}"


class SilentTeachers:
    """A member run's view of the shared trajectory: its own silent teachers' step columns and episode
    fields added to the trajectory's records."""

    def __init__(self, cfg: RunConfig, env, run_id: str) -> None:
        self.cfg, self.env, self.run_id = cfg, env, run_id
        self.teachers = build_teachers(cfg.teachers, env, cfg.seed)
        n_k = self.teachers.n_teachers
        self.trust = np.ones((n_k, env.n_states), np.float32)
        self.h = np.zeros((n_k, env.n_states, env.n_actions), np.float32)
        self.zone_means = zone_trust_means(self.trust, self.teachers.zone, env.free_states)

    def meta(self) -> RunMeta:
        return RunMeta(self.run_id, self.cfg, self.env, self.teachers, step_column_names(self.teachers.n_teachers))

    def columns(self, cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The trajectory's step columns with this run's teacher columns (as ``Engine.columns`` names them)."""
        out = dict(cols)
        n = len(cols["state"])
        for k in range(self.teachers.n_teachers):
            for name, dtype, _ in TEACHER_COLUMNS:
                if name == "in_zone":
                    out[teacher_column(name, k)] = self.teachers.zone[k][cols["state"]]
                else:
                    out[teacher_column(name, k)] = np.full(n, SILENT_TEACHER_VALUES[name], dtype=dtype)
            out[teacher_column("followed", k)] = cols["chooser"] == k
        return out

    def summary(self, summary):
        """The trajectory's episode summary with this run's teachers: nothing counted, trust 1, H 0."""
        n_k, e = self.teachers.n_teachers, summary.episode
        return dataclasses.replace(
            summary, counters=np.zeros((n_k, len(COUNTER_NAMES)), np.int64),
            phase=np.array([self.teachers.phase_index(k, e) for k in range(n_k)], dtype=np.int64),
            behaviour=[BEHAVIOUR_NAMES[int(b)] for b in self.teachers.behaviours(e)],
            trust_in_zone=self.zone_means[0].copy(), trust_out_zone=self.zone_means[1].copy(),
            trust=self.trust.copy(), h=self.h.copy())


@dataclasses.dataclass
class Member:
    """One run of a shared group: its config and run id, and its sink (None: a run already stored,
    whose stopping rule still sets how long the trajectory runs)."""

    cfg: RunConfig
    run_id: str
    sink: Sink | None = None


def run_shared(trajectory: RunConfig, tid: str, members: list[Member], trajectory_sink: Sink,
               progress: Callable[[int, int], None] | None = None) -> dict[str, RunResult]:
    """Compute the trajectory once; every member with a sink gets its own records up to where its own
    stopping rule stops it. Returns each such member's result by run id.

    Members' sinks end after the trajectory's sink has ended, so no member is ever complete before
    the trajectory it reads exists. A failure ends every sink ``failed`` and propagates.
    """
    eng = Engine.build(trajectory)
    views = {m.run_id: SilentTeachers(m.cfg, eng.env, m.run_id) for m in members}
    writing = [m for m in members if m.sink is not None]
    started: list[Sink] = []
    t0 = time.perf_counter()
    try:
        trajectory_sink.start(eng.meta(tid))
        started.append(trajectory_sink)
        for m in writing:
            m.sink.start(views[m.run_id].meta())
            started.append(m.sink)
        results = _train_shared(eng, members, views, trajectory_sink, progress, t0)
    except BaseException as exc:
        info = {"error": f"{type(exc).__name__}: {exc}", "wall_time_s": time.perf_counter() - t0}
        for sink in started:
            sink.end("failed", info)
        raise
    total = int(eng.arrays["ctx"][K.CTX_GLOBAL])
    trajectory_sink.end("complete", {"episodes": int(eng.arrays["ctx"][K.CTX_EPISODE]), "total_steps": total,
                                     "wall_time_s": time.perf_counter() - t0})
    for m in writing:
        m.sink.end(results[m.run_id].status, results[m.run_id].end_info())
    return {m.run_id: results[m.run_id] for m in writing}


def _train_shared(eng: Engine, members: list[Member], views: dict, trajectory_sink: Sink, progress,
                  t0: float) -> dict[str, RunResult]:
    """Episodes until every member's stopping rule has given its outcome (``runner._train`` for many)."""
    tallies = {m.run_id: Tally() for m in members}
    active = list(members)
    results: dict[str, RunResult] = {}
    episode = 0
    while active:
        start_global, t_ep = eng.begin_episode(episode), time.perf_counter()
        ended = False
        while not ended:
            written, ended = eng.step()
            reached = eng.reached_goal(written - 1)
            cols = eng.columns(written)
            trajectory_sink.chunk(cols)
            for m in active:
                if m.sink is not None:
                    m.sink.chunk(views[m.run_id].columns(cols))
        summary = eng.episode_summary(episode, start_global, reached, time.perf_counter() - t_ep)
        trajectory_sink.episode(summary)
        still = []
        for m in active:
            own = views[m.run_id].summary(summary)
            tally = tallies[m.run_id] = tallies[m.run_id].after(own)
            if m.sink is not None:
                m.sink.episode(own)
            status = tally.outcome(m.cfg.train)
            if status is None:
                still.append(m)
            else:
                results[m.run_id] = RunResult.of(m.run_id, status, tally, m.cfg.train, summary.steps_total,
                                                 time.perf_counter() - t0)
        active = still
        episode += 1
        if progress is not None:
            progress(episode, int(eng.arrays["ctx"][K.CTX_GLOBAL]))
    return results
