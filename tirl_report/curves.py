"""The curves chart (Fig 4 and the dashboard's Compare): a center line and 95% band per group over
episodes, environment steps or wall time, with per-run lines, the runs that had cut episodes, a swap
rule, and for the dashboard a legend that isolates a group, a crosshair over every group and a brush
strip that zooms the x axis. Shared by the report (a static figure) and the dashboard.

What only changes the drawing is a Vega-Lite parameter evaluated in the browser over data sent once:
log or linear y, the smoothing of the drawn lines (moving means and EMAs, ``SMOOTHINGS``), the x
axis (episodes, steps with an optional log scale, wall time), per-seed lines, the band and the cut
runs. With ``controls`` they are bound to inputs under the chart (no server round trip); without,
they are constants (the report's figures, the exports). Vega scale types cannot follow a parameter,
so a log axis is a linear one over log10 of the values, its ticks chosen by the decades in view
(``LOG_BANDS``).
"""

from __future__ import annotations

import math
import re

import altair as alt
import polars as pl

from tirl_core.spec.records import group_color

SWAP_COLOR = "#444444"
alt.data_transformers.disable_max_rows()  # curves and per-run lines: a few thousand points

CUT_SHAPE = "M-1,-1L1,1M1,-1L-1,1"   # an x: an episode cut at the step limit
X_AXES = {"episode": "episode", "steps": "environment steps", "wall": "wall time (s)"}
# Smoothing of the drawn lines (the statistics and the CSV are not smoothed): a trailing moving mean
# over k episodes, or an exponential moving average with weight b on the past (bias-corrected).
SMOOTHINGS = {"off": "off", "mean5": "moving mean, 5 episodes", "mean11": "moving mean, 11 episodes",
              "mean25": "moving mean, 25 episodes", "ema0.6": "EMA 0.6", "ema0.9": "EMA 0.9", "ema0.97": "EMA 0.97"}
SMOOTHED = ("center", "lo", "hi", "value")   # the columns that get a smoothed copy per smoothing
SIGNIFICANT = 6                               # digits kept of the drawn numbers (the data sent once)
LEGEND_RIGHT_CHARS = 24                       # longer legend labels: the legend goes under the chart
LEGEND_RIGHT = {"labelLimit": 360, "orient": "right"}                        # the legend beside the chart
LEGEND_UNDER = {"labelLimit": 0, "orient": "bottom", "direction": "vertical"}  # and under it (long labels)


def smoothing_expr(name: str, column: str) -> pl.Expr:
    """``column`` smoothed by the smoothing ``name`` along each line (rows in drawing order)."""
    col = pl.col(column).cast(pl.Float64)
    if name.startswith("mean"):
        return col.rolling_mean(int(name.removeprefix("mean")), min_samples=1)
    return col.ewm_mean(alpha=1.0 - float(name.removeprefix("ema")), adjust=True, ignore_nulls=True)


def with_smoothings(frame: pl.DataFrame, line: list[str], order: str = "episode") -> pl.DataFrame:
    """``frame`` with ``{column}__{smoothing}`` for each of ``SMOOTHED`` it has and each smoothing but
    "off", computed per line (``line``: the columns that identify one line) in ``order``."""
    cols = [c for c in SMOOTHED if c in frame.columns]
    if frame.height == 0 or not cols:
        return frame
    frame = frame.sort(*line, order)
    extra = [smoothing_expr(name, c).over(line).round_sig_figs(SIGNIFICANT).alias(f"{c}__{name}")
             for name in SMOOTHINGS if name != "off" for c in cols]
    return frame.with_columns(extra)


def _pick(column: str) -> str:
    """The Vega expression of ``column`` under the chosen smoothing: a look-up of the column the
    expression parameter ``col_{column}`` names (``DERIVED``)."""
    return f"datum[col_{column}]"


def _log_y(expr: str) -> str:
    return f"(logy ? ({expr} > 0 ? log({expr}) / LN10 : null) : {expr})"


def _number(value: str, digits: int | None = None) -> str:
    """A label of ``value``: SI-prefixed from 1000 (``1k``), to ``digits`` significant digits if given."""
    precision = f".{digits}" if digits else ""
    return f"(abs({value}) >= 1000 ? format({value}, '{precision}~s') : format({value}, '{precision}~g'))"


WHOLE = "abs(datum.value - round(datum.value)) < 1e-9"   # a tick at a whole number (an episode, a decade)

# A log axis is a linear one over log10, so its ticks are chosen here, by the decades in view (a zoom,
# or an episode range, can leave less than one, where decade labels alone left the axis bare): over
# LOG_WIDE decades or more Vega's ticks with the decades labelled; below, the mantissas of the
# LOG_BANDS band the view falls in, each labelled; a sliver, Vega's ticks, each labelled.
LOG_WIDE = 2.0
LOG_BANDS = ((0.6, LOG_WIDE, (1, 2, 5)), (0.2, 0.6, (1, 2, 3, 4, 5, 6, 7, 8)))   # decades in view: from, to, mantissas
LOG_DECADES = range(-4, 11)   # 1e-4 .. 1e10: trust and rates, steps and wall times


def log_ticks_param(mantissas: tuple[int, ...]) -> str:
    """The expression parameter (``DERIVED``) that holds the log10 of ``mantissas`` x 10^k, every k of LOG_DECADES."""
    return "log_ticks_" + "".join(map(str, mantissas))


def _log_ticks(mantissas: tuple[int, ...]) -> str:
    return "[" + ", ".join(f"{math.log10(m) + k:.6f}" for k in LOG_DECADES for m in mantissas) + "]"


def _decades_in_view(scale: str) -> str:
    return f"abs(domain('{scale}')[1] - domain('{scale}')[0])"


def _log_label(on: str, scale: str) -> str:
    """Axis labels of an axis drawn on ``scale``, log10 while ``on``: 10^k at whole k, and under
    LOG_WIDE decades in view every tick's value (3 digits); the value itself on a linear axis."""
    return (f"{on} ? ({WHOLE} ? {_number('pow(10, round(datum.value))')} : "
            f"({_decades_in_view(scale)} < {LOG_WIDE} ? {_number('pow(10, datum.value)', 3)} : '')) : "
            f"{_number('datum.value')}")


def _log_values(on: str, scale: str) -> alt.ExprRef:
    """The tick values of an axis drawn on ``scale`` while ``on`` (log10): ``LOG_BANDS``'s mantissas
    by the decades in view, else (null) Vega's own ticks."""
    span = _decades_in_view(scale)
    expr = "null"
    for least, below, mantissas in LOG_BANDS:
        expr = f"({on} && {span} >= {least} && {span} < {below} ? {log_ticks_param(mantissas)} : {expr})"
    return alt.ExprRef(expr)


# The display parameters and the label of each one's input under the chart (a page that lists the
# inputs takes their labels from here).
INPUTS = {"logy": "log y", "smooth": "smoothing", "xaxis": "x axis", "logx": "log x (steps)",
          "seeds": "per-seed lines", "band": "95% band", "cuts": "runs with cut episodes"}


def params(*, log_y: bool, x: str, smooth: str, per_seed: bool, band: bool, cuts: bool, log_x: bool,
           controls: bool, unbound: tuple[str, ...] = ()) -> list:
    """The chart's display parameters; with ``controls`` each bound to an input under the chart but
    those named in ``unbound`` (an input for what the chart was sent without would do nothing)."""
    def bound(name: str, binding=None):
        if not controls or name in unbound:
            return alt.Undefined
        return binding or alt.binding_checkbox(name=INPUTS[name] + " ")
    return [
        alt.param(name="logy", value=log_y, bind=bound("logy")),
        alt.param(name="smooth", value=smooth, bind=bound("smooth", alt.binding_select(
            options=list(SMOOTHINGS), labels=list(SMOOTHINGS.values()), name=INPUTS["smooth"] + " "))),
        alt.param(name="xaxis", value=x, bind=bound("xaxis", alt.binding_radio(
            options=list(X_AXES), labels=list(X_AXES.values()), name=INPUTS["xaxis"] + " "))),
        alt.param(name="logx", value=log_x, bind=bound("logx")),
        alt.param(name="seeds", value=per_seed, bind=bound("seeds")),
        alt.param(name="band", value=band, bind=bound("band")),
        alt.param(name="cuts", value=cuts, bind=bound("cuts")),
    ]


# What the display parameters mean for a row, computed once per change as expression parameters
# (after ``params``, which they read): the columns of the x axis and of each smoothed value, and the
# tick values of a log axis (``LOG_BANDS``, sent once rather than in every axis of every panel). A row's
# own expressions then only look a column up: Streamlit draws Vega with its CSP-safe expression
# interpreter, which walks an expression's tree for every row of every layer (measured over 480
# runs: the nested choices per row were most of a display control's 1.5-2 s).
DERIVED = {"xcol": "xaxis == 'steps' ? 'x_steps' : xaxis == 'wall' ? 'x_wall' : 'x_episode'",
           "xlog": "xaxis == 'steps' && logx",
           **{f"col_{c}": f"smooth == 'off' ? '{c}' : '{c}__' + smooth" for c in SMOOTHED},
           **{log_ticks_param(mantissas): _log_ticks(mantissas) for _, _, mantissas in LOG_BANDS}}
# x of each drawn point on the chosen axis: the episode; per group the mean over its runs of the
# cumulative steps / engine seconds at the end of the episode (per run: its own). X_EXPR reads X_VALUE
# from the row (``x_shown``), computed first.
X_VALUE = "datum[xcol]"
X_EXPR = "(xlog ? (datum.x_shown >= 1 ? log(datum.x_shown) / LN10 : null) : datum.x_shown)"
X_LOG = "xlog"
X_TITLE = ("xaxis == 'steps' ? (logx ? 'environment steps (log; group mean of the cumulative steps)' : "
           "'environment steps (group mean of the cumulative steps)') : xaxis == 'wall' ? "
           "'wall time, s (group mean of the cumulative engine time)' : 'episode'")


def axis_x(field: str, title: str | None = None) -> alt.Axis:
    """x labels that never run into each other ("100102"): thinned when they would overlap."""
    return alt.Axis(title=title if title is not None else X_AXES.get(field, field),
                    format="~s" if field == "steps" else "d", labelOverlap="greedy", labelSeparation=6,
                    labelFlush=True, tickMinStep=1)


def derived_params() -> list:
    """``DERIVED`` as Vega-Lite expression parameters."""
    return [alt.param(name=name, expr=expr) for name, expr in DERIVED.items()]


# The y fields a layer draws, by the value they show: y on the drawn scale of each ``SMOOTHED`` value.
Y_OF = {"center": "yc", "lo": "ylo", "hi": "yhi", "value": "yv"}


def _values(chart, ys: tuple[str, ...] = (), brush=None):
    """``chart``'s rows with the values its layer draws: x on the chosen axis (``x_shown``, and ``xv``
    on its drawn scale), and for each of ``ys`` (``SMOOTHED`` names) the value under the chosen
    smoothing (``{y}_shown``) and its y on the drawn scale (``Y_OF``); then the rows in the ``brush``'s
    x range (the zoom). A display control makes Vega's interpreter walk each expression once per row,
    so each layer computes them for its own table and only the values it draws: over 480 runs the
    per-seed lines' rows are most of the chart, and they need x and one value."""
    chart = chart.transform_calculate(x_shown=X_VALUE).transform_calculate(xv=X_EXPR)
    if ys:
        chart = (chart.transform_calculate(**{f"{y}_shown": _pick(y) for y in ys})
                 .transform_calculate(**{Y_OF[y]: _log_y(f"datum.{y}_shown") for y in ys}))
    return chart.transform_filter(brush) if brush is not None else chart


def _display_axis_x(title, scale: str) -> alt.Axis:
    """The x axis (episodes, or steps / wall time, log or not) of a chart drawn on the x scale ``scale``."""
    # an episode axis zoomed in labels whole episodes only (no "2.5")
    labels = f"xaxis == 'episode' ? ({WHOLE} ? format(datum.value, 'd') : '') : ({_log_label(X_LOG, scale)})"
    return alt.Axis(title=title, labelOverlap="greedy", labelSeparation=6, labelFlush=True, labelExpr=labels,
                    values=_log_values(X_LOG, scale))


def _axis_y(title: str, scale: str) -> alt.Axis:
    return alt.Axis(title=title, labelOverlap="greedy", labelExpr=_log_label("logy", scale),
                    values=_log_values("logy", scale))


STRIP_VIEW = "curves_strip"   # the zoom strip's view (Vega-Lite names its scales after it)


def scale_names(overview: bool) -> dict[str, str]:
    """The Vega scale names of the main chart's x and y, as Vega-Lite names them: the root's (``x``,
    ``y``), or under a zoom strip the first of the vertical concat's (``concat_0_x``); the panels share
    theirs, so it is theirs too. The axes read their domains by these names (``tests`` compile the
    chart to Vega and check they exist)."""
    prefix = "concat_0_" if overview else ""
    return {"x": f"{prefix}x", "y": f"{prefix}y", "strip_x": f"{STRIP_VIEW}_x"}


CHART_KINDS = ("curve", "run", "flagged", "cut", "swap")   # what a row of the chart's table draws
# The crosshair is a rule per x that a curve has, found by the pointer through a Voronoi diagram of
# them, both redrawn at every display change: at most this many x per curve (rows flagged ``anchor``).
CROSSHAIR_POINTS = 60


def chart_frame(curves: pl.DataFrame, group: str, *, per_run: pl.DataFrame | None = None,
                flagged: pl.DataFrame | None = None, cuts: pl.DataFrame | None = None, facet: str | None = None,
                swap_rows: dict[str | None, int] | None = None) -> pl.DataFrame:
    """The one table every layer of the curves chart reads: a row per drawn point, ``kind`` (one of
    ``CHART_KINDS``) says which layer draws it; series, x on each axis (x_episode, x_steps, x_wall),
    the panel (``facet``), run_id, n_runs and the values with their smoothed copies. ``swap_rows``:
    panel (None without panels) -> the episode of its swap rule. The inputs as in ``curves_chart``."""
    def part(frame: pl.DataFrame | None, kind: str) -> pl.DataFrame | None:
        if frame is None or frame.height == 0:
            return None
        cols = [pl.col(group).cast(pl.Utf8).alias("series"), pl.col("episode").cast(pl.Float64).alias("x_episode"),
                pl.lit(kind).alias("kind")]
        for axis, source in (("x_steps", "steps"), ("x_wall", "wall")):
            cols.append(pl.col(source).cast(pl.Float64).alias(axis) if source in frame.columns
                        else pl.lit(None, pl.Float64).alias(axis))
        if facet:
            cols.append(pl.col(facet).cast(pl.Utf8).alias("facet"))
        keep = [c for c in frame.columns if c in ("n_runs", "run_id") or c.split("__")[0] in SMOOTHED]
        drawn = frame.select(*cols, *keep)
        # the data is sent once as text: digits past what a pixel or a tooltip shows only cost bytes
        return drawn.with_columns(pl.col(c).round_sig_figs(SIGNIFICANT) for c, t in drawn.schema.items()
                                  if t.is_float() and c != "x_episode")

    parts = [part(curves, "curve"), part(per_run, "run"), part(flagged, "flagged"), part(cuts, "cut")]
    if parts[0] is not None:   # the crosshair's anchors: every k-th episode of a curve (and its last)
        k = -(-parts[0].group_by("series", "facet" if facet else pl.lit(0)).len()["len"].max() // CROSSHAIR_POINTS)
        order = pl.col("x_episode").rank("ordinal").over("series", *(["facet"] if facet else [])) - 1
        last = pl.col("x_episode") == pl.col("x_episode").max().over("series", *(["facet"] if facet else []))
        parts[0] = parts[0].with_columns(((order % k == 0) | last).alias("anchor"))
    # The swap rule: one row per panel that has one (a datum rule would be drawn once per data row);
    # an episode, so drawn on the episode axis only. ``x_mid``: the middle of the curves' episodes
    # (the panels share the axis), the side of the rule its label is written on when nothing is zoomed.
    if swap_rows:
        episodes = parts[0]["x_episode"] if parts[0] is not None else pl.Series([float(e) for e in swap_rows.values()])
        parts.append(pl.DataFrame({"kind": ["swap"] * len(swap_rows), "facet": list(swap_rows),
                                   "x_episode": [float(e) for e in swap_rows.values()],
                                   "x_mid": [(episodes.min() + episodes.max()) / 2] * len(swap_rows),
                                   "run_id": [f"teacher swap (episode {e})" for e in swap_rows.values()]},
                                  schema={"kind": pl.String, "facet": pl.String, "x_episode": pl.Float64,
                                          "x_mid": pl.Float64, "run_id": pl.String}))
    return pl.concat([p for p in parts if p is not None], how="diagonal_relaxed")


def chart_kinds(frame: pl.DataFrame) -> tuple[str, ...]:
    """The kinds of rows a chart table holds (the layers ``curves_spec`` draws), in ``CHART_KINDS`` order."""
    held = set(frame["kind"].unique().to_list()) if frame.height else set()
    return tuple(k for k in CHART_KINDS if k in held)


# The tables the chart reads: one per kind of row (and per panel), each with only its kind's columns.
# Vega copies every row a layer reads before its first transform that sets a field (a Relay, so that
# the layer's values do not write into the table the other layers read), and a display control makes
# its interpreter walk every such field of every row again: a layer that filtered one shared table
# copied all of it and computed its values for all of it (over 480 runs, most of the time of a first
# draw and of a display control with the per-seed lines). Panels are charts side by side, not
# Vega-Lite's facet, which partitions one table of its own.
KEPT_EMPTY = ("series", "x_episode", "x_steps", "x_wall")   # kept in a kind's table even when empty
STRIP_COLUMNS = (*KEPT_EMPTY, "center", "anchor", "facet")   # what the zoom strip reads of the curves


def chart_tables(frame: pl.DataFrame, panels: tuple[str, ...] = (),
                 kinds: tuple[str, ...] | None = None) -> dict[str, pl.DataFrame]:
    """``frame`` (a ``chart_frame`` table) as the tables ``curves_spec`` reads, by ``table_keys``:
    the rows of each kind (``curve`` always, the others ``kinds``, by default those it holds) and,
    with ``panels`` (values of its ``facet`` column, in the order drawn), of each panel, without the
    columns they leave empty. With panels, ``curve`` is what the zoom strip under them draws: every
    panel's crosshair anchors (``STRIP_COLUMNS``)."""
    def part(rows: pl.DataFrame) -> pl.DataFrame:
        return rows.select(c for c in rows.columns if c in KEPT_EMPTY or rows[c].null_count() < rows.height)
    kinds = chart_kinds(frame) if kinds is None else kinds
    of_kind = {kind: frame.filter(pl.col("kind") == kind) if frame.height else frame
               for kind in table_keys(kinds)}
    if not panels:
        return {kind: part(rows) for kind, rows in of_kind.items()}
    curves = of_kind["curve"]
    out = {"curve": curves.filter("anchor").select(STRIP_COLUMNS) if "anchor" in curves.columns else part(curves)}
    for kind, rows in of_kind.items():
        for i, panel in enumerate(panels):
            out[panel_key(kind, i)] = part(rows.filter(pl.col("facet") == panel) if rows.height else rows)
    return out


def table_keys(kinds: tuple[str, ...], n_panels: int = 0) -> tuple[str, ...]:
    """The keys of the tables a chart of ``kinds`` reads (``chart_tables``) over ``n_panels`` panels."""
    of_kinds = ("curve",) + tuple(k for k in kinds if k != "curve")
    if not n_panels:
        return of_kinds
    return ("curve",) + tuple(panel_key(kind, i) for kind in of_kinds for i in range(n_panels))


def panel_key(kind: str, panel: int) -> str:
    """The key of the table of ``kind``'s rows in the ``panel``-th panel."""
    return f"{kind}_p{panel}"


def named_tables(name: str, kinds: tuple[str, ...], n_panels: int = 0) -> dict[str, alt.NamedData]:
    """The chart's tables as data sent beside the spec: each key -> the dataset ``table_name``."""
    return {key: alt.NamedData(name=table_name(name, key)) for key in table_keys(kinds, n_panels)}


def table_name(name: str, key: str) -> str:
    """The name of the dataset that holds the chart's table ``key`` (a page sends them by it)."""
    return f"{name}_{key}"


def curves_chart(curves: pl.DataFrame, group: str, *, swap_episode: int | None = None,
                 per_run: pl.DataFrame | None = None, facet: str | None = None, flagged: pl.DataFrame | None = None,
                 cuts: pl.DataFrame | None = None, panel_swaps: dict[str, int] | None = None,
                 **look) -> alt.Chart:
    """Center line and 95% band per group (Fig 4); optional per-run lines, cut runs and swap rule.

    ``curves``: columns group, episode, center, lo, hi (tirl_report.stats.group_curves), optional
    n_runs, steps, wall (the x of the other axes), ``facet`` and smoothed copies (``with_smoothings``).
    ``per_run`` / ``flagged``: group, run_id, episode, value (thin lines, one per seed; ``flagged``
    dashed: runs with cut episodes); ``cuts``: group, run_id, episode, value (an x mark per cut
    episode). ``facet``: one panel per value of that column; ``panel_swaps``: panel -> swap episode
    (a swap rule only in the panels that have one). ``look``: ``curves_spec``'s options.
    The tables and the spec are apart so that a page can build the spec once (it depends on the
    series, the kinds of rows and the panels, not on the values) and send the tables beside it.
    """
    swap_rows = (panel_swaps or {}) if facet else ({None: swap_episode} if swap_episode is not None else {})
    frame = chart_frame(curves, group, per_run=per_run, flagged=flagged, cuts=cuts, facet=facet, swap_rows=swap_rows)
    series = curves[group].cast(pl.Utf8).unique(maintain_order=True).to_list()
    panels = chart_panels(frame)
    return curves_spec(chart_tables(frame, panels), group, series, chart_kinds(frame),
                       n_runs="n_runs" in curves.columns, panels=panels, **look)


def chart_panels(frame: pl.DataFrame) -> tuple[str, ...]:
    """The panels of a ``chart_frame`` table (its ``facet`` values, in the order its curves have
    them); none when it has no panels."""
    if "facet" not in frame.columns or frame.height == 0:
        return ()
    return tuple(v for v in frame.filter(pl.col("kind") == "curve")["facet"].unique(maintain_order=True).to_list()
                 if v is not None)


def curves_spec(source, group: str, series: list[str], kinds: tuple[str, ...], *, n_runs: bool = False,
                panels: tuple[str, ...] = (), title: str = "", log_y: bool = True,
                y_title: str = "steps to complete the episode", width: int = 520, height: int = 300,
                x: str = "episode", interactive: bool = False, overview: bool = False, columns: int = 2,
                legend_title: str | None = None, colors: dict[str, str] | None = None, controls: bool = False,
                smooth: str = "off", per_seed: bool = True, band: bool = True, show_cuts: bool = True,
                log_x: bool = False, unbound: tuple[str, ...] = ()) -> alt.Chart:
    """The curves chart over ``source`` (``chart_tables``, or ``named_tables`` of them sent beside
    the spec): ``series`` in legend order, the layers of ``kinds`` (``chart_kinds``), the runs
    per point in the tooltip (``n_runs``), one panel per entry of ``panels`` (its title), ``columns``
    a row, on shared axes. ``colors``: series -> colour (the group's ``records.group_color`` of its
    key, when the series is not the key: a legend entry with its run count); a series not in it is
    coloured by its own text.
    The display (``log_y``, ``x``, ``smooth``, ``per_seed``, ``band``, ``show_cuts``, ``log_x``) is
    the parameters' initial state; ``controls`` binds them to inputs (all but ``unbound``).
    ``interactive``: a click on a legend entry isolates its group, a vertical crosshair shows every
    group's value at the pointer. ``overview``: a small chart below; brushing it zooms the main one
    on that x range.
    """
    palette = series_palette(series, colors)
    dashes = repeat_dashes(palette)
    title_of_legend = legend_title or group
    legend = alt.Legend(symbolType="stroke", symbolOpacity=1.0, symbolStrokeWidth=3, title=title_of_legend,
                        **(LEGEND_UNDER if legend_under(series) else LEGEND_RIGHT))
    color = alt.Color("series:N", scale=alt.Scale(domain=series, range=palette), legend=legend, title=title_of_legend)
    dash = alt.StrokeDash("series:N", scale=alt.Scale(domain=series, range=dashes), legend=None)
    y_scale = alt.Scale(zero=False)
    x_title = None if controls else _static_x_title(x, log_x)     # with controls: a text that follows the axis
    scales = scale_names(overview)
    xenc = alt.X("xv:Q", axis=_display_axis_x(x_title, scales["x"]), scale=alt.Scale(zero=False, nice=False))
    pick = alt.selection_point(fields=["series"], bind="legend", name="pick") if interactive else None
    brush = alt.selection_interval(encodings=["x"], name="brush") if overview else None
    hover = (alt.selection_point(fields=["xv"], nearest=True, on="pointerover", clear="pointerout", empty=False,
                                 name="hover") if interactive and series else None)
    shown_when = {"curve": "true", "run": "seeds", "flagged": "cuts", "cut": "cuts", "swap": "xaxis == 'episode'"}
    panel_width = width // columns if panels else width

    def shown(on: float, off: float):
        return alt.condition(pick, alt.value(on), alt.value(off)) if pick is not None else alt.value(on)

    def drawn(table, name: str) -> alt.LayerChart:
        """One chart's layers over its tables (``table``: kind -> data), named ``name(role)``."""
        def of(kind: str, ys: tuple[str, ...] = (), *, band_only: bool = False, where: str = "") -> alt.Chart:
            """A layer's rows (those of its table while its parameter shows them, and ``where``)
            with the values it draws (``_values``): the filter reads the table as sent, so only a
            change of its own parameter runs it again."""
            tests = [t for t in (shown_when[kind], "band" if band_only else "", where) if t and t != "true"]
            c = alt.Chart(table(kind))
            c = c.transform_filter(" && ".join(tests)) if tests else c
            if kind == "cut":   # a cut episode's own value (the cut marks carry no smoothed copies)
                c = c.transform_calculate(value_shown="datum.value").transform_calculate(yv=_log_y("datum.value"))
                ys = ()
            return _values(c, ys, brush)

        layers = [of("curve", ("lo", "hi"), band_only=True).mark_area(clip=True).encode(
            x=xenc, y=alt.Y("ylo:Q", scale=y_scale, axis=_axis_y(y_title, scales["y"])), y2="yhi:Q", color=color,
            opacity=shown(0.2, 0.03)).properties(name=name("band"))]
        if "run" in kinds:
            layers.append(of("run", ("value",)).mark_line(strokeWidth=0.6, clip=True).encode(
                x="xv:Q", y=alt.Y("yv:Q", scale=y_scale), color=color, detail="run_id:N",
                opacity=shown(0.35, 0.04)).properties(name=name("runs")))
        if "flagged" in kinds:
            layers.append(of("flagged", ("value",)).mark_line(strokeWidth=1.1, strokeDash=[4, 3], clip=True).encode(
                x="xv:Q", y=alt.Y("yv:Q", scale=y_scale), color=color, detail="run_id:N", opacity=shown(0.9, 0.06),
                tooltip=[alt.Tooltip("series:N", title=group), alt.Tooltip("run_id:N", title="run with cut episodes"),
                         alt.Tooltip("x_shown:Q", title="x", format=",.4~g"),
                         alt.Tooltip("value_shown:Q", title="value", format=",.0f")]).properties(name=name("flagged")))
        # A tooltip is an object built per drawn point at every display change; over the interactive
        # chart the crosshair's Voronoi cells cover the lines (its tooltip lists every group at the
        # pointer), so a point's own would never show: only the static chart has them.
        line_tip = {} if interactive else {"tooltip": [
            alt.Tooltip("series:N", title=group), alt.Tooltip("x_shown:Q", title="x", format=",.4~g"),
            alt.Tooltip("center_shown:Q", format=",.3~f", title="center"), alt.Tooltip("lo:Q", format=",.3~f"),
            alt.Tooltip("hi:Q", format=",.3~f")] + ([alt.Tooltip("n_runs:Q", title="runs")] if n_runs else [])}
        line = of("curve", ("center",)).mark_line(strokeWidth=2, clip=True).encode(
            x="xv:Q", y=alt.Y("yc:Q", scale=y_scale), color=color, strokeDash=dash, opacity=shown(1.0, 0.1),
            **line_tip).properties(name=name("center"))
        layers.append(line.add_params(pick) if pick is not None else line)
        if hover is not None:
            # One rule per x with every group's center pivoted into its own field: the crosshair's
            # tooltip lists all groups at the pointer.
            layers.append(of("curve", ("center",), where="datum.anchor").transform_pivot(
                "series", value="center_shown", groupby=["xv", "x_shown"]).mark_rule(
                color="#555555", strokeWidth=1).encode(
                x="xv:Q", opacity=alt.condition(hover, alt.value(0.7), alt.value(0.0)),
                tooltip=[alt.Tooltip("x_shown:Q", title="x", format=",.4~g")]
                + [alt.Tooltip(series_field(s), type="quantitative", title=s, format=",.3~f") for s in series]
            ).add_params(hover).properties(name=name("crosshair")))
            # the points at the pointer only: a hidden point per curve point is still a mark that every
            # display change re-renders
            layers.append(of("curve", ("center",)).transform_filter(hover).mark_point(
                filled=True, size=28, clip=True).encode(
                x="xv:Q", y=alt.Y("yc:Q", scale=y_scale), color=color).properties(name=name("hover_points")))
        if "cut" in kinds:   # above the crosshair's Voronoi cells: a cut mark's tooltip (its run) shows
            layers.append(of("cut").mark_point(
                shape=CUT_SHAPE, size=36, strokeWidth=1.6, filled=False, clip=True).encode(
                x="xv:Q", y=alt.Y("yv:Q", scale=y_scale), color=color, opacity=shown(1.0, 0.08),
                shape=alt.Shape("kind:N", scale=alt.Scale(domain=["cut"], range=[CUT_SHAPE]),
                                legend=alt.Legend(title=None, labelExpr="'episode cut at the step limit'")),
                tooltip=[alt.Tooltip("run_id:N", title="cut episode of"),
                         alt.Tooltip("x_shown:Q", title="x", format=",.4~g"),
                         alt.Tooltip("value_shown:Q", title="value", format=",.0f")]).properties(name=name("cuts")))
        if "swap" in kinds:
            layers.append(of("swap").mark_rule(color=SWAP_COLOR, strokeDash=[5, 4], clip=True).encode(x="xv:Q")
                          .properties(name=name("swap")))
            # The label goes on the side of the rule with room: to its left in the right half of the
            # episodes shown (the zoom's, or all of them), so a swap near the right edge keeps its label
            # in the panel instead of widening the chart past the page.
            middle = "(isArray(brush.xv) ? (brush.xv[0] + brush.xv[1]) / 2 : datum.x_mid)" if brush is not None else "datum.x_mid"
            for side, align, dx in (("<=", "left", 4), (">", "right", -4)):
                layers.append(of("swap", where=f"datum.x_episode {side} {middle}").mark_text(
                    align=align, baseline="top", dx=dx, color=SWAP_COLOR, fontSize=11, clip=True).encode(
                    x="xv:Q", y=alt.value(3), text="run_id:N").properties(name=name(f"swap_label_{align}")))
        if controls:   # the x axis title follows the x parameter (an axis title cannot): a text under the axis
            layers.append(alt.Chart(table("curve")).transform_aggregate(n="count()").mark_text(
                fontWeight="bold", fontSize=11, baseline="top", text=alt.ExprRef(X_TITLE)).encode(
                x=alt.value(panel_width / 2), y=alt.value(height + 22)).properties(name=name("x_title")))
        return alt.layer(*layers).properties(width=panel_width, height=height)

    # Named views, by what they draw and their panel (tests and the page's scripts find them so): a
    # selection lives in the layers that define it (see _own_views).
    if panels:
        main = alt.concat(*(drawn(lambda kind, i=i: source[panel_key(kind, i)],
                                  lambda role, i=i: panel_key(f"curves_{role}", i)).properties(title=panel)
                            for i, panel in enumerate(panels)), columns=columns).resolve_scale(x="shared", y="shared")
    else:
        main = drawn(lambda kind: source[kind], lambda role: f"curves_{role}")
    owners = {"pick": "curves_center", "hover": "curves_crosshair"}
    display = params(log_y=log_y, x=x, smooth=smooth, per_seed=per_seed, band=band, cuts=show_cuts, log_x=log_x,
                     controls=controls, unbound=unbound) + derived_params()
    svg = {"usermeta": {"embedOptions": {"renderer": "svg"}}} if interactive else {}   # text and marks in the DOM
    if brush is None:
        return _own_views(_with_aria(_with_params(main.properties(title=title, **svg), display), interactive), owners)
    # The strip is where to drag, not a reading: the crosshair's anchors of each curve (at most
    # CROSSHAIR_POINTS, of every panel), unsmoothed, so a change of smoothing or band leaves it alone.
    strip = alt.Chart(source["curve"]).transform_filter("datum.anchor").transform_calculate(
        x_shown=X_VALUE).transform_calculate(xv=X_EXPR, yc=_log_y("datum.center")).mark_line(strokeWidth=1).encode(
        x=alt.X("xv:Q", axis=_display_axis_x("drag here to zoom on a range of x", scales["strip_x"]),
                scale=alt.Scale(zero=False, nice=False)),
        y=alt.Y("yc:Q", scale=y_scale, axis=None),
        color=alt.Color("series:N", scale=alt.Scale(domain=series, range=palette), legend=None),
        **({"detail": "facet:N"} if panels else {})).add_params(brush).properties(
        width=width, height=56, name=STRIP_VIEW)
    return _own_views(_with_aria(_with_params(alt.vconcat(main, strip, spacing=8).properties(title=title, **svg),
                                              display), interactive), owners)


def _static_x_title(x: str, log_x: bool) -> str:
    """The x title of a chart without controls (its x parameter never changes)."""
    if x == "steps":
        return f"environment steps ({'log; ' if log_x else ''}group mean of the cumulative steps)"
    return "wall time, s (group mean of the cumulative engine time)" if x == "wall" else "episode"


def repeat_dashes(palette: list[str]) -> list[list[int]]:
    """Solid lines, and a dash pattern for a series whose colour an earlier series of the chart has
    (the colour is its key's, so two keys may share one: the dash tells them apart)."""
    seen: dict[str, int] = {}
    out = []
    for color in palette:
        n = seen.get(color, 0)
        seen[color] = n + 1
        out.append([1, 0] if n == 0 else [6, 2 + 2 * n])
    return out


def series_palette(series, colors: dict | None = None) -> list[str]:
    """Each series' colour: the one given for it, else its stable colour (``group_color``)."""
    return [(colors or {}).get(s) or group_color(s) for s in series]


def legend_under(series) -> bool:
    """Long group labels (config fields with their values) go under the chart, where they have the width."""
    return max((len(s) for s in series), default=0) > LEGEND_RIGHT_CHARS


def series_field(name: str) -> str:
    """A data field whose name holds Vega-Lite's path characters (". [ ]"), escaped."""
    return name.replace("\\", "\\\\").replace(".", "\\.").replace("[", "\\[").replace("]", "\\]")


def _with_params(chart, display: list):
    """``chart`` with the display parameters at its top level. ``add_params`` would do the same for
    these (variable parameters, not selections) but copies the whole composed chart to do it: ~0.6 s
    of the ~1 s Altair took to compose Compare's chart."""
    held = list(chart.params) if chart.params is not alt.Undefined else []
    chart.params = held + [p.param for p in display]   # the schema objects add_params would store
    return chart


def _with_aria(chart, interactive: bool):
    """The interactive chart's marks without ARIA descriptions: Vega-Lite gives every drawn point one (a
    string of formatted values built at every display change, for every point of every layer;
    measured over 480 runs, a quarter of a display control's time in Chromium). A screen reader gets
    nothing from two thousand of them; the axes and legends keep theirs (a handful, and what names the
    chart's scales), and the static figures keep every one."""
    if interactive:   # set, not .configure(): that copies the whole chart
        chart.config = alt.Config(mark=alt.MarkConfig(aria=False))
    return chart


def _own_views(chart, owners: dict[str, str]):
    """Altair hoists a layer's selection to the top level with *every* layer of the chart as its
    views: the legend binding is then defined once per layer ("Duplicate signal name") and the
    nearest-point crosshair listens on every mark. Keep each selection on the layers that defined
    it: the one named ``owners[selection]``, or that name's layer in each panel (``_p{i}``), by the
    names Altair left them (it may suffix a name with its view index)."""
    held = _view_names(chart)
    for param in chart.params if chart.params is not alt.Undefined else []:
        owner = owners.get(getattr(param, "name", None))
        if owner and getattr(param, "views", alt.Undefined) is not alt.Undefined:
            param.views = [v for v in held if re.fullmatch(re.escape(owner) + r"(_p\d+)?(_\d+)?", v)] or [owner]
    return chart


def _view_names(chart) -> list[str]:
    """The names of ``chart``'s views and of all the views it composes."""
    name = getattr(chart, "name", alt.Undefined)
    out = [name] if isinstance(name, str) else []
    for part in ("layer", "vconcat", "hconcat", "concat"):
        subs = getattr(chart, part, alt.Undefined)
        for sub in (subs if subs is not alt.Undefined else ()):
            out += _view_names(sub)
    return out
