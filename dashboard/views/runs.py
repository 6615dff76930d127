"""Runs: every run of the store with what a researcher scans for (final length, success, episodes to
convergence, trust on the last trajectory in / out of each zone, trapped or cut episodes, wall
time), config and metric filters, and the selection of runs the other views work on."""

from __future__ import annotations

import functools
import hashlib
import re

import polars as pl
import streamlit as st

from dashboard import data, url
from tirl_core.spec.text import TEXT_CAP
from tirl_report import registry

METRICS_REFRESH_S = 2.0   # how often the page looks for more per-run metrics while they are computed

st.title("Runs")
k = data.key()
runs = data.runs_or_stop(k, f"Make some with `tirl run --preset exp2 --out {k.root}`, "
                            f"`tirl sweep --preset exp1,exp2 --sparsity 0,0.6 --seeds 3 --out {k.root}`, or "
                            f"`tirl reproduce --quick --out {k.root}`; then press *Reload store*.")

status_counts = dict(runs.group_by("status").len().iter_rows())
trapped_n = runs.filter(pl.col("outcome") == "trapped").height if "outcome" in runs.columns else 0
cols = st.columns(6)
cols[0].metric("runs", runs.height)
cols[1].metric("complete", status_counts.get("complete", 0))
cols[2].metric("trapped", trapped_n, help="stopped after consecutive episodes cut at the step limit")
cols[3].metric("running", status_counts.get("running", 0))
cols[4].metric("failed", status_counts.get("failed", 0))
cols[5].metric("stale", status_counts.get("stale", 0),
               help="a run whose writing process is gone before it finished (killed)")

# ----------------------------------------------------------------------------- per-run metrics
metrics, progress = data.attempt("the per-run metrics", data.run_metrics_progress, k) or (None, None)
if progress is not None and progress.error:
    st.error(f"The per-run metrics stopped: {data.md_escape(progress.error)} (the table shows those computed; "
             "*Reload store* tries again)", icon=":material/error:")
elif progress is not None and progress.pending:
    st.info(f"Computing the per-run metrics of {progress.runs:,} runs: {progress.pending:,} to go. The table fills in "
            "as they come; the rest of the page works meanwhile.", icon=":material/hourglass_top:")

    @st.fragment(run_every=METRICS_REFRESH_S)
    def metrics_arriving(pending: int = progress.pending) -> None:
        """The page again once another batch of metrics is in (this fragment alone reruns till then)."""
        if progress.pending != pending:
            st.rerun()

    metrics_arriving()
n_teachers = int(runs["n_teachers"].fill_null(0).max() or 0)
# The registry metrics shown, in this order (every column: the expander at the end). Three trust
# numbers per teacher, three names: along the trajectory, the map over the visited zone cells, over all.
SHOWN = ["final10", "final_success", "episodes_to_converge",
         *[f"{m}_t{t}" for t in range(n_teachers) for m in ("traj_own", "map_visited_in", "map_in", "traj_out")],
         "cut_episodes", "n_episodes", "total_steps", "wall_time_s"]
METRICS = [registry.metric(m, n_teachers) for m in SHOWN]
EVERY_METRIC = registry.run_columns(n_teachers)
TEXT_METRICS = ["episodes_to_converge"]     # undefined for some runs, and the table says why ("fixed 240 episodes")
FROM_MANIFEST = ("total_steps", "wall_time_s")  # every run has them, complete or not
table = runs
if metrics is not None and metrics.height:
    # every registry metric (the table shows SHOWN, the expander all), and what says why one is undefined
    have = [m.id for m in EVERY_METRIC if m.id in metrics.columns and m.id not in FROM_MANIFEST]
    extra = [c for c in ("person", "stopped_by_person", "last_episode") if c in metrics.columns]
    table = runs.join(metrics.select("run_id", *have, *extra), on="run_id", how="left")
flag = pl.when(pl.col("outcome") == "trapped").then(pl.lit("trapped"))
if "stopped_by_person" in table.columns:   # a person's stop is no cut
    flag = flag.when(pl.col("stopped_by_person").fill_null(False)).then(pl.lit(registry.STOPPED_BY_YOU))
if "cut_episodes" in table.columns:
    flag = flag.when(pl.col("cut_episodes").fill_null(0) > 0).then(pl.format("cut ×{}", pl.col("cut_episodes")))
table = table.with_columns(flag.otherwise(pl.lit("")).alias("flag"), pl.col("run_id").map_elements(
    url.short_id, return_dtype=pl.String).alias("id"))

# ----------------------------------------------------------------------------- filters
FILTERS = [("experiment", "experiment"), ("sparsity", "sparsity"), ("seed", "seed"),
           ("variant", "reading / variant"), ("teacher_setup", "teacher set-up"), ("status", "status")]
ALIASES = {m.label: m.id for m in METRICS if m.id in table.columns}
# teacher 0's trust metrics answer to their plain label too ("trust in zone (trajectory) < 0.5")
ALIASES.update({registry.metric(m.id).label: m.id for m in METRICS if m.id.endswith("_t0") and m.id in table.columns})
ALIASES.update({"success": "final_success", "convergence": "episodes_to_converge", "length": "final10",
                "steps": "total_steps", "cut": "cut_episodes"})
FLAGS = {"trapped": pl.col("outcome") == "trapped", "converged": pl.col("converged").fill_null(False),
         "not converged": ~pl.col("converged").fill_null(False),
         "cut": pl.col("cut_episodes").fill_null(0) > 0 if "cut_episodes" in table.columns else pl.lit(False)}
CONDITION = re.compile(r"^\s*(.+?)\s*(<=|>=|!=|==|=|<|>)\s*(-?[0-9.eE+]+)\s*$")


def metric_filter(text: str) -> tuple[pl.Expr | None, list[str]]:
    """'trust in zone < 0.5, trapped' -> one polars condition, and the parts not understood."""
    expr, bad = None, []
    for part in re.split(r",|\band\b", text):
        part = part.strip().lower()
        if not part:
            continue
        cond = FLAGS.get(part)
        m = CONDITION.match(part)
        if cond is None and m:
            name, op, number = m.groups()
            col = ALIASES.get(name, name if name in table.columns else None)
            try:
                v = float(number)
            except ValueError:
                col = None
            if col is not None and table.schema[col].is_numeric():
                c = pl.col(col)
                cond = {"<": c < v, "<=": c <= v, ">": c > v, ">=": c >= v, "=": c == v, "==": c == v, "!=": c != v}[op]
                cond = cond.fill_null(False)
        if cond is None:
            bad.append(part)
        else:
            expr = cond if expr is None else expr & cond
    return expr, bad


def options(col: str) -> list:
    if col not in table.columns:
        return []
    values = table[col].unique().to_list()
    return sorted(values, key=lambda v: (v is None, v if v is not None else 0))


filtered = table
published: dict = {}
with st.container(border=True):
    st.caption("Filters (empty = all)")
    fcols = st.columns(len(FILTERS))
    for (col, label), where in zip(FILTERS, fcols):
        opts = options(col)
        wkey = f"runs_filter_{col}"
        url.init(wkey, [], col, url.some_of(opts))
        st.session_state[wkey] = [v for v in st.session_state[wkey] if v in opts]
        chosen = where.multiselect(label, opts, key=wkey, format_func=lambda v: "none" if v is None else str(v),
                                   on_change=data.remember, args=(wkey,))
        published[col] = chosen
        if chosen:
            if None in chosen:
                filtered = filtered.filter(pl.col(col).is_in([c for c in chosen if c is not None]) | pl.col(col).is_null())
            else:
                filtered = filtered.filter(pl.col(col).is_in(chosen))
    url.init("runs_metric_filter", "", "where", str)
    text = st.text_input("metric filter", key="runs_metric_filter", on_change=data.remember, args=("runs_metric_filter",),
                         placeholder="e.g. trust in zone < 0.5, trapped, final length > 200, success >= 0.9",
                         help="conditions joined by commas or 'and': <metric> <op> <number> (metrics: "
                              + ", ".join(a for a in ALIASES) + "), or one of: " + ", ".join(FLAGS))
    published["where"] = text
    if text.strip():
        cond, bad = metric_filter(text)
        if bad:
            st.caption(f"Not understood: {'; '.join(bad)} (ignored).")
        if cond is not None:
            filtered = filtered.filter(cond)
url.publish(published, defaults={**{c: [] for c, _ in FILTERS}, "where": ""})

all_ids = runs["run_id"].to_list()
known = set(all_ids)
filtered_ids = filtered["run_id"].to_list()
SELECTION_WIDGET = "runs_selection_widget"


def select(ids: list[str]) -> None:
    data.set_selected(ids)


def add(ids: list[str]) -> None:
    data.set_selected(data.selected_runs() + ids)


def from_widget() -> None:
    data.set_selected(st.session_state[SELECTION_WIDGET])


st.subheader(f"{filtered.height} of {runs.height} runs")
b = st.columns([1.3, 1.9, 1.4, 2])
b[0].button(f"Select these {filtered.height}", key="select_filtered", icon=":material/check_box:",
            on_click=select, args=(filtered_ids,))
b[1].button("Add them to the selection", key="add_filtered", icon=":material/add:", on_click=add, args=(filtered_ids,))
b[2].button("Clear selection", key="clear_selection", icon=":material/clear:", on_click=select, args=([],))

# The widget always shows the shared selection (changed by the buttons, or on another visit).
selected = [r for r in data.selected_runs() if r in known]
st.session_state[SELECTION_WIDGET] = selected
st.multiselect("Selected runs (used by Compare, Trust, Teachers, Replay; kept in the URL)", all_ids, key=SELECTION_WIDGET,
               on_change=from_widget, placeholder="none: the other views use every complete run",
               help="Tick rows in the table, pick runs here one by one, or take the filtered table with the buttons.")

# One column per fact: the id is the run id's hash (the rest of it repeats experiment, sparsity and
# seed); the status only when some run is not complete.
every_complete = bool((filtered["status"] == data.COMPLETE).all()) if filtered.height else True
metric_cols = [m.id for m in METRICS if m.id in filtered.columns]
shown_cols = [c for c in ("id", "experiment", "variant", "sparsity", "seed", "teacher_setup",
                          *([] if every_complete else ["status"]), "flag", *metric_cols, "error")
              if c in filtered.columns and not (c == "error" and filtered["error"].null_count() == filtered.height)]


def metric_column(m: registry.Metric):
    """The registry's label, definition and format for a metric's column."""
    if m.id in TEXT_METRICS:
        return st.column_config.TextColumn(m.label, help=m.help)
    return st.column_config.NumberColumn(m.label, help=m.help, format=m.column_format)


column_config = {m.id: metric_column(m) for m in METRICS if m.id in shown_cols}
column_config.update({
    "id": st.column_config.TextColumn("id", help="the run id's hash: <experiment>-sp<sparsity>-s<seed>-<id>"),
    "teacher_setup": st.column_config.TextColumn("teacher set-up"),
    "flag": st.column_config.TextColumn("trapped / cut", help="trapped: stopped by the guard; cut ×N: N episodes "
                                                             f"cut at the step limit; {registry.STOPPED_BY_YOU}: a "
                                                             "person's teaching session, ended where they stopped"),
    "sparsity": st.column_config.NumberColumn("sparsity", format="%g")})


def from_table(table_key: str, ids: list[str]) -> None:
    """Ticked rows of the (filtered) table replace the selection among those rows; selected runs
    hidden by the filters stay selected."""
    ticked = {ids[i] for i in st.session_state[table_key].selection.rows if i < len(ids)}
    shown = set(ids)
    data.set_selected([r for r in data.selected_runs() if r not in shown] + [r for r in ids if r in ticked])


# The table's ticks show the shared selection: a new key whenever the selection or the rows change,
# so the table is drawn again from ``selection_default`` instead of keeping stale ticks.
chosen = set(selected)
table_key = "runs_table_" + hashlib.sha1(("|".join(filtered_ids) + "#" + "|".join(sorted(chosen))).encode()).hexdigest()[:12]
shown_table = registry.texts(filtered, TEXT_METRICS, n_teachers).select(shown_cols)
st.dataframe(shown_table, hide_index=True, width="stretch", key=table_key,
             on_select=functools.partial(from_table, table_key, filtered_ids), selection_mode="multi-row",
             selection_default={"selection": {"rows": [i for i, r in enumerate(filtered_ids) if r in chosen],
                                              "columns": []}},
             column_config=column_config)
st.caption(f"{len(chosen)} selected" + (f" ({len(chosen - set(filtered_ids))} hidden by the filters)"
                                         if chosen - set(filtered_ids) else "") + ". Tick rows to select them. "
           "Three trust numbers per teacher, three names (hover a column for its definition): along the last "
           "trajectory at decision time (the paper's Figs 5-7), the trust map over the zone cells ever visited (the "
           "Trust view's sparkline), the trust map over every zone cell (SQL `episodes.trust_in_zone_t0`).")

problems = filtered.filter((pl.col("status") != data.COMPLETE) | pl.col("error").is_not_null())
if problems.height:
    # A table, not markdown: a reason is store text (a hand-edited manifest, a folder name), shown as text.
    reasons = {"running": "still running", "stale": "its process is gone (killed?)"}
    with st.expander(f"{problems.height} run(s) not complete or not plain results", expanded=False):
        st.dataframe(problems.select(
            "run_id", "status", "outcome",
            pl.coalesce(pl.col("error"), pl.col("status").replace_strict(reasons, default=pl.col("status")))
            .str.slice(0, TEXT_CAP).alias("reason")),
            hide_index=True, width="stretch", key="runs_problems")


with st.expander("Every column (every registry metric, the flattened config; repeated config columns dropped)"):
    metric_ids = [m.id for m in EVERY_METRIC if m.id in filtered.columns]
    rest = filtered.drop("path", "id", "flag", *metric_ids, *data.repeated_columns(k), strict=False)
    everything = filtered.select("run_id", *metric_ids).join(rest, on="run_id", how="left", maintain_order="left")
    st.dataframe(everything, hide_index=True, width="stretch", key="runs_every_column",
                 column_config={m.id: metric_column(m) for m in EVERY_METRIC if m.id in metric_ids})
    st.download_button("Download the filtered runs (CSV)", lambda: everything.write_csv(), file_name="runs.csv",
                       mime="text/csv", on_click="ignore", icon=":material/download:")
