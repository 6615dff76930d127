"""A person as a teacher: the record of their signals and what the agent made of each (no engine
import: the dashboard, the store and the report read it).

A teaching session is a ``Session`` whose teacher 0 is of kind ``human`` (``config.HUMAN``: the
engine never draws a signal for it) driven by the signals a person gave, plus, optionally, the
preset's simulated teachers (MTIS). Everything the session did follows from (config, seed, the
signal log, the number of steps played): the log is the source of truth, and the stored run is the
log replayed through the Session (``tirl_core.engine.teach_session``), so a stopped session resumes by replaying
it and carrying on.

The signal log has one row per event (``SIGNAL_COLUMNS``; stored as ``human_signals.parquet``):
- ``instruction``: an arrow key / arrow click. It applies to the **next action the agent chooses
  after the engine receives it** (``step``, a global step); when several arrive before that step,
  the last one applies and the earlier ones are kept with ``applied = False``.
- ``feedback``: ``+``/``-`` (or a thumb). It judges **the last action the engine has played when it
  receives it** (``step``); ``shown_step`` is the step the page showed at the key press, so
  ``step - shown_step`` is the lag the batching added (0 when paused or stepping one at a time).
  A second feedback on the same step replaces the first (both kept, the earlier not applied).
- ``stop``: the person stopped (the episode in progress is cut, as ``Session.close`` does);
  a resumed session carries on from a new episode.
"""

from __future__ import annotations

import math

from dataclasses import dataclass

import numpy as np

from .follow_rule import trusted

INSTRUCTION, FEEDBACK, STOP = "instruction", "feedback", "stop"
SIGNAL_KINDS = (INSTRUCTION, FEEDBACK, STOP)
SIGNAL_SOURCES = ("key", "click", "replay")
HUMAN_TEACHER = 0                   # the person is teacher 0: key.sparsity is theirs (measured)
KIND_COLUMN = f"teachers.{HUMAN_TEACHER}.kind"   # the flattened config column that tells a person's runs apart
SIGNALS_FILE = "human_signals.parquet"

# name, numpy dtype, doc: the columns of human_signals.parquet (after the run's key columns)
SIGNAL_COLUMNS: list[tuple[str, type, str]] = [
    ("seq", np.int32, "order of the event in the session, 0-based"),
    ("kind", str, "instruction | feedback | stop"),
    ("value", np.int8, "instruction: the action (0 up, 1 right, 2 down, 3 left); feedback: +1 or -1; stop: 0"),
    ("step", np.int64, "global step the event applied to (instruction: the step played with it; feedback: the "
                       "step judged; stop: the last step played); -1 for an instruction never played"),
    ("episode", np.int32, "episode of ``step`` (-1 when none)"),
    ("episode_step", np.int32, "step within the episode of ``step`` (-1 when none)"),
    ("shown_step", np.int64, "global step the page showed when the key was pressed (-1 before the first step)"),
    ("applied", np.bool_, "the event reached learning (False: replaced by a later one before the engine used it)"),
    ("source", str, "key | click (how the person gave it)"),
    ("sitting", np.int16, "0 for the first sitting, +1 after each resume"),
    ("pressed_at", np.int64, "wall clock of the key press in the browser, ms since 1970 (UTC)"),
    ("received_at", np.int64, "wall clock when the engine received it, ms since 1970 (UTC)"),
]
SIGNAL_NAMES = [c[0] for c in SIGNAL_COLUMNS]


@dataclass
class Signal:
    """One event of the log (see SIGNAL_COLUMNS)."""

    seq: int
    kind: str
    value: int
    step: int = -1
    episode: int = -1
    episode_step: int = -1
    shown_step: int = -1
    applied: bool = False
    source: str = "key"
    sitting: int = 0
    pressed_at: int = 0
    received_at: int = 0

    def row(self) -> dict:
        return {name: getattr(self, name) for name in SIGNAL_NAMES}


# The ranges of a signal's fields, what a journal or a stored table is checked against on load (a
# journal is anyone's file: ``"t": 1e300`` once made Stop fail with OverflowError and lost every
# signal; ``steps = 1e10`` blocked a replay for minutes).
# The steps of one session: a resume replays them all through the Session (~8,600 steps/s measured
# on the 2-core CI machine: 250,000 steps is a ~30 s resume, well inside the page's 120 s reply wait).
MAX_TEACH_STEPS = 250_000
MAX_SIGNALS = 10_000_000           # a person at 20 key presses a second for 5 days
MAX_SITTINGS = 32_767              # the sitting column is int16
WALL_CLOCK_MS = (0, 2**53)         # ms since 1970: a browser's Date.now(), exact in a float64


def _int_in(value, lo: int, hi: int) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and lo <= value <= hi


def wall_clock_ms(value, default: int) -> int:
    """A browser's time stamp as ms since 1970, ``default`` when it is no finite time in range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return default
    if isinstance(value, float) and not math.isfinite(value):     # an int of any size compares exactly
        return default
    return int(value) if WALL_CLOCK_MS[0] <= value <= WALL_CLOCK_MS[1] else default


def signal_problem(row, steps: int, n_actions: int = 127) -> str | None:
    """Why ``row`` (a dict of SIGNAL_COLUMNS) is no signal of a session of ``steps`` steps, or None."""
    if not isinstance(row, dict):
        return "not an object"
    missing = [n for n in SIGNAL_NAMES if n not in row]
    if missing:
        return f"no {missing[0]}"
    kind, value = row["kind"], row["value"]
    if kind not in SIGNAL_KINDS:
        return "an unknown kind"
    if row["source"] not in SIGNAL_SOURCES:
        return "an unknown source"
    if not (kind == INSTRUCTION and _int_in(value, 0, n_actions - 1) or kind == FEEDBACK and _int_in(value, -1, 1)
            and value != 0 or kind == STOP and _int_in(value, 0, 0)):
        return f"a {kind} value out of range"
    for name in ("step", "episode", "episode_step", "shown_step"):
        if not _int_in(row[name], -1, max(steps, 0)):
            return f"{name} outside [-1, {steps}]"
    if not _int_in(row["seq"], 0, MAX_SIGNALS) or not _int_in(row["sitting"], 0, MAX_SITTINGS):
        return "seq or sitting out of range"
    if not isinstance(row["applied"], (bool, np.bool_)):
        return "applied is not true or false"
    for name in ("pressed_at", "received_at"):
        if not _int_in(row[name], *WALL_CLOCK_MS):
            return f"{name} is no time in ms since 1970"
    return None


def valid_rows(rows: list, steps: int, n_actions: int = 127) -> tuple[list[dict], str | None]:
    """The rows that are signals of a session of ``steps`` steps (renumbered 0.. in seq order) and
    one line saying what was dropped (None when nothing was): a session keeps what is valid."""
    kept, dropped = [], {}
    for row in rows:
        problem = signal_problem(row, steps, n_actions)
        if problem is None:
            kept.append(dict(row))
        else:
            dropped[problem] = dropped.get(problem, 0) + 1
    kept.sort(key=lambda r: r["seq"])
    for i, row in enumerate(kept):
        row["seq"] = i
    if not dropped:
        return kept, None
    return kept, (f"dropped {sum(dropped.values())} of {len(rows)} signals: "
                  + "; ".join(f"{n} with {why}" for why, n in list(dropped.items())[:4]))


def signals_from_rows(rows: list[dict]) -> list[Signal]:
    """Signals from table rows (a stored human_signals table), in ``seq`` order."""
    out = [Signal(**{name: r[name] for name in SIGNAL_NAMES}) for r in rows]
    for s in out:
        s.value, s.step, s.applied = int(s.value), int(s.step), bool(s.applied)
    return sorted(out, key=lambda s: s.seq)


@dataclass
class ReplayPlan:
    """What a replay feeds the Session at each global step."""

    instruction: dict      # global step -> action (the applied instruction)
    feedback: dict         # global step -> [values in order] (the last one stands)
    stops: set             # global steps after which the person stopped (the episode is cut there)


def replay_plan(signals: list[Signal]) -> ReplayPlan:
    instruction, feedback, stops = {}, {}, set()
    for s in sorted(signals, key=lambda s: s.seq):
        if s.kind == INSTRUCTION and s.applied:
            instruction[s.step] = s.value
        elif s.kind == FEEDBACK and s.applied:
            feedback.setdefault(s.step, []).append(s.value)
        elif s.kind == STOP and s.step >= 0:
            stops.add(s.step)
    return ReplayPlan(instruction, feedback, stops)


def measured_sparsity(signals: list[Signal], steps: int) -> dict:
    """The person's signal rates over ``steps`` steps, on the simulated teachers' scale (the chance
    per step of an instruction / a feedback): what a simulated teacher needs to teach as often."""
    plan = replay_plan(signals)
    n = max(int(steps), 1)
    spoken = set(plan.instruction) | {g for g, vals in plan.feedback.items() if vals[-1] != 0}
    return {"instruction_sparsity": round(len(plan.instruction) / n, 6),
            "feedback_sparsity": round(sum(1 for v in plan.feedback.values() if v[-1] != 0) / n, 6),
            "sparsity": round(len(spoken) / n, 6)}


def used_signals(signals: list[Signal]) -> int:
    """The signals the run used (what its stored counters hold): the applied instructions, one per
    step at most, and the applied feedback; a press replaced before it was used, and a stop, are
    not signals."""
    plan = replay_plan(signals)
    return len(plan.instruction) + sum(len(values) for values in plan.feedback.values())


def sparsity_text(sparsity: float | None, person: bool = False) -> str:
    """A run's sparsity in words: "sparsity 0.6", a person's "measured sparsity 0.69" (measured from
    their signals, six digits stored: two say it), "no teacher"."""
    if sparsity is None:
        return "no teacher"
    return f"measured sparsity {sparsity:.2f}" if person else f"sparsity {sparsity:g}"


def explain(instruction: int, action: int, chooser: int, trust: float, *, k: int, trust_threshold: float,
            ifr: float, n_teachers: int, trust_mode: str = "model") -> str:
    """Why the agent followed or ignored teacher ``k``'s instruction at a step (one short line).

    The kernel's rule (Algorithms 5 and 6): an instruction is a candidate when its teacher is trusted
    at the state (``follow_rule.trusted``, on the trust the step used; every instruction is one with
    ``trust_mode`` off; with several teachers MTIS draws one candidate by trust), and a candidate is
    played when the ifr coin comes up (probability ifr); else the actor's policy picks the action."""
    if instruction < 0:
        return ""
    if chooser == k:
        return f"followed (trust {trust:.2f} >= Tthr {trust_threshold:g}, ifr coin)"
    if chooser >= 0:
        return f"ignored: MTIS picked teacher {chooser} (trust {trust:.2f})"
    if trust_mode != "off" and not trusted(trust, trust_threshold):
        why = f"ignored: trust {trust:.2f} < Tthr {trust_threshold:g}" if trust < trust_threshold else "ignored: zero trust"
    elif n_teachers > 1:
        why = f"ignored: trust {trust:.2f} >= Tthr, but the MTIS draw / ifr coin ({ifr:g}) gave the actor"
    else:
        why = f"ignored: trust {trust:.2f} >= Tthr, but the ifr coin ({ifr:g}) gave the actor"
    return why + (" (it played the same action)" if action == instruction else "")
