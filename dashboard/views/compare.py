"""Compare: a value per episode grouped by any config column (mean, median or IQM, 95% bootstrap band
over seeds), honest groups (the paper reading by default, the reading and the experiment in the
grouping when they vary, n per group in the legend), runs with cut episodes drawn on their own, a
summary per group, exports. Every control is in the URL."""

from __future__ import annotations

import time

import polars as pl
import streamlit as st

from dashboard import comparisons, data, ui, url
from tirl_core.spec.config import ADVICE_FIELD, HUMAN
from tirl_core.spec.records import NO_TEACHER, PAPER, group_color, variant_order
from tirl_core.spec.signal_log import KIND_COLUMN, sparsity_text
from tirl_report.metrics import STOPPED
from tirl_report import figures, registry
from tirl_report.curves import (CHART_KINDS, INPUTS, SMOOTHINGS, X_AXES, chart_frame, chart_kinds, chart_panels,
                                chart_tables, curves_chart, table_name)

t_start = time.perf_counter()
st.title("Compare")
k = data.key()
runs = data.runs_or_stop(k, f"Nothing to compare: make some with `tirl reproduce --quick --out {k.root}`.")

complete = runs.filter(pl.col("status") == data.COMPLETE)
selected = data.selected_runs()
selected_complete = [r for r in selected if r in set(complete["run_id"].to_list())]
left_out = [r for r in selected if r not in set(selected_complete)]
if complete.height == 0:
    st.warning("No complete run yet: curves are drawn from complete runs only (see Runs for the others).")
    st.stop()

# Points the curves chart sends to the browser; above, lines are drawn every k-th episode. A display
# control's time in Chromium grows with them (Vega encodes every drawn point of every layer anew with
# Streamlit's CSP-safe expression interpreter; measured over 480 runs in 24 groups: 1,939 points
# ~0.18 s median, 668 points ~0.085 s): 1,500 keeps every 4th episode of 24 groups of 240 episodes,
# and thins nothing for six groups of 240. The per-seed lines likewise: measured over 480 runs with
# their lines in one chart (bench_dashboard --browser), 20,000 points took 2.16 s to send and 0.50 s
# per display control, 10,000 points 1.17 s and 0.31 s; 10,000 draws 100 runs of 240 episodes every
# 3rd episode, 480 runs every 12th.
MAX_CURVE_POINTS = 1500
MAX_SEED_POINTS = 10000
FACET_FROM = 12          # more groups than this over several experiments: one panel per experiment
NOT_GROUPABLE = {"run_id", "path", "status", "episodes", "total_steps", "converged", "wall_time_s", "error",
                 "outcome", "started", "finished", "final_streak", "host", "pid", "pid_start", "schema_version",
                 "has_parquet", "has_recording", "shared"}   # shared: where the steps are stored, not a condition
VALUES = {m: registry.episode_metric(m).label for m in ("length", "return", "success")}   # per-episode values
CENTERS = {"mean": "mean", "median": "median", "iqm": "IQM"}


def groupable(frame: pl.DataFrame) -> list[str]:
    """Scalar columns that vary across the runs in scope (config fields, key columns, variant)."""
    out = []
    for name, dtype in frame.schema.items():
        if name in NOT_GROUPABLE or dtype.is_nested() or dtype == pl.Object:
            continue
        if frame[name].n_unique() > 1:
            out.append(name)
    return out


def fmt(v) -> str:
    if v is None:
        return "none"
    return f"{v:g}" if isinstance(v, float) else str(v)


# ----------------------------------------------------------------------------- scope
scope_options = (["selected runs", "all complete runs"] if selected_complete else ["all complete runs"])
url.init("compare_scope", scope_options[0], "scope", url.one_of(scope_options))
if st.session_state["compare_scope"] not in scope_options:
    st.session_state["compare_scope"] = scope_options[0]
scope = st.radio("Runs", scope_options, horizontal=True, key="compare_scope",
                 format_func=lambda s: f"{s} ({len(selected_complete) if s == 'selected runs' else complete.height})")
scope_runs = complete.filter(pl.col("run_id").is_in(selected_complete)) if scope == "selected runs" else complete
if left_out:
    st.caption(f"{len(left_out)} selected run(s) are not complete (running, failed or stale) and are left out.")
n_corrupt = runs.filter(pl.col("status") == data.CORRUPT).height
if n_corrupt:
    st.caption(f"{n_corrupt} run(s) of the store are corrupt (a damaged or foreign file) and left out: "
               "Runs lists each with the reason.")

experiments = sorted(scope_runs["experiment"].unique().to_list())
known_variants = variant_order() + [NO_TEACHER, "custom"]
variants = sorted(scope_runs["variant"].unique().to_list(),
                  key=lambda v: known_variants.index(v) if v in known_variants else len(known_variants))
# The paper's figures: the paper reading (and the no-teacher baseline, which has no reading).
paper_default = [v for v in (PAPER, NO_TEACHER) if v in variants] or variants

c1, c2 = st.columns([2, 3])
url.init("compare_experiments", [], "exp", url.some_of(experiments))
chosen_exps = c1.multiselect("experiment", experiments, key="compare_experiments", on_change=data.remember,
                             args=("compare_experiments",), placeholder="all experiments")
url.init("compare_readings", paper_default, "reading", url.some_of(variants))
chosen_variants = c2.multiselect("reading / variant", variants, key="compare_readings", on_change=data.remember,
                                 args=("compare_readings",), placeholder="every reading",
                                 help="Default: the paper reading (and the no-teacher baseline): the paper's figures. "
                                      "Several readings are told apart in the grouping.")
if chosen_exps:
    scope_runs = scope_runs.filter(pl.col("experiment").is_in(chosen_exps))
if chosen_variants:
    scope_runs = scope_runs.filter(pl.col("variant").is_in(chosen_variants))
if scope_runs.height == 0:
    st.info("No complete run matches these choices.")
    st.stop()

group_options = groupable(scope_runs)
shown_exps = scope_runs["experiment"].n_unique()
shown_variants = scope_runs["variant"].n_unique()
# Honest default groups: the experiment, the reading, the advice model and the teachers' error model
# (the teachers suite) join the grouping whenever they vary.
# ("zone+zone": Exp 4's two teachers, both the paper's zone model)
error_models = "error_setup" in scope_runs.columns and any(
    part not in ("zone", "none") for model in scope_runs["error_model"].drop_nulls().unique().to_list()
    for part in str(model).split("+"))
# A person teaching (teachers.0.kind = human) is never pooled with the simulated teachers of the
# same set-up (their counterpart sweep runs at the person's measured sparsity: the same group otherwise).
has_person = KIND_COLUMN in scope_runs.columns and HUMAN in scope_runs[KIND_COLUMN].drop_nulls().to_list()
# The advice model (agent.advice) names the method: TIRL, Advise, Bayes and COACH are never pooled.
advice_models = ADVICE_FIELD in scope_runs.columns and scope_runs[ADVICE_FIELD].n_unique() > 1
default_group = [c for c in (["experiment"] if shown_exps > 1 else []) + ([KIND_COLUMN] if has_person else [])
                 + ([ADVICE_FIELD] if advice_models else []) + (["error_setup"] if error_models else [])
                 + ["sparsity"] + (["variant"] if shown_variants > 1 else []) if c in group_options]
# A group is the runs whose configs are equal except for the seed: every other field that differs
# inside a default group joins it (a 12x12 and a 60x60 sweep of one experiment are two groups).
default_group, joined = comparisons.comparable_grouping(scope_runs, default_group)

g1, g2 = st.columns([3, 2])
url.init("compare_group", default_group, "group", url.some_of(group_options))
st.session_state["compare_group"] = [c for c in st.session_state["compare_group"] if c in group_options]
group_cols = g1.multiselect("group by (any config column)", group_options, key="compare_group",
                            on_change=data.remember, args=("compare_group",), placeholder="one group: all runs")
inside = comparisons.differing_fields(scope_runs, group_cols)
fields = "; ".join(comparisons.field_text(f, v) for f, v in inside.items())
if inside and comparisons.repeated_seeds(scope_runs, group_cols).height:
    # the same seed never counts twice in a group: the fields that tell those runs apart join the grouping
    st.warning(f"Runs inside these groups differ in {fields} and one seed would count twice in a group: "
               "these fields join the grouping.", icon=":material/call_split:")
    group_cols = group_cols + list(inside)
elif inside:
    st.warning(f"Runs inside these groups differ in {fields}: each curve pools them. Add the field(s) to the "
               "grouping to tell them apart.", icon=":material/warning:")
elif joined and group_cols == default_group:
    st.caption("Told apart by what differs: " + "; ".join(comparisons.field_text(f, v) for f, v in joined.items())
               + " joined the grouping (a group holds runs equal in every config field but the seed).")
url.init("compare_value", "length", "value", url.one_of(VALUES))
value = g2.selectbox("value", list(VALUES), key="compare_value", format_func=lambda v: f"{v}: {VALUES[v]}",
                     help=" ".join(f"{v}: {registry.episode_metric(v).help}" for v in VALUES))

d1, d4, d5, d6 = st.columns([1.8, 2.6, 1.6, 1.6])
url.init("compare_estimator", "mean", "center", url.one_of(CENTERS))
estimator = d1.radio("center", list(CENTERS), horizontal=True, key="compare_estimator", format_func=CENTERS.get,
                     help="median and IQM (mean of the middle 50% of runs) are not pulled by one stuck seed")
max_episode = max(int(scope_runs["episodes"].max() or 1) - 1 if "episodes" in scope_runs.columns else 1000, 1)
url.init("compare_range", (0, max_episode), "range", url.int_pair_in(0, max_episode))
lo_hi = tuple(min(max(int(v), 0), max_episode) for v in st.session_state["compare_range"])
st.session_state["compare_range"] = (min(lo_hi), max(lo_hi))
ep_range = d4.slider("episode range (statistics)", 0, max_episode, key="compare_range",
                     help="drag on the strip under the chart to zoom the drawing; this range limits the data")

n_groups_guess = scope_runs.select(group_cols).unique().height if group_cols else 1
facet_default = shown_exps > 1 and "experiment" in group_cols and n_groups_guess > FACET_FROM
url.init("compare_facet", facet_default, "facet", url.flag)
facet_on = d5.toggle("one panel per experiment", key="compare_facet",
                     disabled="experiment" not in group_cols or shown_exps < 2)
facet_on = facet_on and "experiment" in group_cols and shown_exps > 1

# What only changes the drawing is the chart's own (inputs under it, answered in the browser): the
# URL gives their state when the page opens.
url.init("compare_x", "episode", "x", url.one_of(X_AXES))
url.init(f"compare_log_{value}", value == "length", "log", url.flag)
url.init("compare_smooth", "off", "smooth", url.one_of(SMOOTHINGS))
url.init("compare_per_seed", False, "seeds", url.flag)
url.init("compare_cuts", True, "cuts", url.flag)
# Over many runs the per-seed lines are a data control (sent on request); over few they come with the
# chart and its own input switches them in the browser.
lines_on_request = scope_runs.height > comparisons.SEED_LINES_RUNS
if lines_on_request:
    d6.toggle("per-seed lines", key="compare_per_seed",
              help=f"Sends every run's own line ({scope_runs.height} runs) and the dashed lines of runs with cut "
                   "episodes with the chart: the display controls then redraw them all. Off, the chart holds the "
                   f"group curves only (over at most {comparisons.SEED_LINES_RUNS} runs their lines always come "
                   "with it).")
display = {"x": st.session_state["compare_x"], "log_y": st.session_state[f"compare_log_{value}"],
           "smooth": st.session_state["compare_smooth"], "per_seed": st.session_state["compare_per_seed"],
           "show_cuts": st.session_state["compare_cuts"]}

url.publish({"scope": scope, "exp": chosen_exps, "reading": chosen_variants, "group": group_cols, "value": value,
             "center": estimator, "x": display["x"], "smooth": display["smooth"], "range": list(ep_range),
             "log": display["log_y"], "seeds": display["per_seed"], "cuts": display["show_cuts"], "facet": facet_on},
            defaults={"scope": scope_options[0], "exp": [], "reading": paper_default, "group": default_group,
                      "value": "length", "center": "mean", "x": "episode", "smooth": "off", "range": [0, max_episode],
                      "log": value == "length", "seeds": False, "cuts": True, "facet": facet_default})

# ----------------------------------------------------------------------------- group labels
label = " · ".join(group_cols) if group_cols else "all runs"
series_cols = [c for c in group_cols if not (facet_on and c == "experiment")]
person_col = [KIND_COLUMN] if KIND_COLUMN in scope_runs.columns and KIND_COLUMN not in group_cols else []
rows = scope_runs.select(["run_id", "experiment", "variant", *person_col,
                          *[c for c in group_cols if c not in ("experiment", "variant")]]).iter_rows(named=True)
labels, series_of, facet_of = [], {}, {}


def group_text(row: dict, cols: list[str]) -> str:
    """The group's values joined; a config field says its name ("maze.size=12"); a no-teacher run
    has no experiment or sparsity to say ("none")."""
    person = row.get(KIND_COLUMN) == HUMAN
    parts = [sparsity_text(row[c], True) if c == "sparsity" and person and row[c] is not None    # measured
             else f"{c}={fmt(row[c])}" if "." in c else fmt(row[c]) for c in cols
             if not ("." in c and row[c] is None)]           # a field the run does not have is not said
    if row["variant"] == NO_TEACHER:
        parts = [p for p in parts if p != "none" and not p.endswith("=none")] or [NO_TEACHER]
    return " · ".join(parts)


for row in rows:
    full = group_text(row, group_cols) if group_cols else "all"
    labels.append((row["run_id"], full))
    series_of[full] = group_text(row, series_cols) if series_cols else "all"
    facet_of[full] = row["experiment"] if facet_on else None
labels = tuple(labels)
counts = pl.DataFrame({"group": [g for _, g in labels]}).group_by("group").len()
n_of = dict(counts.iter_rows())


def legend_label(series: str) -> str:
    """The series with its number of runs (a range over the panels when they differ)."""
    ns = sorted({n_of[g] for g, s in series_of.items() if s == series})
    if ns == [1]:
        return f"{series} ({registry.NO_CI})"
    return f"{series} (n={ns[0]})" if len(ns) == 1 else f"{series} (n={ns[0]}–{ns[-1]})"


if shown_variants > 1 and "variant" not in group_cols:
    mixed = ", ".join(scope_runs["variant"].unique().sort().to_list())
    st.warning(f"Each curve pools runs of {shown_variants} readings ({mixed}): add `variant` to the grouping or pick "
               "one reading, or the curves are not the paper's.", icon=":material/warning:")
if shown_exps > 1 and "experiment" not in group_cols:
    st.warning(f"Each curve pools runs of {shown_exps} experiments: add `experiment` to the grouping.",
               icon=":material/warning:")

converged_runs = frozenset(scope_runs.filter(pl.col("converged").fill_null(False))["run_id"].to_list()) \
    if "converged" in scope_runs.columns else None
# a person's teaching session ends where they stopped: that last episode is no cut
stopped_runs = frozenset(scope_runs.filter((pl.col(KIND_COLUMN) == HUMAN) & (pl.col("outcome") == STOPPED))["run_id"]
                         .to_list()) if KIND_COLUMN in scope_runs.columns else frozenset()
result = data.attempt("the episode tables", comparisons.group_curves, k, labels, value, estimator,
                      (int(ep_range[0]), int(ep_range[1])), label, converged_runs, stopped_runs)
if result is None:
    st.stop()
if result.bad:
    with st.container(border=True):
        st.error(f"{len(result.bad)} run(s) have unreadable episode tables and are left out of the comparison:",
                 icon=":material/broken_image:")
        st.dataframe(pl.DataFrame({"run_id": list(result.bad)[:10], "reason": list(result.bad.values())[:10]}),
                     hide_index=True, width="stretch", key="compare_unreadable")
if result.curves.height == 0:
    st.warning("None of these runs has episode data to draw.")
    st.stop()

# Exp 2's teacher swap, from the runs' own schedules (one maze read per experiment in scope).
swaps: dict[str, list[int]] = {}
for exp in sorted(scope_runs["experiment"].unique().to_list()):
    rid = scope_runs.filter(pl.col("experiment") == exp)["run_id"][0]
    doc = data.attempt(f"the maze of {rid}", data.maze, k, rid)
    if doc:
        s = data.swap_episodes(doc)
        if s:
            swaps[exp] = s
all_swaps = sorted({e for s in swaps.values() for e in s})
swap_episode = next((e for e in all_swaps if ep_range[0] <= e <= ep_range[1]), None)


def for_chart(frame: pl.DataFrame) -> pl.DataFrame:
    """The chart's columns: the legend entry (series with n) and the panel (experiment) of each group."""
    if frame.height == 0:
        return frame
    return frame.with_columns(
        pl.col(label).replace_strict({g: legend_label(s) for g, s in series_of.items()}, return_dtype=pl.String)
        .alias("series"),
        pl.col(label).replace_strict(facet_of, default=None, return_dtype=pl.String).alias("panel"))


center_name = CENTERS[estimator]
title = f"{VALUES[value]} ({center_name}, 95% bootstrap band over seeds)"
shown_curves, every = comparisons.thin_for_display(result.curves, [label], MAX_CURVE_POINTS, keep=tuple(all_swaps))
# The lines sent are switched in the browser, shown or not: the per-seed lines and the dashed lines of
# the runs with cut episodes over few runs, or when asked for (above).
send_lines = not lines_on_request or display["per_seed"]
shown_runs = flagged = None
seed_every = 1
if send_lines and result.per_run.height:
    shown_runs, seed_every = comparisons.thin_for_display(result.per_run, [label, "run_id"], MAX_SEED_POINTS,
                                                          keep=tuple(all_swaps))
    if result.flagged.height:
        flagged = shown_runs.filter(pl.col("run_id").is_in(result.flagged["run_id"].unique().implode()))
cuts = comparisons.cut_marks(result.cuts)


n_panels = len({f for f in facet_of.values() if f is not None})
panel_columns = 3 if n_panels > 4 else 2
panel_swaps = {exp: next((e for e in s if ep_range[0] <= e <= ep_range[1]), None) for exp, s in swaps.items()}


# A group's colour is its key's (records.group_color): sparsity 0.6 is the colour of the report's Fig 4.
series_colors = {legend_label(s): group_color(s) for s in set(series_of.values())}


def layout(facet: bool, columns: int) -> dict:
    """The chart's size: one chart, or ``columns`` panels a row (one per experiment)."""
    return dict(width=250 * columns if facet else 640, height=200 if facet else 360, columns=columns)


def chart_parts(curves, per_run, flagged_runs, cut_marks, *, interactive: bool) -> dict:
    """What the chart draws (``curves_chart``'s tables and look), its display parameters bound to
    inputs in the page (``interactive``) or fixed at the state the page opened with (the PNG / SVG
    exports). The per-seed input is left out when the chart was sent without those lines, and when
    they come on request: then the lines drawn are the lines sent (the toggle above the chart), and the
    chart's spec is the same with them or without, so that Streamlit only replaces its tables."""
    unbound = ("seeds",) if lines_on_request or per_run is None else ()
    look = dict(title=title, y_title=VALUES[value], **layout(facet_on, panel_columns),
                legend_title=" · ".join(series_cols) or "runs", interactive=interactive, overview=interactive,
                colors=series_colors, controls=interactive, unbound=unbound,
                **{**display, "per_seed": lines_on_request or display["per_seed"]})
    return dict(curves=for_chart(curves), per_run=None if per_run is None else for_chart(per_run),
                flagged=None if flagged_runs is None else for_chart(flagged_runs),
                cuts=None if cut_marks is None else for_chart(cut_marks), facet="panel" if facet_on else None,
                swap_rows=({e: v for e, v in panel_swaps.items() if v is not None} if facet_on
                           else {None: swap_episode} if swap_episode is not None else {}), look=look)


def export_chart() -> object:
    """The exports draw what the page draws, every episode of it (no thinning), as a static figure:
    the same cut marks (none past comparisons.MAX_CUT_MARKS, as on the page)."""
    def whole(frame: pl.DataFrame, sent: bool):
        return frame if sent and frame.height else None
    parts = chart_parts(result.curves, whole(result.per_run, send_lines), whole(result.flagged, send_lines),
                        comparisons.cut_marks(result.cuts), interactive=False)
    return curves_chart(parts["curves"], "series", per_run=parts["per_run"], flagged=parts["flagged"],
                        cuts=parts["cuts"], facet=parts["facet"], swap_episode=swap_episode,
                        panel_swaps=parts["swap_rows"] if facet_on else None, **parts["look"])


# The page's chart: its spec built once per look (comparisons.chart_spec), its tables sent beside it.
parts = chart_parts(shown_curves, shown_runs, flagged, cuts, interactive=True)
chart_table = chart_frame(parts["curves"], "series", per_run=parts["per_run"], flagged=parts["flagged"],
                          cuts=parts["cuts"], facet=parts["facet"], swap_rows=parts["swap_rows"])
panels = chart_panels(chart_table)
# Lines on request: the chart has their layers whether they were sent or not (their tables empty), so a
# toggle of the lines only changes the tables: Streamlit replaces them in the drawn chart instead of
# drawing it anew (measured over 480 runs in 4 panels: the toggle 0.89 s, twice; 1.09 s drawing it anew).
lines_kinds = ({"run", *(["flagged"] if result.flagged.height else [])} if lines_on_request and result.per_run.height
               else set())
kinds = tuple(k for k in CHART_KINDS if k in lines_kinds | set(chart_kinds(chart_table)))
spec = comparisons.chart_spec("series", tuple(parts["curves"]["series"].unique(maintain_order=True).to_list()),
                              kinds, "n_runs" in parts["curves"].columns, panels, parts["look"])
sent = {table_name(comparisons.CHART_DATA, key): table
        for key, table in chart_tables(chart_table, panels, kinds).items()}
ui.vega_chart_with(spec, sent, key="compare_chart", theme=None)
inputs = ", ".join(label for name, label in INPUTS.items() if name not in parts["look"]["unbound"])
notes = [f"{len(labels)} runs in {len(n_of)} group(s); bands from {result.n_boot} bootstrap resamples of the runs",
         f"the inputs under the chart ({inputs}) redraw it in the browser; smoothing smooths the drawn lines "
         "(the statistics and the CSV are not smoothed)",
         "click a legend entry to isolate its group (shift-click for more, double-click the chart to clear)",
         "drag on the strip below to zoom on x"]
if not send_lines:
    notes.append(f"the chart holds the group curves only: the per-seed lines of the {len(labels)} runs come on "
                 "request (the toggle above)")
if len(set(series_colors.values())) < len(series_colors):
    notes.append("a group's colour is its key's: groups that share one are told apart by dashes")
if every > 1:
    notes.append(f"drawn every {every} episodes (statistics use all; the exports and the curves CSV have every one)")
if seed_every > 1:
    notes.append(f"per-seed lines drawn every {seed_every} episodes, each run's last kept (the exports have every one)")
if swaps:
    notes.append("teacher swap at episode " + ", ".join(f"{e} ({exp})" for exp, s in swaps.items() for e in s))
if result.flagged.height:
    n_cut = result.flagged["run_id"].n_unique()
    drawn = [what for what, sent in (("dashed", flagged is not None), ("x at each cut episode", cuts is not None))
             if sent]
    unsent = "" if cuts is not None else (f"; {result.cuts.height} cut episodes, too many to mark on the chart "
                                          "or in the exports")
    notes.append(f"{n_cut} run(s) had episodes cut at the step limit ({', '.join(drawn) or 'not drawn'}{unsent})")
notes.append("a run that converged keeps its last-10-episode mean in the band after it stops; a trapped one "
             "leaves the band where its episodes end")
st.caption("; ".join(notes) + ".")

stem = f"compare_{value}_by_{'_'.join(group_cols) or 'all'}"
x1, x2, x3, _ = st.columns([1, 1, 1, 4])
x1.download_button("Figure PNG", lambda: figures.chart_bytes(export_chart(), "png"),
                   file_name=f"{stem}.png", mime="image/png", on_click="ignore", icon=":material/image:", key="compare_png")
x2.download_button("Figure SVG", lambda: figures.chart_bytes(export_chart(), "svg"),
                   file_name=f"{stem}.svg", mime="image/svg+xml", on_click="ignore", icon=":material/draw:",
                   key="compare_svg")
x3.download_button("Curves CSV", lambda: result.curves.write_csv(), file_name=f"{stem}_curves.csv", mime="text/csv",
                   on_click="ignore", icon=":material/table:", key="compare_curves_csv")

# ----------------------------------------------------------------------------- summary per group
st.subheader("Summary per group")
# What says why a group value is undefined ("fixed 240 episodes", "stopped by you"), per run.
is_person = pl.col(KIND_COLUMN) == HUMAN if KIND_COLUMN in scope_runs.columns else pl.lit(False)
facts_of = {row[0]: row[1:] for row in scope_runs.select(
    "run_id", "converged", "outcome", is_person.fill_null(False).alias("person")).iter_rows()}
facts = tuple(facts_of[r] for r, _ in labels)
table = data.attempt("the summary table", comparisons.summary, k, labels, facts, label)
if table is not None and table.height:
    cut_runs = set(result.flagged["run_id"].unique().to_list()) if result.flagged.height else set()
    trapped = set(scope_runs.filter(pl.col("outcome") == "trapped")["run_id"].to_list()) \
        if "outcome" in scope_runs.columns else set()
    flags = pl.DataFrame({label: [g for _, g in labels], "cut": [r in cut_runs for r, _ in labels],
                          "trapped": [r in trapped for r, _ in labels]},
                         schema_overrides={label: table.schema[label]}).group_by(label).agg(
        pl.col("cut").sum().alias("runs with cut episodes"), pl.col("trapped").sum().alias("trapped"))
    group_metrics = [registry.metric(m) for m in registry.GROUP_METRICS]
    shown = table.select(label, "runs", "converged", *[f"{m.id}_text" for m in group_metrics]).join(
        flags, on=label, how="left")
    ci_help = f"Mean over the group's runs with its 95% bootstrap CI ({registry.NO_CI} for one run)."
    st.dataframe(shown, hide_index=True, width="stretch", key="compare_summary",
                 column_config={f"{m.id}_text": st.column_config.TextColumn(f"{m.label} [95% CI]",
                                                                            help=f"{m.help} {ci_help}")
                                for m in group_metrics})
    t1, t2, _ = st.columns([1, 2, 4])
    t1.download_button("Table CSV", table.write_csv(), file_name=f"{stem}_summary.csv", mime="text/csv",
                       on_click="ignore", icon=":material/table:", key="compare_csv")
    # A second chart only on demand: every Vega chart on the page costs the browser its render.
    if t2.toggle("total steps as bars (95% CI)", value=False, key="compare_bars_on"):
        st.altair_chart(figures.bars_chart(table, label, "total_steps", "total_steps_lo", "total_steps_hi",
                                          title="total steps to the end of training", log_x=True),
                        key="compare_bars", width="content")
elif table is not None:
    st.info("No summary: these runs have no readable episodes.")

st.caption(f"computed in {time.perf_counter() - t_start:.2f} s (server side); the URL holds these settings")

# The other layout (one panel per experiment, or one chart), composed once the page is out, for the
# control that switches to it (a thread of its own: the page's own rerun does not wait for it).
if shown_exps > 1 and "experiment" in group_cols:
    other = layout(True, 3 if shown_exps > 4 else 2) if not facet_on else layout(False, 2)   # as panel_columns
    comparisons.compose_ahead("series", kinds, "n_runs" in parts["curves"].columns,
                              0 if facet_on else shown_exps, {**parts["look"], **other})
