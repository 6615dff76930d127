"""The teachers suite's charts, shared by its report and the dashboard's Teachers view: trust
detection (AUC) over episodes and the reliability diagram of trust against the true correctness."""

from __future__ import annotations

import altair as alt
import polars as pl


CHANCE_COLOR = "#777777"


def _band_lines(data: pl.DataFrame, *, title: str, y_title: str, width: int, height: int,
                dashed: pl.DataFrame | None = None, rule: float | None = None) -> alt.Chart:
    """Center line and 95% band per level over episodes on a fixed [0, 1] axis (AUC, trust and
    correctness are all in [0, 1]; a free axis would blow up the float noise of a flat 0.5)."""
    y = alt.Y("center:Q", scale=alt.Scale(domain=[0, 1]), title=y_title)
    color = alt.Color("level:N", title="level", sort=None,
                      legend=alt.Legend(symbolType="stroke", symbolOpacity=1.0, symbolStrokeWidth=3))
    base = alt.Chart(data.with_columns(pl.col("level").cast(pl.Utf8)))
    layers = [base.mark_area(opacity=0.22).encode(x=alt.X("episode:Q", title="episode"),
                                                   y=alt.Y("lo:Q", scale=alt.Scale(domain=[0, 1]), title=y_title),
                                                   y2="hi:Q", color=color),
              base.mark_line(strokeWidth=2).encode(
                  x="episode:Q", y=y, color=color,
                  tooltip=["level:N", "episode:Q", alt.Tooltip("center:Q", format=".3f"),
                           alt.Tooltip("lo:Q", format=".3f"), alt.Tooltip("hi:Q", format=".3f"), "n_runs:Q"])]
    if dashed is not None and dashed.height:
        layers.append(alt.Chart(dashed.with_columns(pl.col("level").cast(pl.Utf8))).mark_line(
            strokeDash=[5, 3], strokeWidth=1.5).encode(x="episode:Q", y="center:Q", color=color))
    if rule is not None:
        layers.append(alt.Chart(pl.DataFrame({"y": [rule]})).mark_rule(color=CHANCE_COLOR, strokeDash=[4, 4])
                      .encode(y="y:Q"))
    return alt.layer(*layers).properties(title=title, width=width, height=height)


def _panels(curves: pl.DataFrame, make, title: str) -> alt.Chart:
    panels = [make(curves.filter(pl.col("sparsity") == s), f"sparsity {s:g}")
              for s in sorted(curves["sparsity"].unique().to_list())]
    if not panels:
        return alt.Chart(pl.DataFrame({"x": []})).mark_point().properties(title=title)
    return alt.hconcat(*panels).resolve_scale(color="shared").properties(title=alt.TitleParams(title, anchor="start"))


def auc_curves_chart(curves: pl.DataFrame, *, title: str = "", width: int = 260, height: int = 200,
                     y_title: str = "AUC of 1 - T (visited states)") -> alt.Chart:
    """AUC over episodes: one line and 95% band per level, one panel per sparsity, the chance level
    0.5 dashed. ``curves``: level, sparsity, episode, center, lo, hi, n_runs."""
    return _panels(curves, lambda part, sub: _band_lines(part, title=sub, y_title=y_title, width=width,
                                                         height=height, rule=0.5), title)


def trust_level_chart(trust: pl.DataFrame, correctness: pl.DataFrame, *, title: str = "", width: int = 260,
                      height: int = 200) -> alt.Chart:
    """Mean trust over the visited states per episode (line and 95% band) and the mean true
    correctness there (dashed), per level, one panel per sparsity: does trust follow the level?"""
    def make(part: pl.DataFrame, sub: str) -> alt.Chart:
        s = part["sparsity"][0]
        return _band_lines(part, title=sub, y_title="mean T (line), mean c (dashed)", width=width, height=height,
                           dashed=correctness.filter(pl.col("sparsity") == s))
    return _panels(trust, make, title)


def calibration_chart(bins: pl.DataFrame, *, title: str = "", facet: str | None = "sparsity", width: int = 220,
                      height: int = 220, color_title: str = "level") -> alt.Chart:
    """Reliability diagram: mean trust (95% CI) against the teacher's true correctness per bin, one
    colour per ``level`` (legend ``color_title``: the leaderboard colours methods), the diagonal =
    perfect calibration. ``bins``: level, correctness, trust, lo, hi, states (and ``facet``)."""
    def panel(part: pl.DataFrame, sub: str) -> alt.Chart:
        data = part.with_columns(pl.col("level").cast(pl.Utf8))
        axis_x = alt.X("correctness:Q", scale=alt.Scale(domain=[0, 1]),
                       title="true correctness c(s) (bin mean)")
        axis_y = alt.Y("trust:Q", scale=alt.Scale(domain=[0, 1]), title="mean trust T(s)")
        diagonal = alt.Chart(pl.DataFrame({"correctness": [0.0, 1.0], "trust": [0.0, 1.0]})).mark_line(
            color=CHANCE_COLOR, strokeDash=[4, 4]).encode(x=axis_x, y=axis_y)
        color = alt.Color("level:N", title=color_title, sort=None)
        base = alt.Chart(data)
        line = base.mark_line(strokeWidth=1.2, opacity=0.7).encode(x="correctness:Q", y="trust:Q", color=color)
        whiskers = base.mark_rule().encode(x="correctness:Q", y="lo:Q", y2="hi:Q", color=color)
        dots = base.mark_circle(opacity=0.9).encode(
            x="correctness:Q", y="trust:Q", color=color,
            size=alt.Size("states:Q", title="states", scale=alt.Scale(range=[20, 220])),
            tooltip=[alt.Tooltip("level:N", title=color_title), alt.Tooltip("correctness:Q", format=".2f"), alt.Tooltip("trust:Q", format=".3f"),
                     alt.Tooltip("lo:Q", format=".3f"), alt.Tooltip("hi:Q", format=".3f"), "states:Q"])
        return alt.layer(diagonal, line, whiskers, dots).properties(title=sub, width=width, height=height)

    if facet is None or facet not in bins.columns:
        return panel(bins, title)
    panels = [panel(bins.filter(pl.col(facet) == v), f"{facet} {v:g}" if isinstance(v, float) else f"{facet} {v}")
              for v in sorted(bins[facet].unique().to_list())]
    return alt.hconcat(*panels).resolve_scale(color="shared", size="shared").properties(
        title=alt.TitleParams(title, anchor="start"))
