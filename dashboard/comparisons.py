"""Compare's numbers, cached: the bands per group (the report's statistics at interactive speed), the
per-run lines and cut episodes, the summary per group, the thinning of what the browser draws and
the chart's spec (built once per look, its table sent beside it). Reads go through ``dashboard.data``."""

from __future__ import annotations

import json
import re
import threading
from dataclasses import dataclass

import numpy as np
import polars as pl
import streamlit as st

from dashboard.data import StoreKey, episodes
from tirl_report import metrics, registry, stats
from tirl_report.curves import (LEGEND_RIGHT, LEGEND_UNDER, curves_spec, legend_under, named_tables, repeat_dashes,
                                series_field, series_palette, with_smoothings)


@dataclass
class Curves:
    """What Compare draws: per group the center and 95% band (``curves``: label, episode, center, lo,
    hi, n_runs, steps), every run's own line (``per_run``: label, run_id, episode, value, steps), the
    runs with episodes cut at the step limit (``flagged``: their lines; ``cuts``: a point per cut
    episode), the bootstrap size and the runs that could not be read."""

    curves: pl.DataFrame
    per_run: pl.DataFrame
    flagged: pl.DataFrame
    cuts: pl.DataFrame
    n_boot: int
    bad: dict


# ----------------------------------------------------------------------------- groups by what differs
#
# A group is the runs whose resolved configs are equal except for the seed. The fields compared are
# the manifest's flattened config (dotted names) and the two key columns that name a config in one
# word (sparsity: teachers.k.sparsity; variant: the reading.* options); fields that change no result
# are left out.
NAMED_FIELDS = ("sparsity", "variant")
NOT_A_RESULT = re.compile(r"^(train\.chunk_steps|teachers\.\d+\.name)$")   # chunking, a teacher's display name


def config_fields(runs: pl.DataFrame) -> list[str]:
    """The columns of a runs table that say what a run is: the named fields, then every scalar
    flattened config field, in name order."""
    schema = runs.schema     # built anew by every ``.schema``
    dotted = sorted(c for c, dtype in schema.items() if "." in c and not NOT_A_RESULT.match(c)
                    and not dtype.is_nested() and dtype != pl.Object)
    return [c for c in NAMED_FIELDS if c in runs.columns] + dotted


def differing_fields(runs: pl.DataFrame, group_cols: list[str]) -> dict[str, list]:
    """The config fields that take more than one value inside some group of ``group_cols`` (field ->
    its values over those groups, sorted), one per fact: a field that follows from an earlier one
    (a reading option from ``variant``, the zone edge from ``maze.size`` when it always goes with
    it) is left out."""
    keys = [pl.col(c) for c in group_cols] or [pl.lit(0)]
    candidates = [field for field in config_fields(runs) if field not in group_cols]
    # every field's values per group in one pass (a group_by per field cost ~0.1 s over 480 runs)
    counts = runs.group_by(keys).agg(pl.col(f).n_unique() for f in candidates).select(candidates).max() \
        if candidates else None
    varies = [field for field in candidates if counts[field].item() > 1]
    kept: list[str] = []
    for field in varies:
        if not any(_follows(runs, field, other) for other in kept):
            kept.append(field)
    inside = runs.with_columns(pl.struct(keys).alias("_group"))
    out = {}
    for field in kept:
        mixed = inside.group_by("_group").agg(pl.col(field).n_unique().alias("n")).filter(pl.col("n") > 1)["_group"]
        values = inside.filter(pl.col("_group").is_in(mixed.implode()))[field].unique().to_list()
        out[field] = sorted(values, key=lambda v: (v is None, str(v)))
    return out


def _follows(runs: pl.DataFrame, field: str, by: str) -> bool:
    """Each value of ``by`` comes with one value of ``field``."""
    return runs.select(pl.struct(by, field).n_unique()).item() == runs[by].n_unique()


def repeated_seeds(runs: pl.DataFrame, group_cols: list[str]) -> pl.DataFrame:
    """(group columns, seed, runs) for every seed that more than one run of a group has."""
    keys = group_cols + ["seed"]
    return runs.group_by(keys).agg(pl.len().alias("runs")).filter(pl.col("runs") > 1).sort(keys, nulls_last=True)


def comparable_grouping(runs: pl.DataFrame, group_cols: list[str]) -> tuple[list[str], dict[str, list]]:
    """``group_cols`` and the config fields that still differ inside its groups, added: every group
    then holds runs equal in every field but the seed, and a seed never counts twice. Returns the
    grouping and the added fields with their values (what the page says it did)."""
    added = differing_fields(runs, group_cols)
    return group_cols + list(added), added


def field_text(field: str, values: list) -> str:
    """``maze.size`` (12, 60): a field and its values, for a warning."""
    shown = ", ".join("none" if v is None else (f"{v:g}" if isinstance(v, float) else str(v)) for v in values[:6])
    return f"`{field}` ({shown}{', …' if len(values) > 6 else ''})"


# The robust centres (median, IQM) cost ~8 ns per resample x run x episode (stats' count-based
# bands); Compare keeps one control change near 0.3 s of them by drawing fewer resamples over many
# runs (never fewer than MIN_ROBUST_RESAMPLES; the caption says how many). The mean's band is a
# matrix product: always the report's N_BOOT.
ROBUST_CELL_BUDGET = 40_000_000
MIN_ROBUST_RESAMPLES = 200


def resamples_for(estimator: str, n_runs: int, n_episodes: int) -> int:
    if estimator == "mean":
        return stats.N_BOOT
    fit = ROBUST_CELL_BUDGET // max(1, n_runs * n_episodes)
    return int(min(stats.N_BOOT, max(MIN_ROBUST_RESAMPLES, fit)))


def group_mean_x(frame: pl.DataFrame, label: str) -> pl.DataFrame:
    """Per (group, episode): the mean over the group's runs of the cumulative steps and engine
    seconds at the end of the episode, a run that has stopped counting with its total (it takes no
    more steps), so the steps and wall-time axes never run backwards when a run stops."""
    last = frame.group_by(label).agg(pl.col("episode").max().alias("_last"))
    grid = (frame.select(label, "run_id").unique()
            .join(last, on=label).with_columns(pl.int_ranges(0, pl.col("_last") + 1).alias("episode"))
            .explode("episode").drop("_last"))
    cumulative = frame.select("run_id", pl.col("episode").cast(pl.Int64), "steps", "wall")
    filled = (grid.with_columns(pl.col("episode").cast(pl.Int64)).join(cumulative, on=["run_id", "episode"], how="left")
              .sort("run_id", "episode").with_columns(pl.col("steps", "wall").forward_fill().over("run_id")))
    return filled.group_by(label, "episode").agg(pl.col("steps").mean().cast(pl.Float64), pl.col("wall").mean())


def group_curves(k: StoreKey, labels: tuple[tuple[str, str], ...], value: str, estimator: str,
                 episode_range: tuple[int, int] | None, label: str,
                 converged: frozenset[str] | None = None, stopped: frozenset[str] = frozenset()) -> Curves:
    """Center and 95% band per group, per-run lines, cut episodes. ``labels``: (run_id, group label).
    stats.group_curves_fast gives the report's numbers (group_curves, stats.N_BOOT resamples) at
    interactive speed. ``steps`` / ``wall``: the cumulative environment steps / engine seconds at the
    end of each episode (per run), and per group their mean over the runs that reached that episode
    (the x of the steps and wall-time axes). Every drawn line carries its smoothed copies
    (``curves.with_smoothings``, along the whole line): the browser switches between them.
    ``converged``: the runs that keep their last-10-episode mean after they stop (the report's
    padding); the others (trapped, cut short) leave the band where their episodes end. ``stopped``:
    runs a person stopped (their last episode ended there, not at the step limit: no cut).

    ``episode_range`` keeps the episodes in it: a band at an episode is computed from that episode
    alone (the same resamples of the same runs whatever the range), so the whole curves are computed
    once per grouping, value and centre (``whole_curves``, cached) and a range only selects from them."""
    whole = whole_curves(k, labels, value, estimator, label, converged, stopped)
    if episode_range is None or whole.curves.height == 0:
        return whole
    inside = pl.col("episode").is_between(*episode_range)
    per_run = whole.per_run.filter(inside) if whole.per_run.height else whole.per_run
    cuts = whole.cuts.filter(inside) if whole.cuts.height else whole.cuts
    flagged = (per_run.filter(pl.col("run_id").is_in(cuts["run_id"].unique().implode())) if cuts.height
               else pl.DataFrame())
    return Curves(whole.curves.filter(inside), per_run, flagged, cuts if cuts.height else pl.DataFrame(),
                  whole.n_boot, whole.bad)


@dataclass
class Lines:
    """What a centre does not change, for ``whole_curves``: the episode rows the statistics resample
    (``frame``: run_id, episode, the value, the group label, cumulative ``steps`` and ``wall``; None
    when nothing was read or the tables lack the value), every
    run's own line (``per_run``, with its smoothed copies), the cut episodes, the groups' mean x on
    the steps and wall-time axes (``mean_x``) and the runs that could not be read."""

    frame: pl.DataFrame | None
    per_run: pl.DataFrame
    cuts: pl.DataFrame
    mean_x: pl.DataFrame
    bad: dict


# The curves are shared, not copied: st.cache_resource hands every session the same frames (none of
# them is ever changed in place), where st.cache_data pickles a result when it is stored and unpickles
# it on every use (~15% of a new grouping's time over 480 runs, and again at every rerun).
@st.cache_resource(max_entries=16, show_spinner=False)
def run_lines(k: StoreKey, labels: tuple[tuple[str, str], ...], value: str, label: str,
              stopped: frozenset[str] = frozenset()) -> Lines:
    """The part of ``whole_curves`` a centre (mean, median, IQM) does not change, cached on its own:
    a change of the centre computes the bands only."""
    run_ids = tuple(r for r, _ in labels)
    frame, bad = episodes(k, run_ids, ("length", "success", "reached_goal", "wall_time_s", value))
    if frame.height == 0 or value not in frame.columns:
        return Lines(None, pl.DataFrame(), pl.DataFrame(), pl.DataFrame(), bad)
    groups = pl.DataFrame({"run_id": [r for r, _ in labels], label: [g for _, g in labels]})
    wall = pl.col("wall_time_s") if "wall_time_s" in frame.columns else pl.lit(None, pl.Float64)
    frame = (frame.join(groups, on="run_id", how="inner").sort("run_id", "episode")
             .with_columns(pl.col("length").cast(pl.Int64).cum_sum().over("run_id").alias("steps"),
                           wall.cast(pl.Float64).cum_sum().over("run_id").alias("wall"))
             .filter(pl.col(value).is_not_null()))
    per_run = []
    parts = frame.partition_by(label, as_dict=True)
    for g in sorted(frame[label].unique().to_list()):
        m, eps, runs = stats.run_matrix(parts[(g,)], value, stats.PAD_NONE, 1)
        if not runs:
            continue
        rr, ee = np.nonzero(~np.isnan(m))
        per_run.append(pl.DataFrame({label: [g] * len(rr), "run_id": np.array(runs)[rr],
                                     "episode": eps[ee].astype(np.int64), "value": m[rr, ee]}))
    per_run_frame = (pl.concat(per_run).join(frame.select("run_id", pl.col("episode").cast(pl.Int64), "steps", "wall"),
                                             on=["run_id", "episode"], how="left") if per_run else pl.DataFrame())
    cuts = pl.DataFrame()
    if "reached_goal" in frame.columns and per_run_frame.height:
        last = pl.col("episode") == pl.col("episode").max().over("run_id")
        cut = frame.filter(~pl.col("reached_goal").fill_null(True) & ~(pl.col("run_id").is_in(list(stopped)) & last))
        cut_runs = cut["run_id"].unique().to_list()
        if cut_runs:
            cuts = cut.select(label, "run_id", pl.col("episode").cast(pl.Int64)).join(
                per_run_frame.select("run_id", "episode", "value", "steps", "wall"), on=["run_id", "episode"],
                how="inner")
    per_run_frame = with_smoothings(per_run_frame, [label, "run_id"]) if per_run_frame.height else per_run_frame
    return Lines(frame, per_run_frame, cuts, group_mean_x(frame, label), bad)


@st.cache_resource(max_entries=64, show_spinner=False)
def whole_curves(k: StoreKey, labels: tuple[tuple[str, str], ...], value: str, estimator: str, label: str,
                 converged: frozenset[str] | None = None, stopped: frozenset[str] = frozenset()) -> Curves:
    """``group_curves`` over every episode (cached: what a change of the episode range reuses); what
    the centre does not change comes from ``run_lines``."""
    lines = run_lines(k, labels, value, label, stopped)
    frame = lines.frame
    if frame is None:    # nothing read, or not this value
        empty = pl.DataFrame(schema={label: pl.String, "episode": pl.Int64, "center": pl.Float64,
                                     "lo": pl.Float64, "hi": pl.Float64, "n_runs": pl.Int64, "steps": pl.Float64})
        return Curves(empty, pl.DataFrame(), pl.DataFrame(), pl.DataFrame(), 0, lines.bad)
    n_boot = resamples_for(estimator, frame["run_id"].n_unique(), int(frame["episode"].max()) + 1)
    curves = stats.group_curves_fast(frame, label, value=value, estimator=estimator,
                                     n_boot=n_boot, pad_runs=converged)
    one_run = pl.col("n_runs") <= 1          # no band over one run: its CI is not a CI
    curves = curves.join(lines.mean_x, on=[label, "episode"], how="left").with_columns(
        pl.when(~one_run).then(pl.col(c)).alias(c) for c in ("lo", "hi"))
    curves = with_smoothings(curves, [label])
    per_run_frame, cuts = lines.per_run, lines.cuts
    flagged = (per_run_frame.filter(pl.col("run_id").is_in(cuts["run_id"].unique().implode())) if cuts.height
               else pl.DataFrame())
    return Curves(curves, per_run_frame, flagged, cuts, n_boot, lines.bad)


@st.cache_data(max_entries=64, show_spinner=False)
def summary(k: StoreKey, labels: tuple[tuple[str, str], ...], facts: tuple[tuple, ...], label: str) -> pl.DataFrame:
    """``tirl_report.registry.group_summary`` per group: total steps, episodes to convergence, final
    success, each "mean [95% CI]" or why there is none. ``facts``: per run of ``labels`` (converged,
    outcome, person), what says why a value is undefined ("fixed 240 episodes", "stopped by you")."""
    frame, _ = episodes(k, tuple(r for r, _ in labels), ("length", "success", "reached_goal"))
    if frame.height == 0:
        return pl.DataFrame()
    runs = pl.DataFrame({"run_id": [r for r, _ in labels], label: [g for _, g in labels],
                         "converged": [f[0] for f in facts], "outcome": [f[1] for f in facts],
                         "person": [f[2] for f in facts]},
                        schema_overrides={"converged": pl.Boolean, "outcome": pl.String, "person": pl.Boolean})
    per_run = (metrics.episode_measures(frame).rename({"total_steps_episodes": "total_steps"})
               .join(runs, on="run_id", how="inner"))
    return registry.group_summary(per_run.with_columns(metrics.episodes_to_convergence(per_run)), label)


# Every display control makes Vega recompute and redraw whatever the chart holds: by default it holds
# the group curves (a few thousand points) and, over at most this many runs, every run's own line;
# over more, the per-seed lines (and the dashed lines of runs with cut episodes) are sent on request
# (measured over 480 runs: with their lines each display control took 2.5-4 s in Chromium).
SEED_LINES_RUNS = 40
MAX_CUT_MARKS = 2000     # an x per cut episode; past this many the marks are left out (the caption says so)


def cut_marks(cuts: pl.DataFrame) -> pl.DataFrame | None:
    """The cut marks a Compare chart draws, the page's and the exports' alike: every cut episode, or
    none when there are more than ``MAX_CUT_MARKS`` (or none at all)."""
    return cuts if 0 < cuts.height <= MAX_CUT_MARKS else None


def thin_for_display(frame: pl.DataFrame, by: list[str], max_points: int, keep: tuple[int, ...] = ()) -> tuple[pl.DataFrame, int]:
    """Every k-th episode of each line when the chart would draw more than ``max_points`` points
    (the browser's Vega render grows with them), keeping each line's last episode and ``keep``.
    Statistics are computed on every episode before this; only the drawing is thinned (as W&B
    samples long lines). Returns the frame and k."""
    if frame.height <= max_points:
        return frame, 1
    k = -(-frame.height // max_points)
    last = pl.col("episode") == pl.col("episode").max().over(by)
    return frame.filter((pl.col("episode") % k == 0) | last | pl.col("episode").is_in(list(keep))), k


CHART_DATA = "compare_curves"   # the chart's tables are sent by this name and their key (curves.table_name)


# The cached spec is composed for two stand-in series (tokens, with stand-in colours), the look's free
# texts and its panels' titles as tokens; each use puts back the real series (a scale's domain and
# range, a tooltip per series in the crosshair), their colours and dashes, the texts, and the legend
# under the chart when the labels are long (``curves.legend_under``). A change of the grouping, the
# centre (the title says it) or the value (the y title) then keeps the composed chart: composing it is
# Altair's ~1 s, measured over 480 runs.
TEXT_TOKENS = {"title": "\x00title\x00", "y_title": "\x00y_title\x00", "legend_title": "\x00legend_title\x00"}
STAND_INS = tuple(f"\x00series{i}\x00" for i in range(2))    # no Vega-Lite path character: field = name
COLOR_TOKENS = tuple(f"\x00color{i}\x00" for i in range(2))


def panel_tokens(n_panels: int) -> tuple[str, ...]:
    """The stand-ins of ``n_panels`` panel titles in a composed spec."""
    return tuple(f"\x00panel{i}\x00" for i in range(n_panels))


def chart_spec(group: str, series: tuple[str, ...], kinds: tuple[str, ...], n_runs: bool, panels: tuple[str, ...],
               look: dict) -> dict:
    """``curves_spec`` over the tables named after ``CHART_DATA`` (``curves.named_tables``), one panel
    per entry of ``panels`` (its title), as a Vega-Lite dict. What Altair composes depends on the
    kinds of rows, the number of panels and the look, not on the values: the composed spec is cached
    with stand-ins for the series, their colours, the look's texts and the panels' titles (above),
    and a rerun that changes the values (a centre, an episode range, a grouping) only puts them back."""
    palette = series_palette(series, look.get("colors"))   # as curves_spec colours them
    tokens, stand_in_look = _stand_ins(look)
    texts = {token: str(look[name]) for name, token in tokens.items()}
    texts.update(zip(panel_tokens(len(panels)), panels))
    if series:
        composed = _composed_spec(group, STAND_INS, kinds, n_runs, panel_tokens(len(panels)), stand_in_look)
        spec = _put_back(composed, _Fill(STAND_INS, tuple(series), palette, repeat_dashes(palette), texts,
                                         legend_under(series)))
        if "\\u0000" not in json.dumps(spec):
            return spec
    # no series, or a token the fill did not reach (a chart this fill does not know): composed as it is
    return _put_back(_composed_spec(group, series, kinds, n_runs, panel_tokens(len(panels)), {**look, **tokens}),
                     _Fill((), (), [], [], texts, False))


def _stand_ins(look: dict) -> tuple[dict[str, str], dict]:
    """The look's free texts as tokens (an empty one stays) and the look ``_composed_spec`` is asked
    for: those tokens and the stand-in series' stand-in colours."""
    tokens = {name: token for name, token in TEXT_TOKENS.items() if look.get(name)}
    return tokens, {**look, **tokens, "colors": dict(zip(STAND_INS, COLOR_TOKENS))}


@dataclass
class _Fill:
    stand_ins: tuple[str, ...]
    series: tuple[str, ...]
    palette: list[str]
    dashes: list[list[int]]
    texts: dict[str, str]
    legend_under: bool


def _put_back(node, fill: _Fill):
    """``node`` (a composed spec's dicts, lists and strings) with the real series, colours, dashes and
    texts in place of the stand-ins."""
    if isinstance(node, str):
        for token, text in fill.texts.items():
            if token in node:
                node = node.replace(token, text)
        return node
    if isinstance(node, dict):
        out = {key: _put_back(value, fill) for key, value in node.items()}
        legend = node.get("legend")
        if fill.legend_under and isinstance(legend, dict) and legend.items() >= LEGEND_RIGHT.items():
            out["legend"] = dict(sorted({**out["legend"], **LEGEND_UNDER}.items()))   # Altair's key order
        if fill.stand_ins and node.get("domain") == list(fill.stand_ins):       # a series scale
            out["domain"] = list(fill.series)
            if node.get("range") == list(COLOR_TOKENS[:len(fill.stand_ins)]):
                out["range"] = list(fill.palette)
            elif node.get("range") == repeat_dashes(list(COLOR_TOKENS[:len(fill.stand_ins)])):
                out["range"] = [list(d) for d in fill.dashes]
        return out
    if isinstance(node, list):
        out = []
        for item in node:
            if fill.stand_ins and isinstance(item, dict) and item.get("title") in fill.stand_ins \
                    and item.get("field") == item["title"]:                     # the crosshair's tooltip per series
                if item["title"] == fill.stand_ins[0]:
                    out.extend({**item, "field": series_field(s), "title": s} for s in fill.series)
                continue
            out.append(_put_back(item, fill))
        return out
    return node


def compose_ahead(group: str, kinds: tuple[str, ...], n_runs: bool, n_panels: int, look: dict) -> threading.Thread:
    """Compose, in a thread of its own, the spec ``chart_spec`` will ask for with this layout (the
    other one of the page: ``n_panels`` panels, one per experiment, or one chart), so that the control
    that switches to it finds it composed; at most once per server for each layout (``_composed_spec``
    is cached)."""
    args = (group, STAND_INS, kinds, n_runs, panel_tokens(n_panels), _stand_ins(look)[1])
    thread = threading.Thread(target=_composed_spec, args=args, name="tirl-compose-ahead", daemon=True)
    thread.start()
    return thread


@st.cache_data(max_entries=32, show_spinner=False)
def _composed_spec(group: str, series: tuple[str, ...], kinds: tuple[str, ...], n_runs: bool, panels: tuple[str, ...],
                   look: dict) -> dict:
    chart = curves_spec(named_tables(CHART_DATA, kinds, len(panels)), group, list(series), kinds, n_runs=n_runs,
                        panels=panels, **look)
    return chart.to_dict(validate=False)
