"""Simulated non-expert teachers: erroneous zones, behaviour schedules, the kernel's teacher tables.

A teacher gives, at each step and each with its own sparsity, an instruction (an action for the
current state) and evaluative feedback on the action just played (+1 if it was optimal, -1 if not).
While the teacher's phase is ``erroneous`` its error model (``error_models``) corrupts signals; the
default model ``zone`` is the paper's: inside an erroneous zone instructions are never optimal and
feedback is flipped, exactly the paper's definition of an erroneous signal (III-C).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tirl_core.env.tabular import TabularEnv
from tirl_core.spec.config import TeacherConfig
from tirl_core.spec.records import BEHAVIOUR_CODES
from .error_models import ErrorTables, correctness_segments, error_tables
from .zones import zone_mask


@dataclass(frozen=True)
class Behaviour:
    """What a teacher does while a schedule phase puts it in this behaviour."""

    instructs: str      # the instruction it gives at a state (with probability p_instruction)
    feedback: str       # the evaluative feedback on the action played (with probability p_feedback)
    oracle: str         # the trust the oracle baseline (reading.trust=oracle) gives it


# The teacher model, one row per behaviour (codes: records.BEHAVIOUR_CODES). The kernel codes this
# table in one function, ``teacher_signals.teacher_behaviour``; adding a behaviour means a row here, a branch
# there, its code in records.py and its name in config.PhaseConfig's choices and docs.
BEHAVIOURS: dict[str, Behaviour] = {
    "expert": Behaviour(instructs="an optimal action", feedback="+1 if the action is optimal, else -1",
                        oracle="1 everywhere"),
    "erroneous": Behaviour(instructs="what its error model says (default zone: an optimal action outside its "
                                     "zones; inside, a non-optimal one, reading.wrong_instruction: fixed per "
                                     "state or random)",
                           feedback="what its error model says (default zone: as an expert outside its zones, "
                                    "flipped inside)",
                           oracle="its true correctness: the probability that its instruction at s is "
                                  "optimal (zone: 0 inside its zones, 1 outside)"),
    "silent": Behaviour(instructs="nothing", feedback="nothing", oracle="1 (it never instructs)"),
}
if set(BEHAVIOURS) != set(BEHAVIOUR_CODES):
    raise AssertionError(f"teachers.BEHAVIOURS {sorted(BEHAVIOURS)} and records.BEHAVIOUR_CODES "
                         f"{sorted(BEHAVIOUR_CODES)} disagree")


@dataclass
class TeacherTables:
    """Per-teacher arrays the kernel reads (K teachers, S states)."""

    zone: np.ndarray            # (K, S) bool: cell inside one of the teacher's erroneous zones
    wrong_action: np.ndarray    # (K, S) int8: the fixed wrong instruction per state
    p_instruction: np.ndarray   # (K,) float64
    p_feedback: np.ndarray      # (K,) float64
    phase_starts: list          # per teacher: list of start episodes
    phase_codes: list           # per teacher: list of behaviour codes
    geometries: list            # per teacher: list of resolved zone geometries
    names: list
    errors: list[ErrorTables]   # per teacher: its error model as tables

    @property
    def n_teachers(self) -> int:
        return self.zone.shape[0]

    def phase_index(self, k: int, episode: int) -> int:
        starts = self.phase_starts[k]
        return int(np.searchsorted(starts, episode, side="right") - 1)

    def behaviours(self, episode: int) -> np.ndarray:
        """Behaviour code of every teacher at ``episode`` (the schedule in force)."""
        return np.array([self.phase_codes[k][self.phase_index(k, episode)]
                         for k in range(self.n_teachers)], dtype=np.int8)

    @property
    def changes_over_episodes(self) -> bool:
        """Some error model's tables move with the episode (drift): refresh them per episode."""
        return any(e.changes_over_episodes for e in self.errors)

    def error_arrays(self, episode: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_wrong_instruction, p_wrong_feedback, correctness), each (K, S), at ``episode``: the
        kernel's per-signal probabilities that the error model takes charge, and the probability that
        an instruction is optimal while the teacher is erroneous (the oracle's trust)."""
        n_s = self.zone.shape[1]
        out = [np.zeros((self.n_teachers, n_s)) for _ in range(3)]
        for k, tables in enumerate(self.errors):
            for arr, values in zip(out, tables.at_episode(episode)):
                arr[k] = values
        return out[0], out[1], out[2]

    def correctness_segments(self, k: int, horizon: int) -> list[tuple[int, np.ndarray]]:
        """Teacher k's true correctness over the run, schedule included: [(first episode, (S,))]."""
        erroneous = [c == BEHAVIOUR_CODES["erroneous"] for c in self.phase_codes[k]]
        return correctness_segments(self.errors[k], self.phase_starts[k], erroneous, horizon)


def fixed_wrong_actions(env: TabularEnv, rng: np.random.Generator) -> np.ndarray:
    """One wrong action per state, drawn uniformly from its non-optimal actions.

    Non-optimal includes bumping into a wall: the paper calls any action "different from the
    optimal policy" erroneous. (Only lures that move, e.g. always "go back" in a corridor, trap a
    Table-I agent for the 100*size^2 step cut in most episodes; we measured it, see docs/readings.md.)
    A state where every action is optimal gets -1: the teacher gives no instruction there.
    """
    wrong_actions = ~env.opt
    n_wrong = wrong_actions.sum(axis=1)
    speaks = np.flatnonzero(n_wrong)
    # one draw per state that has a wrong action, in state order: an array of bounds gives the same
    # numbers and leaves the generator where one call per state would (a loop took 15 ms on 60x60)
    pick = rng.integers(n_wrong[speaks])
    rank = np.cumsum(wrong_actions[speaks], axis=1)    # each wrong action's 1-based rank in its state
    wrong = np.full(env.n_states, -1, dtype=np.int8)
    wrong[speaks] = np.argmax(wrong_actions[speaks] & (rank == (pick + 1)[:, None]), axis=1)
    return wrong


def build_teachers(teachers: list[TeacherConfig], env: TabularEnv, seed: int) -> TeacherTables:
    """Resolve teacher configs against an environment into kernel tables; zone errors name the teacher."""
    k_count = len(teachers)
    zone = np.zeros((k_count, env.n_states), dtype=bool)
    wrong = np.zeros((k_count, env.n_states), dtype=np.int8)
    geometries, starts, codes, errors = [], [], [], []
    for k, teacher in enumerate(teachers):
        geo_k = []
        for z, zc in enumerate(teacher.zones):
            mask, geo = zone_mask(zc, env, where=f"teachers.{k}.zones.{z}")
            zone[k] |= mask.ravel()
            geo_k.append(geo)
        geometries.append(geo_k)
        rng = np.random.default_rng([seed, 7919, k])
        wrong[k] = fixed_wrong_actions(env, rng)
        errors.append(error_tables(teacher.error, env, zone[k], wrong[k]))
        wrong[k] = errors[-1].wrong_action   # the erroneous instruction of the fixed modes
        starts.append([p.start_episode for p in teacher.schedule])
        codes.append([BEHAVIOUR_CODES[p.behaviour] for p in teacher.schedule])
    return TeacherTables(
        zone=zone, wrong_action=wrong,
        p_instruction=np.array([t.p_instruction for t in teachers], dtype=np.float64),
        p_feedback=np.array([t.p_feedback for t in teachers], dtype=np.float64),
        phase_starts=starts, phase_codes=codes, geometries=geometries,
        names=[t.name for t in teachers], errors=errors)
