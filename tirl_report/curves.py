"""The curves chart (Fig 4 and the dashboard's Compare): a center line and 95% band per group over
episodes or environment steps, with per-run lines, the runs that had cut episodes, a swap rule, and
for the dashboard a legend that isolates a group, a crosshair over every group and a brush strip
that zooms the episode axis. Shared by the report (a static figure) and the dashboard (interactive);
``tirl_report.figures`` re-exports it with the other chart definitions.
"""

from __future__ import annotations

import altair as alt
import polars as pl

from tirl_core.spec.records import group_color

SWAP_COLOR = "#444444"
alt.data_transformers.disable_max_rows()  # curves and per-run lines: a few thousand points

CUT_SHAPE = "M-1,-1L1,1M1,-1L-1,1"   # an x: an episode cut at the step limit
X_TITLES = {"episode": "episode", "steps": "environment steps (group mean of the cumulative steps)"}


def axis_x(field: str, title: str | None = None) -> alt.Axis:
    """x labels that never run into each other ("100102"): thinned when they would overlap."""
    return alt.Axis(title=title if title is not None else X_TITLES.get(field, field),
                    format="~s" if field == "steps" else "d", labelOverlap="greedy", labelSeparation=6,
                    labelFlush=True, tickMinStep=1)


def curves_chart(curves: pl.DataFrame, group: str, *, title: str = "", log_y: bool = True,
                 swap_episode: int | None = None, per_run: pl.DataFrame | None = None,
                 y_title: str = "steps to complete the episode", width: int = 520, height: int = 300,
                 x: str = "episode", facet: str | None = None, flagged: pl.DataFrame | None = None,
                 cuts: pl.DataFrame | None = None, interactive: bool = False, overview: bool = False,
                 columns: int = 2, legend_title: str | None = None,
                 panel_swaps: dict[str, int] | None = None, colors: dict[str, str] | None = None) -> alt.Chart:
    """Center line and 95% band per group over episodes (Fig 4); optional per-run lines and swap rule.

    ``curves``: columns group, ``x`` (episode or steps), center, lo, hi (tirl_report.stats.group_curves),
    optional n_runs and ``facet``. ``per_run`` / ``flagged``: group, run_id, ``x``, value (thin lines,
    one per seed; ``flagged`` dashed: runs with cut episodes); ``cuts``: group, run_id, ``x``, value
    (an x mark per cut episode). ``facet``: one panel per value of that column; ``panel_swaps``:
    panel -> swap episode (a swap rule only in the panels that have one). ``colors``: series -> colour
    (the group's ``records.group_color`` of its key, when the series is not the key: a legend entry
    with its run count); a series not in it is coloured by its own text.
    ``interactive``: a click on a legend entry isolates its group, a vertical crosshair shows every
    group's value at the pointer. ``overview``: a small chart below; brushing it zooms the main one
    on that x range (the y axis follows the zoomed data).
    """
    def part(frame: pl.DataFrame | None, kind: str) -> pl.DataFrame | None:
        if frame is None or frame.height == 0:
            return None
        cols = [pl.col(group).cast(pl.Utf8).alias("series"), pl.col(x).cast(pl.Float64).alias("x"),
                pl.lit(kind).alias("kind")]
        if facet:
            cols.append(pl.col(facet).cast(pl.Utf8).alias("facet"))
        keep = [c for c in ("center", "lo", "hi", "n_runs", "run_id", "value") if c in frame.columns]
        return frame.select(*cols, *keep)

    series = curves[group].cast(pl.Utf8).unique(maintain_order=True).to_list()
    parts = [part(curves, "curve"), part(per_run, "run"), part(flagged, "flagged"), part(cuts, "cut")]
    # The swap rule: one row per panel that has one (a datum rule would be drawn once per data row).
    swap_rows = (panel_swaps or {}) if facet else ({None: swap_episode} if swap_episode is not None else {})
    if swap_rows and x == "episode":
        parts.append(pl.DataFrame({"kind": ["swap"] * len(swap_rows), "facet": list(swap_rows),
                                   "x": [float(e) for e in swap_rows.values()],
                                   "run_id": [f"teacher swap (episode {e})" for e in swap_rows.values()]},
                                  schema={"kind": pl.String, "facet": pl.String, "x": pl.Float64, "run_id": pl.String}))
    frame = pl.concat([p for p in parts if p is not None], how="diagonal_relaxed")

    palette = [(colors or {}).get(s) or group_color(s) for s in series]
    dashes = repeat_dashes(palette)
    scale = alt.Scale(type="log") if log_y else alt.Scale(zero=False)
    title_of_legend = legend_title or group
    legend = alt.Legend(symbolType="stroke", symbolOpacity=1.0, symbolStrokeWidth=3, labelLimit=360,
                        title=title_of_legend, orient="right")
    color = alt.Color("series:N", scale=alt.Scale(domain=series, range=palette), legend=legend, title=title_of_legend)
    dash = alt.StrokeDash("series:N", scale=alt.Scale(domain=series, range=dashes), legend=None)
    xenc = alt.X("x:Q", axis=axis_x(x), scale=alt.Scale(zero=False, nice=False))
    pick = alt.selection_point(fields=["series"], bind="legend", name="pick") if interactive else None
    brush = alt.selection_interval(encodings=["x"], name="brush") if overview else None

    def of(kind: str) -> alt.Chart:
        c = alt.Chart().transform_filter(alt.datum.kind == kind)
        return c.transform_filter(brush) if brush is not None else c

    def shown(on: float, off: float):
        return alt.condition(pick, alt.value(on), alt.value(off)) if pick is not None else alt.value(on)

    layers = [of("curve").mark_area(clip=True).encode(
        x=xenc, y=alt.Y("lo:Q", scale=scale, title=y_title), y2="hi:Q", color=color, opacity=shown(0.2, 0.03))]
    if parts[1] is not None:
        layers.append(of("run").mark_line(strokeWidth=0.6, clip=True).encode(
            x="x:Q", y=alt.Y("value:Q", scale=scale), color=color, detail="run_id:N", opacity=shown(0.35, 0.04)))
    if parts[2] is not None:
        layers.append(of("flagged").mark_line(strokeWidth=1.1, strokeDash=[4, 3], clip=True).encode(
            x="x:Q", y=alt.Y("value:Q", scale=scale), color=color, detail="run_id:N", opacity=shown(0.9, 0.06),
            tooltip=[alt.Tooltip("series:N", title=group), alt.Tooltip("run_id:N", title="run with cut episodes"),
                     alt.Tooltip("x:Q", title=x, format=",d"), alt.Tooltip("value:Q", format=",.0f")]))
    line = of("curve").mark_line(strokeWidth=2, clip=True).encode(
        x="x:Q", y=alt.Y("center:Q", scale=scale), color=color, strokeDash=dash, opacity=shown(1.0, 0.1),
        tooltip=[alt.Tooltip("series:N", title=group), alt.Tooltip("x:Q", title=x, format=",d"),
                 alt.Tooltip("center:Q", format=",.3~f", title="center"), alt.Tooltip("lo:Q", format=",.3~f"),
                 alt.Tooltip("hi:Q", format=",.3~f")] + ([alt.Tooltip("n_runs:Q", title="runs")]
                                                        if "n_runs" in curves.columns else []))
    if pick is not None:
        line = line.add_params(pick)
    layers.append(line)
    if parts[3] is not None:
        layers.append(of("cut").mark_point(shape=CUT_SHAPE, size=36, strokeWidth=1.6, filled=False, clip=True).encode(
            x="x:Q", y=alt.Y("value:Q", scale=scale), color=color, opacity=shown(1.0, 0.08),
            shape=alt.Shape("kind:N", scale=alt.Scale(domain=["cut"], range=[CUT_SHAPE]),
                            legend=alt.Legend(title=None, labelExpr="'episode cut at the step limit'")),
            tooltip=[alt.Tooltip("run_id:N", title="cut episode of"), alt.Tooltip("x:Q", title=x, format=",d"),
                     alt.Tooltip("value:Q", format=",.0f")]))
    hover_layer = None
    if interactive and series:
        # One rule per (panel, x) with every group's center pivoted into its own field: the
        # crosshair's tooltip lists all groups at the pointer.
        hover = alt.selection_point(fields=["x"], nearest=True, on="pointerover", clear="pointerout", empty=False,
                                    name="hover")
        keys = ["x"] + (["facet"] if facet else [])
        hover_layer = of("curve").transform_pivot("series", value="center", groupby=keys).mark_rule(
            color="#555555", strokeWidth=1).encode(
            x="x:Q", opacity=alt.condition(hover, alt.value(0.7), alt.value(0.0)),
            tooltip=[alt.Tooltip("x:Q", title=x, format=",d")]
            + [alt.Tooltip(_field(name), type="quantitative", title=name, format=",.3~f") for name in series]
        ).add_params(hover)
        layers.append(hover_layer)
        layers.append(of("curve").mark_point(filled=True, size=28, clip=True).encode(
            x="x:Q", y=alt.Y("center:Q", scale=scale), color=color,
            opacity=alt.condition(hover, alt.value(1.0), alt.value(0.0))))
    if swap_rows and x == "episode":
        layers.append(of("swap").mark_rule(color=SWAP_COLOR, strokeDash=[5, 4]).encode(x="x:Q"))
        layers.append(of("swap").mark_text(align="left", dx=4, dy=-6, color=SWAP_COLOR, fontSize=11).encode(
            x="x:Q", y=alt.value(8), text="run_id:N"))
    # Named views: a selection lives in one layer (see _own_views).
    names = {id(layer): f"curves_layer{i}" for i, layer in enumerate(layers)}
    owners = {"pick": names[id(line)], "hover": names[id(hover_layer)] if hover_layer is not None else None}
    layers = [layer.properties(name=names[id(layer)]) for layer in layers]
    if facet:
        main = alt.layer(*layers).properties(width=width // columns, height=height).facet(
            facet=alt.Facet("facet:N", title=None, sort=None), columns=columns, data=frame)
    else:
        main = alt.layer(*layers, data=frame).properties(width=width, height=height)
    svg = {"usermeta": {"embedOptions": {"renderer": "svg"}}} if interactive else {}   # text and marks in the DOM
    if brush is None:
        return _own_views(main.properties(title=title, **svg), owners)
    extra = {"detail": "facet:N"} if facet else {}
    strip = alt.Chart(frame).transform_filter(alt.datum.kind == "curve").mark_line(strokeWidth=1).encode(
        x=alt.X("x:Q", axis=axis_x(x, title=f"drag here to zoom on a range of {X_TITLES.get(x, x)}"),
                scale=alt.Scale(zero=False, nice=False)),
        y=alt.Y("center:Q", scale=scale, axis=None),
        color=alt.Color("series:N", scale=alt.Scale(domain=series, range=palette), legend=None),
        **extra).add_params(brush).properties(width=width, height=56, name="curves_strip")
    return _own_views(alt.vconcat(main, strip, spacing=8).properties(title=title, **svg), owners)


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


def _field(name: str) -> str:
    """A data field whose name holds Vega-Lite's path characters (". [ ]"), escaped."""
    return name.replace("\\", "\\\\").replace(".", "\\.").replace("[", "\\[").replace("]", "\\]")


def _own_views(chart, owners: dict[str, str | None]):
    """Altair hoists a layer's selection to the top level with *every* layer of the chart as its
    views: the legend binding is then defined once per layer ("Duplicate signal name") and the
    nearest-point crosshair listens on every mark. Keep each selection on the layer that defined it
    (Altair may have suffixed the layer's name with its view index)."""
    for param in chart.params if chart.params is not alt.Undefined else []:
        owner = owners.get(getattr(param, "name", None))
        views = getattr(param, "views", alt.Undefined)
        if owner and views is not alt.Undefined:
            # in a faceted chart Altair lists only the first layer (renamed): the owner keeps its name
            param.views = [v for v in views if v == owner or v.startswith(owner + "_")] or [owner]
    return chart
