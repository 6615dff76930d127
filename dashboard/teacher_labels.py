"""What a teacher is, in words, in every view: read from what the run stored, never guessed.

The words come from the teacher's **true correctness** c(s), P(an instruction at s is optimal), which
the engine computes from the error model and maze.json keeps per schedule phase
(``teachers[k].correctness``); from the manifest's ``teachers.{k}.kind`` (a person); and from the
schedule and the sparsities (a silent teacher). Not from the zone cells: a ``mistake`` teacher on a
zoned preset is wrong everywhere, an ``erroneous`` schedule with an empty zone (Exp 1) is right.

- a person: "a person (correctness unknown)": the engine never knows whether a person is right;
- a silent phase, or a teacher that gives neither instructions nor feedback: "silent";
- else the expected share of the free states where an instruction is wrong, the mean of 1 - c(s)
  over them ("mistake(eps=0.3): wrong in 30 % of states", inside / outside the zone when the teacher
  has one), or "correct everywhere". A feedback-only error model leaves c(s) = 1: said so.
"""

from __future__ import annotations

import numpy as np

from tirl_core.spec.config import HUMAN

PERSON = "a person (correctness unknown)"
SILENT = "silent (no instructions, no feedback)"
CORRECT = "correct everywhere"
NOT_STORED = "its correctness is not stored (a run written before the error models)"


def is_person(run_row: dict, teacher: int) -> bool:
    """Teacher ``teacher`` of the run is a person (the manifest's flattened config, ``Store.runs()``)."""
    return run_row.get(f"teachers.{teacher}.kind") == HUMAN


def percent(share: float) -> str:
    """A share as whole percent; a share that is not 0 (or 1) never reads as 0 % (or 100 %)."""
    p = 100.0 * float(share)
    if 0.0 < p < 0.5:
        return "<1 %"
    if 99.5 <= p < 100.0:
        return ">99 %"
    return f"{p:.0f} %"


def _span(values: list[float]) -> str:
    """One share, or how it moves over a phase (a drifting teacher): '10 %' or '10 % → 40 %'."""
    first, last = percent(values[0]), percent(values[-1])
    return first if first == last else f"{first} → {last}"


def wrong_shares(correct: np.ndarray, free: np.ndarray, zone: np.ndarray) -> tuple[float, float | None, float | None]:
    """(over the free states, inside the zone, outside it) mean of 1 - c(s); None where no such state."""
    wrong = 1.0 - np.asarray(correct, dtype=np.float64)

    def mean(mask: np.ndarray) -> float | None:
        return float(wrong[mask].mean()) if mask.any() else None

    return mean(free), mean(free & zone), mean(free & ~zone)


def _feedback_only(error: dict | None, has_zone: bool) -> bool:
    """The error model corrupts the feedback somewhere and leaves every instruction right (c(s) = 1,
    so the correctness cannot show it): a delayed teacher, or ``channels = feedback``. A model
    confined to the zones (zone, or scope = zones) with no zone cell corrupts nothing."""
    error = error or {}
    config = error.get("config") or {}
    model = error.get("model")
    if not (model == "delayed" or config.get("channels") == "feedback"):
        return False
    confined = model == "zone" or (model != "regional" and config.get("scope") == "zones")
    return has_zone or not confined


def _erroneous_label(entry: dict, shares: list[tuple], zoned: bool) -> str:
    model = (entry.get("error") or {}).get("label") or "zone"
    overall = [s[0] for s in shares]
    text = f"{model}: wrong in {_span(overall)} of states"
    if zoned:
        text += f" ({_span([s[1] for s in shares])} inside its zone, {_span([s[2] for s in shares])} outside)"
    return text


def phases(maze_doc: dict, teacher: int, run_row: dict) -> list[tuple[int, str, bool]]:
    """(start episode, label, wrong somewhere) per schedule phase of ``teacher``: ``maze_doc`` the run's
    checked maze.json (``Store.maze``), ``run_row`` its row of ``Store.runs()``."""
    teachers = maze_doc.get("teachers", [])
    if teacher >= len(teachers):
        return []
    entry = teachers[teacher]
    schedule = entry.get("schedule") or [{"start_episode": 0, "behaviour": "expert"}]
    starts = [int(p.get("start_episode", 0)) for p in schedule]
    if is_person(run_row, teacher):
        return [(s, PERSON, False) for s in starts]
    walls = np.asarray(maze_doc["walls"], dtype=bool)
    free = ~walls
    zone = np.asarray(entry.get("zone_mask"), dtype=bool).reshape(walls.shape) if entry.get(
        "zone_mask") is not None else np.zeros(walls.shape, dtype=bool)
    zoned = bool((free & zone).any() and (free & ~zone).any())
    mute = not (entry.get("p_instruction") or entry.get("p_feedback"))
    segments = entry.get("correctness")
    out = []
    for i, (start, phase) in enumerate(zip(starts, schedule)):
        behaviour = str(phase.get("behaviour", ""))
        if behaviour == "silent" or mute:
            out.append((start, SILENT, False))
            continue
        if segments is None:
            out.append((start, f"{behaviour}: {NOT_STORED}", False))
            continue
        end = starts[i + 1] if i + 1 < len(starts) else None
        in_force = [values for s, values in segments if s > start and (end is None or s < end)]
        at_start = [values for s, values in segments if s <= start][-1:] or [segments[0][1]]
        shares = [wrong_shares(np.asarray(v).reshape(walls.shape), free, zone) for v in at_start + in_force]
        if any(s[0] for s in shares):
            out.append((start, _erroneous_label(entry, shares, zoned), True))
        elif behaviour == "erroneous" and _feedback_only(entry.get("error"), bool((free & zone).any())):
            label = (entry.get("error") or {}).get("label")
            out.append((start, f"{label}: every instruction right, its feedback corrupted", True))
        else:
            out.append((start, CORRECT, False))
    return out


def label_at(phase_list: list[tuple[int, str, bool]], episode: int) -> str | None:
    """The label of the phase in force at ``episode`` (None before the first)."""
    shown = [label for start, label, _ in phase_list if start <= episode]
    return shown[-1] if shown else None
