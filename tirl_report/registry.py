"""The metric registry: every named quantity of a run or an episode once, with its id (the column in
``run_metrics.csv``, the SQL view ``run_metrics`` and the dashboard's tables), a short label, a
one-sentence definition (the tooltip), its unit, the display format and the code that computes it.

Runs, Compare, Trust, Teachers, the report and the SQL views take the value, the label and the
tooltip from here. Two numbers that differ have different ids and labels: the trust in a zone is
three quantities, never one "trust in zone": along the trajectory at decision time ("trust in zone
(trajectory)"), the trust map over the zone cells ever visited ("trust map in zone (visited cells)")
and over every zone cell ("trust map in zone (all cells)"). Labels hold no comma (Runs' metric filter
splits conditions on commas). A quantity that is undefined for a
run says why (``text``: "fixed 240 episodes", "not converged"), a CI over one run says "n = 1, no
CI", a person's correctness is "unknown".

Per-teacher metrics have ``{k}`` in their id (``traj_own_t{k}``): ``metric("traj_own_t1")`` is the
entry for teacher 1.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import polars as pl

from tirl_logging.schema import EPISODES

from . import metrics as M
from . import stats
from .teachers_suite import leaderboard as board
from .teachers_suite import metrics as suite

RUN, EPISODE, TEACHER, METHOD = "run", "episode", "teacher", "method"   # what one value describes
NO_CI = "n = 1, no CI"
UNKNOWN = "unknown"
STOPPED_BY_YOU = "stopped by you"


@dataclass(frozen=True)
class Metric:
    """One named quantity. ``fmt``: printf format of a value ("%.3f"; Streamlit's NumberColumn takes
    the same); ``computed_by``: the function that computes the column; ``undefined``: (row of
    ``run_metrics``) -> why the run has no value, or None."""

    id: str
    label: str
    definition: str
    unit: str
    per: str
    computed_by: Callable
    fmt: str = "%.3f"
    undefined: Callable[[dict], str | None] | None = None

    @property
    def help(self) -> str:
        """The tooltip: the definition and the unit."""
        return f"{self.definition} Unit: {self.unit}."

    def for_teacher(self, k: int, n_teachers: int = 2) -> Metric:
        """The entry of teacher ``k`` (its label names the teacher when the run has several)."""
        if "{k}" not in self.id:
            return self
        label = self.label if n_teachers < 2 else f"teacher {k}: {self.label}"
        definition = self.definition.replace("teacher k", f"teacher {k}").replace("Teacher k", f"Teacher {k}")
        return replace(self, id=self.id.format(k=k), label=label, definition=definition.replace("{k}", str(k)))

    def text(self, value, row: dict | None = None) -> str:
        """The value as shown, or why there is none (``undefined``), or "–"."""
        reason = self.undefined(row or {}) if self.undefined is not None else None
        if reason is not None:
            return reason
        if value is None or (isinstance(value, float) and value != value):
            return "–"
        if isinstance(value, bool):
            return "yes" if value else "no"
        return f"{value:,.0f}" if self.fmt == "%d" else self.fmt % value

    @property
    def column_format(self) -> str:
        """The format of the metric's column in a Streamlit table (counts with thousands separators)."""
        return "localized" if self.fmt == "%d" else self.fmt


# Every field of a run's row that a metric's ``undefined`` reads (``texts`` hands them only these).
REASON_FIELDS = ("outcome", "n_episodes", "episodes", "person", "converged", "n_teachers", "swap_episode")


def _convergence_undefined(row: dict) -> str | None:
    """Episodes to convergence: a fixed-length run plays its episodes whatever it learns; a person
    stops when they like; a trapped or capped run never converged."""
    outcome = row.get("outcome")
    if outcome == M.FIXED_EPISODES:
        return f"fixed {row.get('n_episodes') or row.get('episodes')} episodes"
    if row.get("person") and outcome == M.STOPPED:
        return STOPPED_BY_YOU
    if row.get("converged") is False or outcome in ("trapped", "max_episodes", "diverged", M.STOPPED):
        return {"trapped": "trapped (not converged)"}.get(outcome, "not converged")
    return None


def _needs_teacher(row: dict) -> str | None:
    """A trust metric of a run without a teacher."""
    return None if row.get("n_teachers") else "no teacher"


def _needs_swap(row: dict) -> str | None:
    """A swap metric of a run whose teachers never change behaviour."""
    return None if row.get("swap_episode") is not None else "no swap"


_TRAJ = "On the last episode's trajectory, the trust in teacher k the agent had when it chose its action there " \
    "(the trust at each distinct cell's last visit), averaged over the cells"
_VISITED = "The trust map in teacher k at the end of the run (its last stored map), averaged over the free cells"

RUN_METRICS: tuple[Metric, ...] = (
    Metric("total_steps", "total steps", "Environment steps of the run (the sum of its episode lengths).", "steps",
           RUN, M.run_metrics, "%d"),
    Metric("n_episodes", "episodes", "Episodes the run played.", "episodes", RUN, M.episode_measures, "%d"),
    Metric("episodes_to_converge", "episodes to convergence", "Episodes a run played until its success streak "
           "ended training (undefined for a fixed-length run, a trapped one and one that did not converge).",
           "episodes", RUN, M.episodes_to_convergence, "%d", _convergence_undefined),
    Metric("final10", "final length", f"Mean steps of the run's last {M.FINAL_WINDOW} episodes.", "steps", RUN,
           M.episode_measures, "%.1f"),
    Metric("final_success", "success rate", f"Fraction of the run's last {M.FINAL_WINDOW} episodes that reached "
           "the goal within size² steps.", "fraction of episodes", RUN, M.episode_measures, "%.2f"),
    Metric("cut_episodes", "cut episodes", "Episodes cut at the step limit before the goal (the episode a "
           "person stopped is not one: stopped by you).", "episodes", RUN, M.episode_measures, "%d"),
    Metric("area100", "steps in episodes 0-99", f"Steps the run took in its first {M.AREA_EPISODES} episodes.",
           "steps", RUN, M.episode_measures, "%d"),
    Metric("early10", "early length", f"Mean steps of episodes {M.EARLY[0]}-{M.EARLY[1] - 1}.", "steps", RUN,
           M.episode_measures, "%.1f"),
    Metric("pre", "length before the swap", f"Mean steps of the {M.SWAP_WINDOW} episodes before the teacher's "
           "behaviour changes (Exp 2's swap).", "steps", RUN, M.episode_measures, "%.1f",
           _needs_swap),
    Metric("post", "length after the swap", f"Mean steps of the {M.SWAP_WINDOW} episodes from the swap on.", "steps",
           RUN, M.episode_measures, "%.1f", _needs_swap),
    Metric("drop", "swap drop", "log10 of the length after the swap over the length before it.", "log10 ratio",
           RUN, M.episode_measures, "%.3f", _needs_swap),
    Metric("traj_own_t{k}", "trust in zone (trajectory)", f"{_TRAJ} inside teacher k's zone (the paper's Figs 5-7).",
           "trust (0-1)", RUN, M.trajectory_summary, "%.3f", _needs_teacher),
    Metric("traj_out_t{k}", "trust out of zone (trajectory)", f"{_TRAJ} outside teacher k's zone.", "trust (0-1)",
           RUN, M.trajectory_summary, "%.3f", _needs_teacher),
    Metric("traj_other_t{k}", "trust in another zone (trajectory)", f"{_TRAJ} inside another teacher's zone, not "
           "k's (Exp 4).", "trust (0-1)", RUN, M.trajectory_summary),
    Metric("traj_free_t{k}", "trust outside every zone (trajectory)", f"{_TRAJ} outside every teacher's zone.",
           "trust (0-1)", RUN, M.trajectory_summary),
    Metric("traj_cells", "cells of the last trajectory", "Distinct cells the last episode visited.", "cells", RUN,
           M.trajectory_summary, "%d"),
    Metric("traj_zone_frac", "zone share of the last trajectory", "Fraction of the last episode's distinct cells "
           "inside teacher 0's zone.", "fraction of cells", RUN, M.trajectory_summary, "%.3f"),
    Metric("map_visited_in_t{k}", "trust map in zone (visited cells)", f"{_VISITED} inside teacher k's zone the agent "
           "visited at least once (the Trust view's sparkline at its end).", "trust (0-1)", RUN, M.visited_trust,
           "%.3f", _needs_teacher),
    Metric("map_visited_out_t{k}", "trust map out of zone (visited cells)", f"{_VISITED} outside teacher k's zone the "
           "agent visited at least once.", "trust (0-1)", RUN, M.visited_trust, "%.3f", _needs_teacher),
    Metric("map_in_t{k}", "trust map in zone (all cells)", "The trust map in teacher k at the end of the last "
           "episode, averaged over every free cell inside its zone, visited or not (episodes.trust_in_zone_t{k} of "
           "the last episode).", "trust (0-1)", RUN, M.episode_measures, "%.3f", _needs_teacher),
    Metric("map_out_t{k}", "trust map out of zone (all cells)", "The trust map in teacher k at the end of the last "
           "episode, averaged over every free cell outside its zone, visited or not (episodes.trust_out_zone_t{k} of "
           "the last episode).", "trust (0-1)", RUN, M.episode_measures, "%.3f", _needs_teacher),
    Metric("opt_zone_frac", "zone share of the optimal path", "Fraction of the optimal path's cells inside teacher "
           "0's zone.", "fraction of cells", RUN, M.run_metrics, "%.3f"),
    Metric("greedy_zone_frac", "zone share of the final path", "Fraction of the final actor's greedy path's cells "
           "inside teacher 0's zone (Exp 3).", "fraction of cells", RUN, M.greedy_path, "%.3f"),
    Metric("greedy_reaches_goal", "final path reaches the goal", "The final actor's greedy path reaches the goal "
           "(no loop, no wall).", "yes / no", RUN, M.greedy_path, "%s"),
    Metric("greedy_cells", "cells of the final path", "Cells of the final actor's greedy path.", "cells", RUN,
           M.greedy_path, "%d"),
    Metric("detour_cost", "detour cost", "Extra steps of the shortest route that avoids teacher 0's zone.", "steps",
           RUN, M.avoidance_facts, "%d"),
    Metric("v_zone", "V in zone", "The critic's V at the end over the zone's cells, averaged per distance to the "
           "goal.", "value", RUN, M.avoidance_facts, "%.3f"),
    Metric("v_same_distance", "V at the same distance", "The critic's V at the end over the cells outside the zone "
           "at the zone cells' distances to the goal.", "value", RUN, M.avoidance_facts, "%.3f"),
    Metric("early_zone_steps", "early steps in zone", f"Steps inside teacher 0's zone during the first "
           f"{M.EARLY_EPISODES} episodes.", "steps", RUN, M.early_zone_steps, "%d"),
    Metric("wall_time_s", "wall time", "Engine time of the run.", "seconds", RUN, M.run_metrics, "%.2f"),
)

# Per-episode quantities: the stored columns of episodes.parquet (their definitions are the schema's).
_SCHEMA = {c.name: c.meaning for c in EPISODES.columns}
_EPISODE_LABELS = {
    "length": ("steps to complete the episode", "steps", "%d"),
    "return": ("episode return", "reward", "%.3f"),
    "success": ("success rate", "fraction of episodes", "%.2f"),
    "reached_goal": ("reached the goal", "yes / no", "%s"),
    "wall_time_s": ("episode wall time", "seconds", "%.4f"),
    "trust_in_zone_t{k}": ("trust map in zone (all cells)", "trust (0-1)", "%.3f"),
    "trust_out_zone_t{k}": ("trust map out of zone (all cells)", "trust (0-1)", "%.3f"),
}
EPISODE_METRICS: tuple[Metric, ...] = tuple(
    Metric(cid, label, _SCHEMA[cid][0].upper() + _SCHEMA[cid][1:] + ".", unit, EPISODE, M.episode_table, fmt) for cid, (label, unit, fmt) in _EPISODE_LABELS.items())

# A teacher's trust against its true correctness (the Teachers view, the teachers suite).
TEACHER_METRICS: tuple[Metric, ...] = (
    Metric("auc", "AUC of 1 − T (visited)", "How well low trust marks the visited states where the teacher is wrong "
           "(0.5: chance; undefined where the teacher is right everywhere it was seen, or is a person).",
           "area under the ROC curve (0-1)", TEACHER, suite.soft_auc, "%.3f"),
    Metric("calibration_gap", "calibration gap", "Mean |T − c| over the bins of the reliability diagram (trust "
           "against the true correctness c(s) of the visited states).", "trust (0-1)", TEACHER,
           suite.calibration_gap, "%.3f"),
)

# The teachers suite's leaderboard of advice models (tirl_report.teachers_suite.leaderboard): one value per
# method (an advice model, or a baseline) over its runs of one error model's cells.
LEADERBOARD_METRICS: tuple[Metric, ...] = (
    Metric("steps_iqm", "steps to converge (IQM)", "Interquartile mean of the runs' total steps until training "
           "ended (a run stopped by a guard counts its steps as a lower bound) with its 95% bootstrap CI over runs.",
           "steps", METHOD, board.steps_iqm, "%.0f"),
    Metric("benefit_vs_none", "benefit vs no teacher", "IQM total steps over the IQM of the no-teacher runs "
           "(below 1: the teacher saves steps) with its 95% bootstrap CI.", "ratio", METHOD, board.benefit_vs_none,
           "%.2f"),
    Metric("regret_vs_oracle", "regret vs oracle trust", "IQM total steps minus that of TIRL with trust=oracle "
           "(T(s) = the teacher's true correctness) on the same cells and seeds (above 0: steps lost against "
           "knowing where the teacher is right) with its 95% bootstrap CI.", "steps", METHOD, board.regret_vs_oracle,
           "%.0f"),
    Metric("ratio_vs_tirl", "steps / TIRL", "IQM total steps over TIRL's (trust model) on the same cells and seeds "
           "with its 95% bootstrap CI; significant when the CI excludes 1.", "ratio", METHOD, board.ratio_vs_tirl,
           "%.2f"),
    Metric("auc_trajectory", "AUC of 1 − T (final trajectories)", "How well the method's per-state trust map "
           "(config.ADVICE_TRUST_MAP) marks the states of the last trajectory where the teacher is wrong, pooled "
           "over the method's runs (0.5: chance; undefined for a method without a per-state trust).",
           "area under the ROC curve (0-1)", METHOD, board.pooled_auc, "%.3f"),
    Metric("calibration_ece", "calibration error (ECE)", "Expected calibration error of the method's per-state "
           "trust: its runs' visited states at the end pooled and binned by the true correctness c(s), the sum over "
           "bins of (share of states) × |mean T − mean c| (0: trust says how often the teacher is right there), "
           "with its 95% bootstrap CI over runs; undefined for a method without a per-state trust.",
           "trust (0-1)", METHOD, board.pooled_calibration, "%.3f"),
)

METRICS: tuple[Metric, ...] = RUN_METRICS + EPISODE_METRICS + TEACHER_METRICS
_BY_ID = {m.id: m for m in RUN_METRICS + TEACHER_METRICS}
LEADERBOARD_BY_ID = {m.id: m for m in LEADERBOARD_METRICS}
_EPISODE_BY_ID = {m.id: m for m in EPISODE_METRICS}
_TEACHER_ID = re.compile(r"^(.*_t)(\d+)$")


def _lookup(table: dict, metric_id: str) -> Metric:
    if metric_id in table:
        return table[metric_id]
    m = _TEACHER_ID.match(metric_id)
    if m and m.group(1) + "{k}" in table:
        return table[m.group(1) + "{k}"].for_teacher(int(m.group(2)), 1)
    raise KeyError(f"no metric {metric_id!r} in the registry")


def metric(metric_id: str, n_teachers: int = 1) -> Metric:
    """The per-run (or teacher) metric ``metric_id`` ("final10", "traj_own_t1")."""
    found = _lookup(_BY_ID, metric_id)
    m = _TEACHER_ID.match(metric_id)
    return found if not m or n_teachers < 2 else _BY_ID[m.group(1) + "{k}"].for_teacher(int(m.group(2)), n_teachers)


def episode_metric(metric_id: str, n_teachers: int = 1) -> Metric:
    """The per-episode metric ``metric_id`` (a stored column of episodes.parquet: "length", "trust_in_zone_t0")."""
    found = _lookup(_EPISODE_BY_ID, metric_id)
    m = _TEACHER_ID.match(metric_id)
    return found if not m or n_teachers < 2 else _EPISODE_BY_ID[m.group(1) + "{k}"].for_teacher(
        int(m.group(2)), n_teachers)


def run_columns(n_teachers: int) -> list[Metric]:
    """Every per-run metric of runs with up to ``n_teachers`` teachers, per-teacher ones expanded."""
    out = []
    for m in RUN_METRICS:
        out += [m.for_teacher(k, n_teachers) for k in range(n_teachers)] if "{k}" in m.id else [m]
    return out


# ----------------------------------------------------------------------------- the per-run table

KEY_COLUMNS = ("run_id", "experiment", "variant", "sparsity", "seed", "n_teachers", "outcome", "converged", "person",
               "stopped_by_person")


def run_table(store, runs: pl.DataFrame | None = None, *, greedy: bool = True) -> pl.DataFrame:
    """One row per complete run: the key columns and every registry metric (``metrics.run_metrics``),
    then the other columns the claims use. What run_metrics.csv, the SQL view and the dashboard show."""
    return ordered(M.run_metrics(store, runs, greedy=greedy))


VERSION = "_version"   # a kept row's run version (``Store.versions``): the files it was computed from


def run_versions(store, runs: pl.DataFrame) -> pl.DataFrame:
    """run_id and ``VERSION`` of each of ``runs`` as the store lists it now."""
    return store.versions(runs["run_id"]).select("run_id", pl.col("version").alias(VERSION))


def still_true(kept: pl.DataFrame | None, versions: pl.DataFrame) -> pl.DataFrame:
    """The rows of ``kept`` (a ``kept_run_table``) whose run's files are unchanged (``versions``:
    ``run_versions``): what a new table reuses."""
    if kept is None or not kept.height:
        return pl.DataFrame(schema={"run_id": pl.String, VERSION: pl.String})
    return kept.join(versions, on=["run_id", VERSION], how="semi")


def kept_run_table(store, runs: pl.DataFrame, kept: pl.DataFrame | None = None, *, greedy: bool = True) -> pl.DataFrame:
    """``run_table(store, runs)`` with each row's ``VERSION``, reusing the rows of ``kept`` (an earlier
    result) whose run's files are unchanged: a store that grew computes its new and changed runs
    only. A run's row depends on its own files and its maze configuration alone, so reused rows are
    the rows ``run_table`` gives; the table has the teacher columns of its widest run, as there."""
    versions = run_versions(store, runs)
    reused = still_true(kept, versions)
    todo = runs.join(reused.select("run_id"), on="run_id", how="anti")
    parts = [reused] if reused.height else []
    if todo.height:
        parts.append(M.run_metrics(store, todo, greedy=greedy).join(versions, on="run_id", how="left"))
    if not parts:
        return pl.DataFrame(schema={"run_id": pl.String, VERSION: pl.String})
    table = pl.concat(parts, how="diagonal_relaxed")
    widest = int(runs["n_teachers"].max() or 0)
    gone = [c for c in table.columns if (m := _TEACHER_ID.match(c)) and int(m.group(2)) >= widest]
    return ordered(table.drop(gone).sort(*M.RUN_ORDER, nulls_last=True))


def ordered(table: pl.DataFrame) -> pl.DataFrame:
    """A ``metrics.run_metrics`` table with the key columns first, then the registry's metrics in
    the registry's order, then the rest."""
    if table.height == 0:
        return table
    n_k = int(table["n_teachers"].max() or 0)
    first = [c for c in KEY_COLUMNS if c in table.columns] + [m.id for m in run_columns(n_k) if m.id in table.columns]
    return table.select(first + [c for c in table.columns if c not in first])


def texts(table: pl.DataFrame, metric_ids: list[str], n_teachers: int = 1) -> pl.DataFrame:
    """``table`` with each of ``metric_ids`` replaced by its text (``Metric.text``: the value in the
    metric's format, or why it is undefined for that run)."""
    metric_ids = [mid for mid in metric_ids if mid in table.columns]
    rows = table.select(list(dict.fromkeys(c for c in (*metric_ids, *REASON_FIELDS) if c in table.columns))).to_dicts()
    cols = {mid: [metric(mid, n_teachers).text(row.get(mid), row) for row in rows] for mid in metric_ids}
    return table.with_columns(pl.Series(mid, vals, dtype=pl.String) for mid, vals in cols.items())


SQL_VIEW = "run_metrics"


def register_sql(con, store, table: pl.DataFrame | None = None) -> None:
    """The per-run table as the SQL view ``run_metrics`` of a DuckDB connection (``tirl query``, the
    dashboard's Query view): the same ids and values as run_metrics.csv."""
    table = run_table(store) if table is None else table
    table = table.select([c for c in table.columns if not table.schema[c].is_nested() and table.schema[c] != pl.Object])
    con.register(f"_{SQL_VIEW}_frame", table.to_arrow())
    con.execute(f"create or replace table {SQL_VIEW} as select * from _{SQL_VIEW}_frame")
    con.unregister(f"_{SQL_VIEW}_frame")


def mentions_sql_view(sql: str) -> bool:
    """The SQL names the ``run_metrics`` view (computing it reads every run: only when asked)."""
    return re.search(rf"\b{SQL_VIEW}\b", sql, flags=re.IGNORECASE) is not None


# ----------------------------------------------------------------------------- per group

GROUP_METRICS = ("total_steps", "episodes_to_converge", "final_success")


def group_summary(per_run: pl.DataFrame, group: str) -> pl.DataFrame:
    """Per value of ``group`` in ``per_run`` (a ``run_table`` or ``episode_measures`` frame with the
    group column, converged and outcome): runs, converged, and for each of ``GROUP_METRICS`` the mean
    over the runs that have a value with its 95% bootstrap CI (``{id}_lo`` / ``{id}_hi``, null for
    one run), and ``{id}_text``: "mean [lo, hi]", "fixed 240 episodes", "n = 1, no CI"."""
    rows = []
    for (g,), sub in sorted(per_run.partition_by(group, as_dict=True).items(), key=lambda kv: (kv[0][0] is None,
                                                                                               str(kv[0][0]))):
        row = {group: g, "runs": sub.height, "converged": int(sub["episodes_to_converge"].is_not_null().sum())}
        for mid in GROUP_METRICS:
            row.update(_group_value(metric(mid), sub))
        rows.append(row)
    schema = {group: per_run.schema[group]}
    return pl.DataFrame(rows, schema_overrides=schema) if rows else pl.DataFrame()


def _group_value(m: Metric, sub: pl.DataFrame) -> dict:
    values = sub[m.id].drop_nulls().cast(pl.Float64).to_numpy() if m.id in sub.columns else np.zeros(0)
    values = values[~np.isnan(values)]
    out = {m.id: None, f"{m.id}_lo": None, f"{m.id}_hi": None}
    if len(values) == 0:
        reasons = sorted({r for r in (m.undefined(row) if m.undefined else None for row in sub.to_dicts()) if r})
        out[f"{m.id}_text"] = "; ".join(reasons) or "–"
        return out
    if len(values) == 1:
        out.update({m.id: float(values[0]), f"{m.id}_text": f"{m.text(float(values[0]))} ({NO_CI})"})
        return out
    c, lo, hi = stats.mean_ci(values)
    text = f"{m.text(c)} [{m.text(lo)}, {m.text(hi)}]"
    if len(values) < sub.height:
        text += f" ({len(values)} of {sub.height} runs)"
    out.update({m.id: c, f"{m.id}_lo": lo, f"{m.id}_hi": hi, f"{m.id}_text": text})
    return out
