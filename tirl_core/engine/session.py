"""A run advanced one step at a time from Python, with teaching signals from the simulated teachers
or from the caller (a person, another program): ``tirl_core.Session``.

>>> from tirl_core import Session, load_config
>>> session = Session(load_config("exp1", sets=["maze.size=11"]), seed=0)
>>> obs = session.reset()
>>> step = session.step()                       # the simulated teacher speaks, as in ``tirl run``
>>> step = session.step(instruction=2)          # the caller instructs "down" instead
>>> session.give_feedback(+1)                   # ...and judges the action just played
>>> session.trust, session.h, session.v, session.policy      # the learned tables after the step
>>> session.close()

It drives the same compiled kernel as ``tirl run``, one step per call, with the same episode
bookkeeping (``runner.Engine``): a session stepped with the simulated teachers' signals writes the
same step records, bit for bit, as ``tirl run`` (tests/test_gym_session.py). A caller's instruction
replaces the simulated teacher's draw inside the kernel (the draws still happen, so the random
stream stays in step). A caller's feedback on the action just played replaces the simulated one:
feedback on step t enters learning only through the transition stored at step t + 1 (f_prev of
Algorithm 3), so feedback given after seeing the action is exactly feedback given during the step.

A teacher slot only the caller fills: ``Session(cfg, callers=("you",))`` adds a teacher with
sparsity 0 (the simulation never speaks for it). Records go to any sink (``tirl_logging.make_run_sink``
puts a session into the store like any other run); the run id ends in ``-session-<hex>`` since the
caller's signals are not in the config.
"""

from __future__ import annotations

import copy
import time
import uuid
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kernel as K
from tirl_core.spec.config import RunConfig, TeacherConfig, validate
from tirl_core.spec.text import ConfigError
from tirl_core.spec.records import STEP_COLUMNS, TEACHER_COLUMNS
from .runner import Engine, EpisodeSummary, NullSink, RunResult, Sink, run_id_for
from .stopping import STOPPED, Tally

FEEDBACK_VALUES = (-1, 0, 1)


class SessionError(ConfigError):
    """A session used out of order or given an invalid signal (one-line message)."""


@dataclass
class Step:
    """One step of a session: what was played, and every teacher's signals and trust there."""

    episode: int
    step: int                 # within the episode
    state: int                # where the action was chosen
    action: int
    reward: float
    obs: int                  # the state reached (s')
    terminated: bool          # s' ends the episode (the goal, or a hole)
    truncated: bool           # the step cut ended the episode
    chooser: int              # -1 the actor, k teacher k
    instructions: np.ndarray  # (K,) the instruction of each teacher at ``state``, -1 none
    feedback: np.ndarray      # (K,) each teacher's feedback on ``action``, 0 none
    trust: np.ndarray         # (K,) the trust in each teacher at ``state`` used for the decision


class Session:
    """See the module docstring. ``seed`` replaces ``cfg.seed``; ``sink`` gets the records."""

    def __init__(self, cfg: RunConfig, seed: int | None = None, *, sink: Sink | None = None,
                 callers: tuple[str, ...] | list[str] = (), run_id: str | None = None) -> None:
        cfg = copy.deepcopy(cfg)
        if seed is not None:
            cfg.seed = seed
        cfg.teachers = list(cfg.teachers) + [TeacherConfig(name=name, sparsity=0.0) for name in callers]
        self.cfg = validate(cfg)
        self.engine = eng = Engine.build(self.cfg, capacity=1)    # the kernel writes one row per call
        self.run_id = run_id or f"{run_id_for(self.cfg)}-session-{uuid.uuid4().hex[:8]}"
        self.sink = sink if sink is not None else NullSink()
        self.names = list(eng.teachers.names)
        self.capacity = self.cfg.train.chunk_steps                # rows handed to the sink per chunk
        n_k = eng.teachers.n_teachers
        self._rows = {name: np.zeros(self.capacity, dtype=dt) for name, dt, _ in STEP_COLUMNS}
        self._rows.update({name: np.zeros((n_k, self.capacity), dtype=dt) for name, dt, _ in TEACHER_COLUMNS})
        self._fill, self._pending, self._closed = 0, None, False
        self._ended = Tally()                                  # the episodes handed to the sink
        self.last_summary: EpisodeSummary | None = None
        self.sink.start(eng.meta(self.run_id))
        self._t0 = time.perf_counter()
        self._begin()

    # ------------------------------------------------------------------ what the caller sees
    @property
    def state(self) -> int:
        """The state the agent acts in next."""
        return int(self.engine.arrays["ctx"][K.CTX_STATE])

    @property
    def steps(self) -> int:
        return int(self.engine.arrays["ctx"][K.CTX_GLOBAL])

    @property
    def trust(self) -> np.ndarray:
        """(K, S) trust in each teacher (a copy)."""
        return self.engine.arrays["trust"].copy()

    @property
    def h(self) -> np.ndarray:
        """(K, S, A) each teacher's value H (a copy)."""
        return self.engine.arrays["h"].copy()

    @property
    def v(self) -> np.ndarray:
        """(S,) the critic (a copy)."""
        return self.engine.arrays["v"].copy()

    @property
    def policy(self) -> np.ndarray:
        """(S, A) the actor's pi(a | s) (a copy)."""
        return self.engine.arrays["pi"].copy()

    @property
    def episode(self) -> int:
        """How many episodes have been handed to the sink (the one that just ended goes at the next call)."""
        return self._ended.episodes

    @property
    def tally(self) -> Tally:
        """What the stopping rule reads: the episodes ended, the one that just ended included (its
        summary reaches the sink at the next call: feedback on its last action may still come)."""
        if self._pending is None:
            return self._ended
        return self._ended.after(self._summary())

    @property
    def done(self) -> bool:
        """The stopping rule of ``tirl run`` says stop (``stopping.Tally.outcome``: diverged, converged,
        trapped, the episode budget)."""
        return self.tally.outcome(self.cfg.train) is not None

    # ------------------------------------------------------------------ stepping
    def reset(self) -> int:
        """Start an episode; returns its state. Mid-episode, the episode is cut first (as the step cut)."""
        self._settle()
        if self.engine.arrays["ctx"][K.CTX_STEP] > 0:
            self.engine.cut_episode()
            self._pending = False
            self._settle()
        return self.state

    def step(self, instruction: Any = None, feedback: Any = None) -> Step:
        """Advance one step. ``instruction``: the caller's instruction for this state (an action, or -1
        for "none"); ``feedback``: its feedback on the action played (+1, -1, 0, or a function
        ``(state, action) -> value``). Either may be one value (one teacher), a list (one per teacher,
        None = simulated) or a dict {teacher index or name: value}; None leaves the simulation's."""
        self._settle()
        eng = self.engine
        ext = eng.arrays["ext_instr"]
        for k, a in self._per_teacher(instruction, "instruction").items():
            if not (isinstance(a, (int, np.integer)) and -1 <= a < eng.env.n_actions) or isinstance(a, bool):
                raise SessionError(f"instruction {a!r} for {self.names[k]!r}: an action 0..{eng.env.n_actions - 1} "
                                   "or -1 (none)")
            ext[k] = int(a)
        try:
            _, ended = eng.step()
        finally:
            ext[:] = K.EXT_SIMULATED
        row = self._fill
        for name, _, _ in STEP_COLUMNS:
            self._rows[name][row] = eng.out[name][0]
        for name, _, _ in TEACHER_COLUMNS:
            self._rows[name][:, row] = eng.out[name][:, 0]
        self._fill += 1
        self._pending = eng.reached_goal(0) if ended else None
        if feedback is not None:
            self.give_feedback(feedback)
        return self._step_of(row, ended)

    def give_feedback(self, feedback: Any) -> None:
        """The caller's feedback on the action just played (after ``step``, before the next one)."""
        if self._fill == 0 or self._closed:
            raise SessionError("feedback is on the step just played: call give_feedback after step()")
        row, arrays = self._fill - 1, self.engine.arrays
        state, action = int(self._rows["state"][row]), int(self._rows["action"][row])
        for k, f in self._per_teacher(feedback, "feedback").items():
            f = f(state, action) if callable(f) else f
            if f not in FEEDBACK_VALUES or isinstance(f, bool):
                raise SessionError(f"feedback {f!r} for {self.names[k]!r}: one of +1, -1, 0 (none)")
            old = int(self._rows["feedback"][k, row])
            counters = arrays["counters"][k]
            if old:
                counters[K.CNT_FB_POS if old > 0 else K.CNT_FB_NEG] -= 1
            if f:
                counters[K.CNT_FB_POS if f > 0 else K.CNT_FB_NEG] += 1
            self._rows["feedback"][k, row] = f
            if self._pending is None:           # the episode goes on: this is f_prev of the next transition
                arrays["ctx_f"][k], arrays["ctx_fg"][k] = f, f != 0

    def close(self) -> RunResult:
        """Deliver everything to the sink and end the run; an unfinished episode is cut first."""
        if self._closed:
            raise SessionError("the session is closed")
        self.reset()
        self._flush()
        self._closed = True
        result = self.result()
        self.sink.end(result.status, result.end_info())
        return result

    def result(self) -> RunResult:
        """The run so far: the stopping rule's outcome over the episodes ended, or ``stopped``."""
        status = self.tally.outcome(self.cfg.train) or STOPPED
        return RunResult.of(self.run_id, status, self.tally, self.cfg.train, self.steps,
                            time.perf_counter() - self._t0)

    def __enter__(self) -> Session:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._closed:
            return
        if exc is None:
            self.close()
        else:
            self._closed = True
            self.sink.end("failed", {"error": f"{type(exc).__name__}: {exc}",
                                     "wall_time_s": time.perf_counter() - self._t0})

    # ------------------------------------------------------------------ bookkeeping (as runner._train)
    def _begin(self) -> None:
        self._start_global, self._t_episode = self.engine.begin_episode(self.episode), time.perf_counter()

    def _summary(self) -> EpisodeSummary:
        """The summary of the episode that just ended (``_pending``: whether it reached the goal)."""
        return self.engine.episode_summary(self.episode, self._start_global, bool(self._pending),
                                           time.perf_counter() - self._t_episode)

    def _settle(self) -> None:
        """Before the next kernel step: hand over a full buffer, or the episode that just ended."""
        if self._closed:
            raise SessionError("the session is closed")
        if self._pending is not None:
            self._flush()
            summary = self._summary()
            self._ended = self._ended.after(summary)
            self.sink.episode(summary)
            self.last_summary, self._pending = summary, None
            self._begin()
        elif self._fill == self.capacity:
            self._flush()

    def _flush(self) -> None:
        if self._fill:
            self.sink.chunk(self.engine.columns(self._fill, self._rows))
            self._fill = 0

    def _per_teacher(self, value: Any, what: str) -> dict[int, Any]:
        n_k = len(self.names)
        if value is None:
            return {}
        if isinstance(value, dict):
            out = {}
            for key, v in value.items():
                k = self.names.index(key) if key in self.names else key
                if not (isinstance(k, int) and 0 <= k < n_k):
                    raise SessionError(f"{what}: no teacher {key!r} (teachers: {self.names or 'none'})")
                if v is not None:
                    out[k] = v
            return out
        if isinstance(value, (list, tuple)):
            if len(value) != n_k:
                raise SessionError(f"{what}: {len(value)} values for {n_k} teacher(s)")
            return {k: v for k, v in enumerate(value) if v is not None}
        if n_k != 1:
            raise SessionError(f"{what}: {n_k} teachers, give a list or a dict {{teacher: value}}")
        return {0: value}

    def _step_of(self, row: int, ended: bool) -> Step:
        r = self._rows
        terminated = bool(r["terminal"][row])
        return Step(episode=int(r["episode"][row]), step=int(r["step"][row]), state=int(r["state"][row]),
                    action=int(r["action"][row]), reward=float(r["reward"][row]), obs=int(r["next_state"][row]),
                    terminated=terminated, truncated=ended and not terminated, chooser=int(r["chooser"][row]),
                    instructions=r["instruction"][:, row].astype(np.int64),
                    feedback=r["feedback"][:, row].astype(np.int64), trust=r["trust"][:, row].astype(np.float64))

