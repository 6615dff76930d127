"""The contract every room shares: the step record (every column once), action names and moves,
behaviour codes, counter names, reading variants and their labels, the teacher palette, the group
colours (``group_color``) and the trust scale, the one-byte trust codes.

Light on purpose: numpy and ``tirl_core.spec.config`` only, never numba, so ``tirl_logging``,
``tirl_report`` and the dashboard import it without loading the engine (a test checks it).
``tirl_logging.schema`` builds the Parquet schema from the column lists; nothing else restates them.
Per-teacher columns exist once per teacher, suffixed ``_t{k}`` (``instruction_t0``...).
"""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np

from .config import BEHAVIOURS, ReadingConfig, to_dict
from .error_config import ErrorConfig

# ----------------------------------------------------------------------------- actions

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
N_ACTIONS = 4
ACTION_NAMES = ("up", "right", "down", "left")
ACTION_ARROWS = ("↑", "→", "↓", "←")
ARROW_OF = dict(zip(ACTION_NAMES, ACTION_ARROWS))  # a gym env's action named like a move is drawn as its arrow
# (d_row, d_col) of each action; row 0 is the top of the maze
ACTION_DELTAS = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)], dtype=np.int64)
ACTOR = -1  # chooser code of the actor; teachers are 0..K-1

# ----------------------------------------------------------------------------- teachers

# A behaviour's code is what the kernel sees (its index in config.BEHAVIOURS); its name is what
# config, manifests and tables hold. What each does: teachers.BEHAVIOURS and teacher_signals.teacher_behaviour.
BEHAVIOUR_CODES = {name: code for code, name in enumerate(BEHAVIOURS)}
BEHAVIOUR_NAMES = {v: k for k, v in BEHAVIOUR_CODES.items()}



def error_params(model: str) -> list[str]:
    """The ErrorConfig parameters of ``model``, in field order (scope and channels excluded)."""
    return [f.name for f in dataclasses.fields(ErrorConfig)
            if f.metadata.get("models") and model in f.metadata["models"] and f.name != "scope"]


def error_label(error) -> str:
    """A teacher's error model as one label: 'zone', 'mistake(eps=0.2)', 'boltzmann(beta=1)@zones',
    'zone/feedback'. ``error``: an ErrorConfig or its dict (a manifest's config), None = the default."""
    data = to_dict(ErrorConfig()) if error is None else (to_dict(error) if dataclasses.is_dataclass(error) else
                                                          {**to_dict(ErrorConfig()), **error})
    model = data["model"]
    params = ", ".join(f"{p}={ACTION_NAMES[int(data[p])] if p == 'action' else format(data[p], 'g')}"
                       for p in error_params(model))
    label = f"{model}({params})" if params else model
    scope_models = next(f.metadata["models"] for f in dataclasses.fields(ErrorConfig) if f.name == "scope")
    if model in scope_models and data["scope"] != "everywhere":
        label += f"@{data['scope']}"
    if data["channels"] != "both":
        label += f"/{data['channels']}"
    return label


# Per-teacher counters of an episode, in the order of the kernel's counters array.
COUNTER_NAMES = ("instructions", "followed", "ignored", "feedback_pos", "feedback_neg", "trust_updates")

# Teacher k is drawn in TEACHER_PALETTE[k % 8] everywhere: Rerun recording, dashboard, report figures.
TEACHER_PALETTE = ("#ff7f0e", "#17becf", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22")
ACTOR_COLOR = "#969696"
START_COLOR, GOAL_COLOR = "#1f77b4", "#000000"    # the trust player's start and goal marks
# Trust is drawn on one scale everywhere (dashboard charts and trust player, report figures, the Rerun
# recording): d3's RdYlGn in 11 stops (Vega's "redyellowgreen"), trust 0 red, 1 green. A cell the
# agent has not visited has no trust worth reading (it keeps the initial value): UNVISITED_COLOR,
# hatched with UNVISITED_HATCH where the drawing allows it.
TRUST_SCALE = ("#a50026", "#d73027", "#f46d43", "#fdae61", "#fee08b", "#ffffbf",
               "#d9ef8b", "#a6d96a", "#66bd63", "#1a9850", "#006837")
UNVISITED_COLOR = "#cfcfcf"
UNVISITED_HATCH = "#ffffff"

# A trust map as one byte per cell, wherever one is sent or published (the trust player's frames, a run's
# progress.json, the Teach view's canvas): codes 0..TRUST_CODE_MAX are trust 0..1 in equal steps,
# NO_TRUST_CODE a cell without a value (NaN: no map yet; in the Teach view a cell never visited). The
# pages' JavaScript is given both values with the payload, never a literal.
TRUST_CODE_MAX = 254
NO_TRUST_CODE = 255


def trust_codes(values) -> np.ndarray:
    """Trust values in [0, 1] -> uint8 codes 0..TRUST_CODE_MAX (clipped); a value that is not finite -> NO_TRUST_CODE."""
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    codes = np.clip(np.rint(np.where(finite, v, 0.0) * TRUST_CODE_MAX), 0, TRUST_CODE_MAX).astype(np.uint8)
    codes[~finite] = NO_TRUST_CODE
    return codes


def trust_of_codes(codes) -> np.ndarray:
    """uint8 codes -> float32 trust, NaN where NO_TRUST_CODE (trust_codes' inverse, to 1/TRUST_CODE_MAX)."""
    c = np.asarray(codes, dtype=np.uint8)
    return np.where(c == NO_TRUST_CODE, np.nan, c / TRUST_CODE_MAX).astype(np.float32)


# A group's colour is a function of its key, never of its rank among the groups drawn: sparsity 0.6
# is one colour in Compare, in the report's figures and in a run's recording. A sparsity (a key
# that reads as a number in [0, 1] on the 0.1 grid) takes its colour from SPARSITY_COLORS; any
# other key (a person's measured sparsity, "exp3 · 0.6 · paper") the colour of GROUP_PALETTE its
# text hashes to (two keys of one chart may meet: the chart tells them apart by dashes).
GROUP_PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                 "#7f7f7f", "#bcbd22", "#000075", "#f032e6", "#469990", "#9a6324", "#800000", "#4363d8",
                 "#808000", "#3cb44b", "#000000", "#f58231")
SPARSITY_COLORS = {0.0: "#7f7f7f", 0.1: "#17becf", 0.2: "#1f77b4", 0.3: "#bcbd22", 0.4: "#2ca02c",
                   0.5: "#8c564b", 0.6: "#d62728", 0.7: "#e377c2", 0.8: "#9467bd", 0.9: "#000075", 1.0: "#ff7f0e"}


def group_color(key) -> str:
    """The colour of the group ``key`` (a sparsity, or a group's label without its run count)."""
    text = key if isinstance(key, str) else f"{key:g}" if isinstance(key, float) else str(key)
    try:
        level = round(float(text), 6)
    except ValueError:
        level = None
    if level in SPARSITY_COLORS:
        return SPARSITY_COLORS[level]
    return GROUP_PALETTE[zlib.crc32(text.strip().encode()) % len(GROUP_PALETTE)]


def teacher_color(k: int) -> str:
    return TEACHER_PALETTE[k % len(TEACHER_PALETTE)]


def rgb(color: str) -> tuple[int, int, int]:
    """'#rrggbb' -> (r, g, b) for writers that take integer colours (Rerun)."""
    return int(color[1:3], 16), int(color[3:5], 16), int(color[5:7], 16)


# ----------------------------------------------------------------------------- the step record

# (name, numpy dtype, meaning)
STEP_COLUMNS: list[tuple[str, type, str]] = [
    ("episode", np.int32, "episode index, 0-based"),
    ("step", np.int32, "step within the episode, 0-based"),
    ("global_step", np.int64, "step index over the whole run, 0-based"),
    ("state", np.int32, "state s where the action was chosen (on a grid, the maze's or a gym env's: s = row * cols + col)"),
    ("action", np.int8, "action played (the maze: 0 up, 1 right, 2 down, 3 left; a gym env: its own, maze.json env.action_names)"),
    ("reward", np.float32, "environment reward of the step"),
    ("next_state", np.int32, "state s' reached"),
    ("terminal", np.bool_, "the step ended the episode: s' is the goal, or another terminal state of a gym env (a FrozenLake hole)"),
    ("chooser", np.int8, "who chose the action: -1 the actor, k teacher k"),
    ("td_agent", np.float32, "critic TD error r + gamma V(s') - V(s) of this transition before the step's updates"),
]

TEACHER_COLUMNS: list[tuple[str, type, str]] = [
    ("instruction", np.int8, "instruction given at s (action), -1 when none"),
    ("feedback", np.int8, "evaluative feedback on (s, a): +1, -1, or 0 when none"),
    ("trust", np.float32, "trust in the teacher at s used for the decision (model, oracle or 1 when trust is off)"),
    ("in_zone", np.bool_, "s lies inside one of the teacher's erroneous zones (geometry, whatever the phase)"),
    ("td_teacher", np.float32, "SAFSA TD error f_prev + g_t H(s,a) - H(s_prev,a_prev) before the updates; NaN when no H update applies"),
    ("trust_updates", np.uint8, "replayed samples of this step whose trust gate fired (trust rewritten)"),
]

# What a silent teacher (it never speaks: sparsity 0, or only silent phases) records at every step
# under a reading where only feedback moves H and trust (no_feedback "skip", trust "model" or "off"):
# nothing said, trust at its start value 1, no H update, no trust rewrite; in_zone (not listed) is
# its zones' geometry at s, followed is False. A run whose teachers are all silent is the run without
# them plus these columns (engine.shared_runs; readers of a shared run add them: docs/schema.md).
SILENT_TEACHER_VALUES: dict[str, float] = {"instruction": -1, "feedback": 0, "trust": 1.0, "td_teacher": float("nan"),
                                           "trust_updates": 0}

# Derived per chunk by the runner (vectorised), not by the kernel.
DERIVED_TEACHER_COLUMNS: list[tuple[str, type, str]] = [
    ("followed", np.bool_, "the instruction was given and played (chooser == k)"),
]


def teacher_column(name: str, k: int) -> str:
    return f"{name}_t{k}"


def step_column_names(n_teachers: int) -> list[str]:
    names = [c[0] for c in STEP_COLUMNS]
    for k in range(n_teachers):
        names += [teacher_column(c[0], k) for c in TEACHER_COLUMNS + DERIVED_TEACHER_COLUMNS]
    return names


def step_column_dtypes(n_teachers: int) -> dict[str, np.dtype]:
    out = {c[0]: np.dtype(c[1]) for c in STEP_COLUMNS}
    for k in range(n_teachers):
        for c in TEACHER_COLUMNS + DERIVED_TEACHER_COLUMNS:
            out[teacher_column(c[0], k)] = np.dtype(c[1])
    return out


# ----------------------------------------------------------------------------- reading variants

# One change from the default reading at a time, plus the fully literal reading and the baselines.
# The keys are the labels runs carry in the report and the dashboard (``variant_of``); the values
# are the --set assignments that make them (tirl_core/experiments/reproduce.py runs each as a block).
VARIANTS: dict[str, list[str]] = {
    "literal": ["reading.td_gate=abs", "reading.no_feedback=zero", "reading.trust_state=s",
                "reading.wrong_instruction=random"],
    "td_gate=abs": ["reading.td_gate=abs"],
    "td_gate=none": ["reading.td_gate=none"],
    "no_feedback=zero": ["reading.no_feedback=zero"],
    "trust_state=s_prev": ["reading.trust_state=s_prev"],
    "wrong_instruction=random": ["reading.wrong_instruction=random"],
    "replay_sampling=without": ["reading.replay_sampling=without_replacement"],
    "replay_apply=batch": ["reading.replay_apply=batch"],
    "trust=off": ["reading.trust=off"],
    "trust=oracle": ["reading.trust=oracle"],
}
PAPER, NO_TEACHER, CUSTOM = "paper", "no-teacher", "custom"
# Exp 3 with its zone elsewhere along the optimal path (E3.avoids): a grid block of tirl reproduce,
# stored under its own experiment name so the paper's claims, which read "exp3", never pool it.
PLACEMENT_EXPERIMENT = "exp3-placement"
PLACEMENT_FRACTIONS = (0.2, 0.35, 0.65, 0.8)
PLACEMENT_SPARSITY = 0.6
BASELINE_VARIANTS = ("trust=off", "trust=oracle")


def variant_order() -> list[str]:
    """paper, the readings, then the baselines: the order of every table and figure."""
    readings = [v for v in VARIANTS if v not in BASELINE_VARIANTS]
    return [PAPER, *readings, *[v for v in BASELINE_VARIANTS if v in VARIANTS]]


def variant_of(reading: dict, n_teachers: int) -> str:
    """The reproduction label of a run from its resolved ``reading`` table: paper default, a VARIANTS
    key, 'no-teacher', or 'custom' for any other combination."""
    if n_teachers == 0:
        return NO_TEACHER
    default = to_dict(ReadingConfig())
    changed = {k: v for k, v in reading.items() if default.get(k) != v}
    if not changed:
        return PAPER
    for name, sets in VARIANTS.items():
        wanted = dict(s.removeprefix("reading.").split("=", 1) for s in sets)
        expected = {k: v for k, v in {**default, **wanted}.items() if default.get(k) != v}
        if changed == expected:
            return name
    return CUSTOM
