"""The step record the kernel writes: every column once (name, dtype, meaning).

``tirl_logging.schema`` builds the Parquet schema from this list; nothing else restates it.
Per-teacher columns exist once per teacher, suffixed ``_t{k}`` (``instruction_t0``...).
"""

from __future__ import annotations

import numpy as np

# (name, numpy dtype, meaning)
STEP_COLUMNS: list[tuple[str, type, str]] = [
    ("episode", np.int32, "episode index, 0-based"),
    ("step", np.int32, "step within the episode, 0-based"),
    ("global_step", np.int64, "step index over the whole run, 0-based"),
    ("state", np.int32, "state s = row * size + col where the action was chosen"),
    ("action", np.int8, "action played: 0 up, 1 right, 2 down, 3 left"),
    ("reward", np.float32, "environment reward of the step"),
    ("next_state", np.int32, "state s' reached"),
    ("terminal", np.bool_, "s' is the goal"),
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
