"""The Python side of a run: build the environment, drive the kernel per chunk, feed a sink.

Sink protocol: ``start(meta)`` once, then ``chunk(columns)`` and ``episode(summary)`` in
the order they happen, then ``end(status, info)`` once. A chunk holds whole steps of one or several
episodes, in order; an episode's summary is delivered once its last step has been delivered in a
chunk. Arrays handed to a sink are only valid during the call: a sink that keeps them copies them.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from . import kernel as K
from tirl_core.spec.config import HUMAN, AgentConfig, EnvConfig, RunConfig, TrainConfig, to_dict
from tirl_core.spec.text import ConfigError
from tirl_core.env.gym_tasks import tabular_env
from tirl_core.env.maze_generators import build_maze
from tirl_core.spec.records import (BEHAVIOUR_NAMES, COUNTER_NAMES, STEP_COLUMNS, TEACHER_COLUMNS, step_column_names,
                                    teacher_column)
from tirl_core.env.tabular import TabularEnv
from tirl_core.teachers.behaviours import TeacherTables, build_teachers
from .splitmix import rng_seed, rng_uniform
from .stopping import Tally
from .teacher_signals import (FB_DELAY, FB_FAVOUR, FB_FLIP, FB_SIGMOID, WRONG_FIXED, WRONG_RANDOM, WRONG_READING,
                              WRONG_SOFTMAX)

CHOICES = {
    "td_gate": {"signed": K.GATE_SIGNED, "abs": K.GATE_ABS, "none": K.GATE_NONE},
    "no_feedback": {"skip": K.NOFB_SKIP, "zero": K.NOFB_ZERO},
    "trust_state": {"s": K.TRUST_AT_S, "s_prev": K.TRUST_AT_SPREV},
    "wrong_instruction": {"fixed": WRONG_FIXED, "random": WRONG_RANDOM},
    "replay_sampling": {"with_replacement": K.SAMPLE_WITH, "without_replacement": K.SAMPLE_WITHOUT},
    "replay_apply": {"sequential": K.APPLY_SEQUENTIAL, "batch": K.APPLY_BATCH},
    "trust": {"model": K.TRUST_MODEL, "off": K.TRUST_OFF, "oracle": K.TRUST_ORACLE},
    "advice": K.ADVICE_CODES,
}
# A teacher's error model's modes (error_models.INSTRUCTION_MODES / FEEDBACK_MODES) as kernel codes.
ERROR_MODE_CODES = {
    "instruction": {"reading": WRONG_READING, "fixed": WRONG_FIXED, "random": WRONG_RANDOM,
                    "softmax": WRONG_SOFTMAX},
    "feedback": {"flip": FB_FLIP, "sigmoid": FB_SIGMOID, "favour": FB_FAVOUR, "delay": FB_DELAY},
}
RESULT_CONFIG_EXCLUDE = (("train", "chunk_steps"),)  # fields that never change results
# Fields added after runs were stored: left out of the fingerprint at their defaults, so a run that does
# not set them keeps the run id it had before they existed (its results are bitwise the same).
LATER_AGENT_FIELDS = ("advice", "advice_c")


# ----------------------------------------------------------------------------- run identity

def result_data(cfg: RunConfig) -> dict:
    """The resolved config (seed included) as data, minus fields that cannot change results.

    A file maze counts by its content, not its path: edit the file and the run is a new run.
    """
    data = to_dict(cfg)
    for section, key in RESULT_CONFIG_EXCLUDE:
        data[section].pop(key, None)
    defaults = to_dict(AgentConfig())
    for key in LATER_AGENT_FIELDS:
        if data["agent"].get(key) == defaults[key]:
            del data["agent"][key]
    if data["env"] == to_dict(EnvConfig()):
        del data["env"]  # the maze: run ids from before env.id existed stay the same
    if cfg.maze.generator == "file" and not cfg.env.is_gym:
        from tirl_core.env.maze_formats import file_digest
        data["maze"]["file_sha256"] = file_digest(cfg.maze.file)
    return data


def digest(data: dict) -> str:
    """sha256 of JSON data, keys sorted."""
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def config_fingerprint(cfg: RunConfig) -> str:
    """sha256 of ``result_data(cfg)``."""
    return digest(result_data(cfg))


def sparsity_label(cfg: RunConfig) -> str:
    if not cfg.teachers:
        return "none"
    return f"{cfg.teachers[0].sparsity:g}"


def run_id_for(cfg: RunConfig) -> str:
    """Readable and unique: experiment, sparsity, seed and a hash of everything else."""
    return f"{cfg.experiment}-sp{sparsity_label(cfg)}-s{cfg.seed}-{config_fingerprint(cfg)[:10]}"


# ----------------------------------------------------------------------------- sink protocol

@dataclass
class RunMeta:
    """What a sink learns at ``start``: the run, its environment (a maze run's layout is ``env.maze``),
    its teachers and the step record's column names."""

    run_id: str
    config: RunConfig
    env: TabularEnv
    teachers: TeacherTables
    column_names: list

    @property
    def n_teachers(self) -> int:
        return self.teachers.n_teachers


@dataclass
class EpisodeSummary:
    episode: int
    length: int
    success: bool
    reached_goal: bool
    episode_return: float
    wall_time_s: float
    steps_total: int
    counters: np.ndarray         # (K, 6) int64, COUNTER_NAMES
    phase: np.ndarray            # (K,) int: index into each teacher's schedule
    behaviour: list              # (K,) behaviour names
    trust_in_zone: np.ndarray    # (K,) mean trust over free cells inside the zone (NaN without zone)
    trust_out_zone: np.ndarray   # (K,) mean trust over free cells outside the zone
    trust: np.ndarray            # (K, S) float32 trust map
    h: np.ndarray                # (K, S, A) float32 teacher value H (A = 4 in the maze)
    v: np.ndarray                # (S,) float32 critic
    policy: np.ndarray           # (S, A) float32 actor pi(s, .)


class Sink(Protocol):
    def start(self, meta: RunMeta) -> None: ...
    def chunk(self, columns: dict[str, np.ndarray]) -> None: ...
    def episode(self, summary: EpisodeSummary) -> None: ...
    def end(self, status: str, info: dict) -> None: ...


class NullSink:
    """Discards everything (benchmarks, dry runs)."""

    def start(self, meta: RunMeta) -> None: ...
    def chunk(self, columns: dict[str, np.ndarray]) -> None: ...
    def episode(self, summary: EpisodeSummary) -> None: ...
    def end(self, status: str, info: dict) -> None: ...


class MemorySink:
    """Keeps every record in memory: concatenated step columns and the list of episode summaries."""

    def __init__(self) -> None:
        self.meta: RunMeta | None = None
        self._chunks: list[dict[str, np.ndarray]] = []
        self.episodes: list[EpisodeSummary] = []
        self.status: str | None = None
        self.info: dict = {}

    def start(self, meta: RunMeta) -> None:
        self.meta = meta

    def chunk(self, columns: dict[str, np.ndarray]) -> None:
        self._chunks.append({k: v.copy() for k, v in columns.items()})

    def episode(self, summary: EpisodeSummary) -> None:
        self.episodes.append(summary)

    def end(self, status: str, info: dict) -> None:
        self.status, self.info = status, info

    @property
    def steps(self) -> dict[str, np.ndarray]:
        if not self._chunks:
            return {}
        return {k: np.concatenate([c[k] for c in self._chunks]) for k in self._chunks[0]}


class MultiSink:
    """Fans every call out to several sinks (the CLI composes Parquet + Rerun with it)."""

    def __init__(self, *sinks: Any) -> None:
        self.sinks = sinks

    def start(self, meta: RunMeta) -> None:
        for s in self.sinks:
            s.start(meta)

    def chunk(self, columns: dict[str, np.ndarray]) -> None:
        for s in self.sinks:
            s.chunk(columns)

    def episode(self, summary: EpisodeSummary) -> None:
        for s in self.sinks:
            s.episode(summary)

    def end(self, status: str, info: dict) -> None:
        for s in self.sinks:
            s.end(status, info)


# ----------------------------------------------------------------------------- the engine state

def environment(cfg: RunConfig) -> TabularEnv:
    """The environment of ``cfg``: its Gymnasium env (env.id = gym:<ID>) or its maze."""
    if cfg.env.is_gym:
        return tabular_env(cfg)
    return TabularEnv.from_maze(build_maze(cfg.maze), cfg.train.step_cut_factor)


def check_buffers(buffers: tuple) -> None:
    """The kernel's output buffers are records.STEP_COLUMNS then TEACHER_COLUMNS, in order, by name and
    dtype: a reordered, renamed or retyped column fails here, before any step is written."""
    steps, teachers = buffers
    for group, columns, ndim in ((steps, STEP_COLUMNS, 1), (teachers, TEACHER_COLUMNS, 2)):
        expected = [(name, np.dtype(dt)) for name, dt, _ in columns]
        got = [(name, np.asarray(arr).dtype) for name, arr in zip(group._fields, group)]
        if got != expected:
            raise AssertionError(f"kernel output buffers {got} do not match records {expected}")
        if any(np.ndim(arr) != ndim for arr in group):
            raise AssertionError(f"kernel output buffers of {type(group).__name__} must be {ndim}-D")


def parameter_vector(cfg: RunConfig, layout: dict, dtype: type) -> np.ndarray:
    """The kernel's ``hp`` or ``opts`` (``layout``: kernel.HP_LAYOUT / OPT_LAYOUT): each slot the value of
    the config field it names, a choice (a reading's, agent.advice) as its kernel code (CHOICES)."""
    values = []
    for slot in range(len(layout)):
        section, _, name = layout[slot].partition(".")
        value = getattr(getattr(cfg, section), name)
        values.append(CHOICES[name][value] if isinstance(value, str) else value)
    return np.array(values, dtype=dtype)


@dataclass
class Engine:
    """All arrays of one run: environment tables, learned values, replay buffer, buffers, RNG."""

    cfg: RunConfig
    env: TabularEnv
    teachers: TeacherTables
    arrays: dict = field(default_factory=dict)
    out: dict = field(default_factory=dict)
    capacity: int = 0

    @classmethod
    def build(cls, cfg: RunConfig, env: TabularEnv | None = None, capacity: int | None = None) -> Engine:
        """The engine of ``cfg`` on ``env`` (default ``environment(cfg)``); ``capacity``: rows per
        kernel call (default train.chunk_steps)."""
        env = env if env is not None else environment(cfg)
        eng = cls(cfg, env, build_teachers(cfg.teachers, env, cfg.seed))
        eng._allocate(capacity or cfg.train.chunk_steps)
        return eng

    def _allocate(self, capacity: int) -> None:
        cfg, env, tt = self.cfg, self.env, self.teachers
        n_s, n_a, n_k, a = env.n_states, env.n_actions, tt.n_teachers, cfg.agent
        rng = np.zeros(1, dtype=np.uint64)
        rng_seed(rng, cfg.seed)
        p_wrong_i, p_wrong_f, correct = tt.error_arrays(0)
        err_mode = np.array([[ERROR_MODE_CODES["instruction"][e.instruction_mode],
                              ERROR_MODE_CODES["feedback"][e.feedback_mode], e.delay] for e in tt.errors],
                            dtype=np.int64).reshape(n_k, 3)
        lag = 1 + max([e.delay for e in tt.errors], default=0)
        self.arrays = dict(
            **env.kernel_tables(),
            env_i=np.array([env.starts[0], env.cut_steps], dtype=np.int64),
            hp=parameter_vector(cfg, K.HP_LAYOUT, np.float64), opts=parameter_vector(cfg, K.OPT_LAYOUT, np.int64),
            zone=tt.zone, wrong=tt.wrong_action, p_instr=tt.p_instruction, p_fb=tt.p_feedback,
            behaviour=np.zeros(n_k, dtype=np.int8),
            p_wrong_i=p_wrong_i, p_wrong_f=p_wrong_f, correct=correct, err_mode=err_mode,
            instr_probs=np.array([e.instruction_probs for e in tt.errors]).reshape(n_k, n_s, n_a),
            fb_pos=np.array([e.feedback_pos for e in tt.errors]).reshape(n_k, n_s, n_a),
            lag_sa=np.zeros((lag, 2), dtype=np.int64),
            prefs=np.zeros((n_s, n_a)), pi=np.full((n_s, n_a), 1.0 / n_a),
            v=np.zeros(n_s), h=np.zeros((n_k, n_s, n_a)),
            h_dist=np.full((n_k, n_s, n_a), 1.0 / n_a),
            trust=np.full((n_k, n_s), K.initial_trust(K.ADVICE_CODES[a.advice], n_a)),
            labels=np.zeros((n_k, n_s, n_a)), beta=np.ones((n_k, n_s, 2)), agree=np.zeros((n_k, 2)),
            rb_i=np.zeros((a.buffer_size, 7), dtype=np.int32), rb_r=np.zeros(a.buffer_size),
            rb_f=np.zeros((n_k, a.buffer_size), dtype=np.int8), rb_fg=np.zeros((n_k, a.buffer_size), dtype=np.bool_),
            ctx=np.array([self.next_start(rng), 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.int64),
            ctx_f=np.zeros(n_k, dtype=np.int8), ctx_fg=np.zeros(n_k, dtype=np.bool_),
            ep_f=np.zeros(1), counters=np.zeros((n_k, len(COUNTER_NAMES)), dtype=np.int64), rng=rng,
            ext_instr=np.full(n_k, K.EXT_SIMULATED, dtype=np.int64),
        )
        self.capacity = cap = capacity
        self.out = {name: np.zeros(cap, dtype=dt) for name, dt, _ in STEP_COLUMNS}
        for name, dt, _ in TEACHER_COLUMNS:
            self.out[name] = np.zeros((n_k, cap), dtype=dt)
        # The kernel's arguments: the same arrays, grouped by name (kernel.ARRAY_GROUPS).
        self.groups = tuple(group(**{f: self.arrays[f] for f in group._fields}) for group in K.ARRAY_GROUPS)
        grouped = [f for group in K.ARRAY_GROUPS for f in group._fields]
        if sorted(grouped) != sorted(self.arrays):
            raise AssertionError(f"kernel.ARRAY_GROUPS {grouped} and Engine.arrays {list(self.arrays)} disagree")
        self.buffers = (K.StepBuffers(**{f: self.out[f] for f in K.StepBuffers._fields}),
                        K.TeacherBuffers(**{f: self.out[f] for f in K.TeacherBuffers._fields}))
        check_buffers(self.buffers)

    def step(self) -> tuple[int, bool]:
        """Run the kernel into the step buffers; returns (rows written, episode ended)."""
        written, ended = K.run_chunk(*self.groups, *self.buffers, self.capacity)
        if ended and len(self.env.starts) > 1:
            self.arrays["ctx"][K.CTX_STATE] = self.next_start(self.arrays["rng"])
        return written, ended

    def next_start(self, rng: np.ndarray) -> int:
        """An episode's first state: the only start, or one drawn with the run's RNG (right after the
        kernel ended the last episode, so the draws stay in one order whatever the chunk size)."""
        starts = self.env.starts
        if len(starts) == 1:
            return int(starts[0])
        return int(starts[min(int(np.searchsorted(self.env.start_cum, rng_uniform(rng), side="right")),
                              len(starts) - 1)])

    def columns(self, n: int, out: dict | None = None) -> dict[str, np.ndarray]:
        """The first n buffered rows (of ``out``, default the kernel's buffers) as flat named columns
        (views), derived columns added."""
        o = self.out if out is None else out
        cols = {name: o[name][:n] for name, _, _ in STEP_COLUMNS}
        for k in range(self.teachers.n_teachers):
            for name, _, _ in TEACHER_COLUMNS:
                cols[teacher_column(name, k)] = o[name][k, :n]
            cols[teacher_column("followed", k)] = o["chooser"][:n] == k
        return cols

    def cut_episode(self) -> None:
        """End the current episode here, as the kernel does at the step cut (session.Session.reset)."""
        ctx = self.arrays["ctx"]
        ctx[K.CTX_STATE] = self.next_start(self.arrays["rng"])
        ctx[K.CTX_STEP] = ctx[K.CTX_HAS_PREV] = 0
        ctx[K.CTX_EPISODE] += 1
        self.arrays["ctx_f"][:] = 0
        self.arrays["ctx_fg"][:] = False

    def begin_episode(self, episode: int) -> int:
        """Set the schedule of ``episode`` and zero its counters; returns the global step it starts at."""
        arrays = self.arrays
        arrays["behaviour"][:] = self.teachers.behaviours(episode)
        if self.teachers.changes_over_episodes:  # a drifting error model: this episode's probabilities
            for name, values in zip(("p_wrong_i", "p_wrong_f", "correct"), self.teachers.error_arrays(episode)):
                arrays[name][:] = values
        arrays["counters"][:] = 0
        arrays["ep_f"][:] = 0.0
        return int(arrays["ctx"][K.CTX_GLOBAL])

    def episode_summary(self, episode: int, start_global: int, reached: bool, wall_time_s: float) -> EpisodeSummary:
        """The summary of the episode that just ended (its steps from ``start_global`` on)."""
        arrays, tt = self.arrays, self.teachers
        length = int(arrays["ctx"][K.CTX_GLOBAL]) - start_global
        inside, outside = self.zone_trust_means()
        phases = np.array([tt.phase_index(k, episode) for k in range(tt.n_teachers)], dtype=np.int64)
        return EpisodeSummary(
            episode=episode, length=length, success=reached and length <= self.env.success_steps,
            reached_goal=reached, episode_return=float(arrays["ep_f"][0]), wall_time_s=wall_time_s,
            steps_total=int(arrays["ctx"][K.CTX_GLOBAL]), counters=arrays["counters"].copy(), phase=phases,
            behaviour=[BEHAVIOUR_NAMES[int(b)] for b in arrays["behaviour"]],
            trust_in_zone=inside, trust_out_zone=outside,
            trust=_f32(arrays["trust"]), h=_f32(arrays["h"]), v=_f32(arrays["v"]), policy=_f32(arrays["pi"]))

    def meta(self, run_id: str) -> RunMeta:
        return RunMeta(run_id, self.cfg, self.env, self.teachers, step_column_names(self.teachers.n_teachers))

    def reached_goal(self, row: int) -> bool:
        """Buffered step ``row`` ended its episode in a goal (not in a FrozenLake hole)."""
        return bool(self.out["terminal"][row]) and bool(self.env.goal_states[self.out["next_state"][row]])

    def zone_trust_means(self) -> tuple[np.ndarray, np.ndarray]:
        return zone_trust_means(self.arrays["trust"], self.teachers.zone, self.env.free_states)


def zone_trust_means(trust: np.ndarray, zone: np.ndarray, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per teacher, the mean trust (K, S) over free cells inside / outside its zone (NaN: no such cell)."""
    inside, outside = [], []
    for k in range(zone.shape[0]):
        zin = zone[k] & free
        zout = ~zone[k] & free
        inside.append(float(trust[k, zin].mean()) if zin.any() else float("nan"))
        outside.append(float(trust[k, zout].mean()) if zout.any() else float("nan"))
    return np.array(inside), np.array(outside)


# ----------------------------------------------------------------------------- run

@dataclass
class RunResult:
    run_id: str
    status: str            # stopping.py's outcomes (converged, fixed_episodes, ...), stopped (a Session), failed
    episodes: int
    total_steps: int
    wall_time_s: float
    converged: bool
    final_streak: int
    diverged: str | None = None  # diverged: which learned table stopped being finite, after which episode

    @classmethod
    def of(cls, run_id: str, status: str, tally: Tally, train: TrainConfig, total_steps: int,
           wall_time_s: float) -> RunResult:
        """The result of a run whose episodes ``tally`` counted, ended with outcome ``status``."""
        return cls(run_id, status, tally.episodes, total_steps, wall_time_s, tally.converged(train), tally.streak,
                   tally.diverged)

    def end_info(self) -> dict:
        """What ``Sink.end`` gets with the outcome (``diverged`` only when the run diverged)."""
        return {"episodes": self.episodes, "total_steps": self.total_steps, "wall_time_s": self.wall_time_s,
                "converged": self.converged, "final_streak": self.final_streak,
                **({"diverged": self.diverged} if self.diverged else {})}

    @property
    def steps_per_s(self) -> float:
        return self.total_steps / self.wall_time_s if self.wall_time_s > 0 else float("nan")


def run(cfg: RunConfig, sink: Sink | None = None, progress: Callable[[int, int, int], None] | None = None,
        run_id: str | None = None) -> RunResult:
    """Train one agent under ``cfg``, handing every record to ``sink``. Deterministic in (cfg, seed).

    ``progress(episode, total_steps, streak)`` is called after each episode.
    A failure inside the run reaches the sink as ``end('failed', {'error': ...})`` before it propagates.
    """
    humans = [k for k, t in enumerate(cfg.teachers) if t.kind == HUMAN]
    if humans:   # the engine never speaks for a person: such a run would be one without them
        raise ConfigError(f"teachers.{humans[0]} is a person (kind human): a run cannot teach for them; "
                          "replay their session (tirl teach verify RUN_ID) or run its counterpart.toml")
    sink = sink if sink is not None else NullSink()
    rid = run_id or run_id_for(cfg)
    eng = Engine.build(cfg)
    meta = eng.meta(rid)
    sink.start(meta)
    t0 = time.perf_counter()
    try:
        result = _train(cfg, eng, sink, progress, rid, t0)
    except BaseException as exc:
        sink.end("failed", {"error": f"{type(exc).__name__}: {exc}",
                            "wall_time_s": time.perf_counter() - t0})
        raise
    sink.end(result.status, result.end_info())
    return result


def _f32(values: np.ndarray) -> np.ndarray:
    """The float32 copy a sink gets; a value beyond float32 becomes inf silently (the stopping rule's
    ``divergence`` reports it)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return values.astype(np.float32)


def _train(cfg: RunConfig, eng: Engine, sink: Sink, progress, rid: str, t0: float) -> RunResult:
    """Episodes until the stopping rule (``stopping.Tally.outcome``) gives the outcome."""
    arrays, tally = eng.arrays, Tally()
    while (status := tally.outcome(cfg.train)) is None:
        start_global, t_ep = eng.begin_episode(tally.episodes), time.perf_counter()
        ended = False
        while not ended:  # one call per full buffer; the episode's steps reach the sink before its summary
            written, ended = eng.step()
            reached = eng.reached_goal(written - 1)
            sink.chunk(eng.columns(written))
        summary = eng.episode_summary(tally.episodes, start_global, reached, time.perf_counter() - t_ep)
        tally = tally.after(summary)
        sink.episode(summary)
        if progress is not None:
            progress(tally.episodes, int(arrays["ctx"][K.CTX_GLOBAL]), tally.streak)
    return RunResult.of(rid, status, tally, cfg.train, int(arrays["ctx"][K.CTX_GLOBAL]), time.perf_counter() - t0)
