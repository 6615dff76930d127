"""Chart definitions (Altair / Vega-Lite), one per figure kind, shared by the dashboard and the report.

The dashboard renders them with ``st.altair_chart``; the report saves the same objects to PNG and
SVG offline through vl-convert (``save_chart``). Inputs are plain arrays, polars frames and maze
documents (``Store.maze``), never store paths, so a chart looks the same wherever its data came
from. Teacher colours are the contract's palette (``records.TEACHER_PALETTE``), as in the Rerun
recording.
"""

from __future__ import annotations

from pathlib import Path

import altair as alt
import numpy as np
import polars as pl

from tirl_core.spec.atomic_file import write_atomic
from tirl_core.spec.records import (ACTION_ARROWS, ACTION_NAMES, TEACHER_PALETTE, TRUST_SCALE, UNVISITED_COLOR,
                                    UNVISITED_HATCH, group_color)

from .curves import SWAP_COLOR, axis_x

PATH_COLOR = "#d6249f"          # the paper draws the optimal path in magenta
WALL_COLOR = "#2b2b2b"
EMPTY_CELL_COLOR = "#f4f4f4"    # a free cell without a value (off the drawn trajectory)
TEACHER_COLORS = list(TEACHER_PALETTE)
TRUST_SCHEME = "redyellowgreen"  # low trust red, high trust green: records.TRUST_SCALE's stops

alt.data_transformers.disable_max_rows()  # trust maps are 3600 cells; curves a few thousand points


def bars_chart(table: pl.DataFrame, category: str, value: str, lo: str, hi: str, *, title: str = "",
               log_x: bool = False, width: int = 420) -> alt.Chart:
    """Horizontal bars with 95% CI whiskers (summary tables, claims)."""
    data = table.with_columns(pl.col(category).cast(pl.Utf8))
    scale = alt.Scale(type="log") if log_x else alt.Scale(zero=True)
    base = alt.Chart(data).encode(y=alt.Y(f"{category}:N", sort=None, title=category))
    bars = base.mark_bar(opacity=0.75).encode(x=alt.X(f"{value}:Q", scale=scale, title=value))
    whiskers = base.mark_rule(color="black").encode(x=f"{lo}:Q", x2=f"{hi}:Q")
    return alt.layer(bars, whiskers).properties(title=title, width=width)


def points_ci_chart(table: pl.DataFrame, category: str, value: str, lo: str, hi: str, *, title: str = "",
                    log_x: bool = False, width: int = 300, value_title: str | None = None,
                    color: str | None = None) -> alt.Chart:
    """A dot per category with its 95% CI as a whisker (works on a log axis, unlike bars from zero).

    ``color``: optional column coloring the dots (e.g. a highlighted reference row)."""
    data = table.with_columns(pl.col(category).cast(pl.Utf8))
    scale = alt.Scale(type="log") if log_x else alt.Scale(zero=False)
    base = alt.Chart(data).encode(y=alt.Y(f"{category}:N", sort=None, title=None))
    whiskers = base.mark_rule(color="#555555", strokeWidth=1.5).encode(
        x=alt.X(f"{lo}:Q", scale=scale, title=value_title or value), x2=f"{hi}:Q")
    enc = {"x": alt.X(f"{value}:Q", scale=scale),
           "tooltip": [f"{category}:N", alt.Tooltip(f"{value}:Q", format=",.0f"),
                       alt.Tooltip(f"{lo}:Q", format=",.0f"), alt.Tooltip(f"{hi}:Q", format=",.0f")]}
    if color:
        enc["color"] = alt.Color(f"{color}:N", legend=None, scale=alt.Scale(range=["#1f77b4", "#d62728"]))
    dots = base.mark_point(filled=True, size=60, color="#1f77b4").encode(**enc)
    return alt.layer(whiskers, dots).properties(title=title, width=width)


# ----------------------------------------------------------------------------- maze and trust maps

def _cells_frame(values: np.ndarray, walls: np.ndarray) -> pl.DataFrame:
    n_rows, n_cols = walls.shape
    rows, cols = np.divmod(np.arange(n_rows * n_cols), n_cols)
    # NaN is not JSON: missing values travel as null
    return pl.DataFrame({"row": rows, "col": cols, "value": values.ravel().astype(np.float64),
                         "wall": walls.ravel()}).with_columns(pl.col("value").fill_nan(None))


def zone_geometries(maze_doc: dict) -> list[list[dict]]:
    """Per teacher, the zone geometries ``zone_rects`` draws, from a maze document (``Store.maze``):
    squares as they are, mask zones as their cells, any other shape as the teacher's zone mask."""
    shape = np.asarray(maze_doc["walls"]).shape
    out = []
    for t in maze_doc.get("teachers", []):
        geos = []
        mask = t.get("zone_mask")
        for geo in t.get("zones", []):
            if geo.get("kind") == "square":
                geos.append(geo)
            elif geo.get("kind") == "mask" and geo.get("cells"):
                geos.append({"kind": "mask", "cells": geo["cells"]})
        if any(g.get("kind") not in ("square", "mask") for g in t.get("zones", [])) and mask is not None:
            m = np.asarray(mask, dtype=bool).reshape(shape)
            geos.append({"kind": "mask", "mask": m})
        out.append(geos)
    return out


def zone_rects(zones: list[list[dict]], size: int | tuple[int, int]) -> pl.DataFrame:
    """One rectangle per square zone and per cell of other zones; teacher index and label attached.
    ``size``: the maze edge, or the (rows, cols) of a gym env's grid.

    ``zones[k]`` is teacher k's list of zone geometries ({'kind': 'square', row, col, edge} or a
    'mask' with 'mask' (n, n) bool / 'cells' list). Rectangles are in cell units, [x0, x1) x [y0, y1).
    """
    out = {"teacher": [], "x0": [], "x1": [], "y0": [], "y1": []}

    def add(k: int, r0: int, c0: int, r1: int, c1: int) -> None:
        out["teacher"].append(k)
        out["x0"].append(c0)
        out["x1"].append(c1)
        out["y0"].append(r0)
        out["y1"].append(r1)

    for k, geos in enumerate(zones):
        for geo in geos:
            if geo.get("kind") == "square":
                add(k, geo["row"], geo["col"], geo["row"] + geo["edge"], geo["col"] + geo["edge"])
            else:
                mask = np.asarray(geo["mask"]) if "mask" in geo else None
                if mask is None and "cells" in geo:
                    mask = np.zeros((size, size) if isinstance(size, int) else size, dtype=bool)
                    for r, c in geo["cells"]:
                        mask[r, c] = True
                if mask is None:
                    continue
                for r, c in np.argwhere(mask):
                    add(k, int(r), int(c), int(r) + 1, int(c) + 1)
    return pl.DataFrame(out, schema={"teacher": pl.Int64, "x0": pl.Int64, "x1": pl.Int64,
                                     "y0": pl.Int64, "y1": pl.Int64})


def wall_lines_layer(segments: np.ndarray, n: int | tuple[int, int], qx: alt.Scale, qy: alt.Scale,
                     cell: int) -> alt.Chart:
    """Walls between cells (and the outer border) as rule marks, in cell units; ``n``: edge or (rows, cols)."""
    h, w = (n, n) if isinstance(n, int) else n
    border = np.array([(0, 0, w, 0), (w, 0, w, h), (0, h, w, h), (0, 0, 0, h)])
    segs = np.concatenate([np.asarray(segments).reshape(-1, 4), border]).astype(np.float64)
    frame = pl.DataFrame({"x0": segs[:, 0], "y0": segs[:, 1], "x1": segs[:, 2], "y1": segs[:, 3]})
    return alt.Chart(frame).mark_rule(color=WALL_COLOR, strokeWidth=max(1.0, cell / 6), strokeCap="square").encode(
        x=alt.X("x0:Q", scale=qx, axis=None), y=alt.Y("y0:Q", scale=qy, axis=None), x2="x1:Q", y2="y1:Q")


def path_outline(path: list, n: int | tuple[int, int]) -> np.ndarray:
    """The outline of the optimal path's cells as (x0, y0, x1, y1) segments in cell units: every cell
    side between a path cell and a cell off the path (or the border). Drawn thin, it marks the path
    without covering the colour of its cells. ``n``: edge or (rows, cols)."""
    h, w = (n, n) if isinstance(n, int) else n
    on = np.zeros((h + 2, w + 2), dtype=bool)
    for r, c in path:
        on[int(r) + 1, int(c) + 1] = True
    r, c = np.nonzero(on[1:-1, 1:-1])
    segs = []
    for dr, dc, (ax, ay, bx, by) in ((-1, 0, (0, 0, 1, 0)), (1, 0, (0, 1, 1, 1)), (0, -1, (0, 0, 0, 1)),
                                     (0, 1, (1, 0, 1, 1))):
        edge = ~on[r + 1 + dr, c + 1 + dc]
        segs.append(np.stack([c[edge] + ax, r[edge] + ay, c[edge] + bx, r[edge] + by], axis=1))
    return np.concatenate(segs).astype(np.float64) if segs else np.zeros((0, 4))


def trust_map_chart(walls: np.ndarray, *, values: np.ndarray | None = None, path: list | None = None,
                    zones: list[list[dict]] | None = None, trajectory: list | None = None,
                    trajectory_values: np.ndarray | None = None, title: str = "", value_title: str = "trust",
                    domain: tuple[float, float] = (0.0, 1.0), scheme: str = TRUST_SCHEME, cell: int = 7,
                    show_path: bool = True, teacher_names: list[str] | None = None,
                    segments: np.ndarray | None = None, visited: np.ndarray | None = None) -> alt.Chart:
    """The maze as a heatmap (Fig 5-7): walls, a value per free cell, zones, optimal path, trajectory.

    ``segments``: walls between cells as ``(x0, y0, x1, y1)`` lines in cell units (the store's
    ``wall_segments``), drawn as lines over the cells with the maze's outer border.

    ``values``: (n, n) map (trust, V, ...) drawn on free cells; ``trajectory`` with
    ``trajectory_values``: the episode's visited cells coloured by trust, as the paper shows it
    ("trust towards the teacher along the trajectory"). Row 0 is at the top, like the paper.
    ``visited``: (n, n) bool; with ``values``, a cell never visited is drawn grey and hatched (its
    value is the initial one, not something the agent learned). The optimal path is a thin outline
    around its cells, so their colour stays readable. ``walls`` may be a gym env's (rows, cols) grid.
    """
    n_rows, n_cols = walls.shape
    # Every layer's scale spans the whole grid (layers resolve scales independently: a layer of a
    # few cells, unvisited ones or the trajectory, would otherwise stretch them over the chart).
    x = alt.X("col:O", axis=None, scale=alt.Scale(domain=list(range(n_cols)), paddingInner=0, paddingOuter=0))
    y = alt.Y("row:O", axis=None, scale=alt.Scale(domain=list(range(n_rows)), paddingInner=0, paddingOuter=0))
    base_vals = values if values is not None else np.full(walls.shape, np.nan)
    cells = _cells_frame(base_vals, walls)
    if scheme == TRUST_SCHEME:   # the trust scale's stops spread evenly over the domain
        stops = list(np.linspace(domain[0], domain[1], len(TRUST_SCALE)))
        color_scale = alt.Scale(domain=stops, range=list(TRUST_SCALE), interpolate="rgb")
    else:
        color_scale = alt.Scale(scheme=scheme, domain=list(domain))
    layers = []
    free = cells.filter(~pl.col("wall"))
    unvisited = None
    if values is not None and visited is not None:
        seen = pl.Series(np.asarray(visited, dtype=bool).ravel())
        unvisited = free.filter(~seen.gather(free["row"] * n_cols + free["col"]))
        free = free.filter(seen.gather(free["row"] * n_cols + free["col"]))
    if values is not None:
        layers.append(alt.Chart(free).mark_rect().encode(
            x=x, y=y, color=alt.Color("value:Q", scale=color_scale, title=value_title),
            tooltip=["row:O", "col:O", alt.Tooltip("value:Q", format=".3f", title=value_title)]))
    else:
        layers.append(alt.Chart(free).mark_rect(color=EMPTY_CELL_COLOR).encode(x=x, y=y))
    layers.append(alt.Chart(cells.filter(pl.col("wall"))).mark_rect(color=WALL_COLOR).encode(x=x, y=y))
    if trajectory is not None and len(trajectory):
        traj = pl.DataFrame({"row": [int(r) for r, _ in trajectory], "col": [int(c) for _, c in trajectory],
                             "value": np.asarray(trajectory_values if trajectory_values is not None
                                                 else np.full(len(trajectory), np.nan), dtype=np.float64)})
        traj = traj.group_by("row", "col").agg(pl.col("value").last()).with_columns(pl.col("value").fill_nan(None))
        layers.append(alt.Chart(traj).mark_square(size=cell * cell * 0.9, opacity=1.0, stroke="black",
                                                  strokeWidth=0.3).encode(
            x=x, y=y, color=alt.Color("value:Q", scale=color_scale, title=value_title),
            tooltip=["row:O", "col:O", alt.Tooltip("value:Q", format=".3f", title=f"{value_title} on trajectory")]))
    # Continuous overlays use a quantitative scale in cell units, independent of the ordinal grid.
    qx = alt.Scale(domain=[0, n_cols], range=[0, n_cols * cell], nice=False, zero=False)
    qy = alt.Scale(domain=[0, n_rows], range=[0, n_rows * cell], nice=False, zero=False)
    if unvisited is not None and unvisited.height:
        layers.append(alt.Chart(unvisited.with_columns(pl.lit("never visited: initial trust").alias("cell")))
                      .mark_rect(color=UNVISITED_COLOR).encode(x=x, y=y, tooltip=["row:O", "col:O", "cell:N"]))
        hatch = unvisited.select((pl.col("col") + 0.15).alias("x0"), (pl.col("row") + 0.85).alias("y0"),
                                 (pl.col("col") + 0.85).alias("x1"), (pl.col("row") + 0.15).alias("y1"))
        layers.append(alt.Chart(hatch).mark_rule(color=UNVISITED_HATCH, strokeWidth=max(0.6, cell / 8)).encode(
            x=alt.X("x0:Q", scale=qx, axis=None), y=alt.Y("y0:Q", scale=qy, axis=None), x2="x1:Q", y2="y1:Q"))
    if show_path and path:
        outline = path_outline(path, (n_rows, n_cols))
        frame = pl.DataFrame({"x0": outline[:, 0], "y0": outline[:, 1], "x1": outline[:, 2], "y1": outline[:, 3]})
        layers.append(alt.Chart(frame).mark_rule(color=PATH_COLOR, strokeWidth=max(1.0, min(1.6, cell / 5))).encode(
            x=alt.X("x0:Q", scale=qx, axis=None), y=alt.Y("y0:Q", scale=qy, axis=None), x2="x1:Q", y2="y1:Q"))
    if segments is not None:
        layers.append(wall_lines_layer(segments, (n_rows, n_cols), qx, qy, cell))
    if zones:
        rects = zone_rects(zones, (n_rows, n_cols))
        names = teacher_names or [f"teacher {k}" for k in range(len(zones))]
        rects = rects.with_columns(
            pl.col("teacher").map_elements(lambda k: names[k], return_dtype=pl.Utf8).alias("zone of"))
        layers.append(alt.Chart(rects).mark_rect(fillOpacity=0.0, strokeWidth=2.2).encode(
            x=alt.X("x0:Q", scale=qx, axis=None), x2="x1:Q", y=alt.Y("y0:Q", scale=qy, axis=None), y2="y1:Q",
            stroke=alt.Stroke("zone of:N", scale=alt.Scale(domain=names, range=TEACHER_COLORS[:len(names)]),
                              title="erroneous zone",
                              legend=alt.Legend(symbolFillColor="transparent", symbolStrokeWidth=2.2))))
    return alt.layer(*layers).resolve_scale(x="independent", y="independent").properties(
        title=title, width=n_cols * cell, height=n_rows * cell)


def state_values_chart(values: np.ndarray, *, zone: np.ndarray | None = None, free: np.ndarray | None = None,
                       trajectory: tuple[np.ndarray, np.ndarray] | None = None, title: str = "",
                       value_title: str = "trust", domain: tuple[float, float] = (0.0, 1.0), width: int = 760,
                       height: int = 220) -> alt.Chart:
    """A value per state for an env without a grid (Taxi): a point per state the agent acts in
    (``free``), states inside the teacher's zone in its colour; ``trajectory`` (states, values):
    the episode's visited states with the trust at the visit, as rings."""
    values = np.asarray(values, dtype=np.float64).ravel()
    keep = np.ones(len(values), bool) if free is None else np.asarray(free, bool).ravel()
    inside = np.zeros(len(values), bool) if zone is None else np.asarray(zone, bool).ravel()
    states = np.flatnonzero(keep)
    frame = pl.DataFrame({"state": states, "value": values[states],
                          "where": np.where(inside[states], "inside the zone", "outside the zone")}
                         ).with_columns(pl.col("value").fill_nan(None))
    y = alt.Y("value:Q", title=value_title, scale=alt.Scale(domain=list(domain)))
    x = alt.X("state:Q", title="state", scale=alt.Scale(domain=[0, len(values)], nice=False))
    layers = [alt.Chart(frame).mark_point(filled=True, size=22, opacity=0.8).encode(
        x=x, y=y, color=alt.Color("where:N", scale=alt.Scale(domain=["inside the zone", "outside the zone"],
                                                             range=[TEACHER_COLORS[0], "#7f7f7f"]), title=None),
        tooltip=["state:Q", alt.Tooltip("value:Q", format=".3f", title=value_title), "where:N"])]
    if trajectory is not None and len(trajectory[0]):
        traj = pl.DataFrame({"state": np.asarray(trajectory[0]), "value": np.asarray(trajectory[1], np.float64)}
                            ).group_by("state").agg(pl.col("value").last()).with_columns(pl.col("value").fill_nan(None))
        layers.append(alt.Chart(traj).mark_point(size=70, color="black", strokeWidth=1.2).encode(
            x=x, y=y, tooltip=["state:Q", alt.Tooltip("value:Q", format=".3f", title=f"{value_title} on trajectory")]))
    return alt.layer(*layers).properties(title=title, width=width, height=height)


# ----------------------------------------------------------------------------- export

def save_chart(chart: alt.Chart, base: str | Path, formats: tuple[str, ...] = ("png", "svg"),
               scale: float = 2.0) -> list[Path]:
    """Write ``base.png`` / ``base.svg`` offline (vl-convert), each atomically; returns the paths."""
    base = Path(base)
    base.parent.mkdir(parents=True, exist_ok=True)
    # One spec and one Vega run for every format: serialising the spec (altair validates it) was half a
    # figure's cost, and the PNG is drawn from the SVG (vl-convert's own resvg, the bytes its
    # vegalite_to_png gives: checked on the report's figures) instead of running Vega a second time.
    spec = chart.to_json()
    svg = spec_bytes(spec, "svg")
    written = []
    for fmt in formats:
        if fmt == "svg":
            data = svg
        elif fmt == "png":
            data = png_of_svg(svg, scale)
        else:
            raise unknown_format(fmt)
        final = base.with_suffix(f".{fmt}")
        write_atomic(final, data)    # never through a planted temporary name
        written.append(final)
    return written


def chart_bytes(chart: alt.Chart, fmt: str, scale: float = 2.0) -> bytes:
    """PNG or SVG bytes of a chart (dashboard download buttons and the report share this)."""
    return spec_bytes(chart.to_json(), fmt, scale)


def spec_bytes(spec: str, fmt: str, scale: float = 2.0) -> bytes:
    """PNG or SVG bytes of a Vega-Lite spec (a chart's ``to_json()``)."""
    import vl_convert as vlc
    if fmt == "svg":
        return vlc.vegalite_to_svg(spec).encode()
    if fmt == "png":
        return vlc.vegalite_to_png(spec, scale=scale)
    raise unknown_format(fmt)


def unknown_format(fmt: str) -> ValueError:
    return ValueError(f"unknown chart format {fmt!r} (png or svg)")


def png_of_svg(svg: bytes, scale: float = 2.0) -> bytes:
    """The PNG of a chart's SVG (``spec_bytes(spec, "svg")``): the bytes ``spec_bytes(spec, "png")`` gives."""
    import vl_convert as vlc
    return vlc.svg_to_png(svg.decode(), scale=scale)


# ----------------------------------------------------------------------------- teachers (dashboard)

ARROWS = ACTION_ARROWS   # actions 0 up, 1 right, 2 down, 3 left
GOOD_COLOR, BAD_COLOR, UNKNOWN_COLOR = "#1a9850", "#d73027", "#9e9e9e"


# an arrow pointing up, turned to each move's direction
ARROW_ANGLES = dict(zip(ACTION_ARROWS, (0, 90, 180, 270)))
ARROW_SHAPE = "M0,-1L0.8,0.2L0.3,0.2L0.3,1L-0.3,1L-0.3,0.2L-0.8,0.2Z"   # an arrow in the unit square, pointing up


def policy_chart(walls: np.ndarray, actions: np.ndarray, optimal: np.ndarray, *, zones: list[list[dict]] | None = None,
                 path: list | None = None, title: str = "", cell: int = 9, highlight: tuple[int, int] | None = None,
                 teacher_names: list[str] | None = None, segments: np.ndarray | None = None,
                 select: str | None = None, arrows: tuple = ARROWS) -> alt.Chart:
    """Greedy action per free cell as an arrow (pointing the way it goes) over a tinted cell, green
    where it is optimal, red where not, grey where there is no preference: a red arrow shows which
    way the wrong choice points.

    ``actions``: (n, n) int, -1 where there is no preference (untouched H, uniform policy);
    ``optimal``: (n, n, A) bool, the expert's actions. Zones and the optimal path as in trust maps.
    ``arrows``: the label of each action (a gym env's actions, ``records.ARROW_OF``): the four
    moves are drawn as turned arrows, any other action as its label.
    ``select``: name of a point selection on the cells (fields row, col): a click picks a state.
    """
    n_rows, n_cols = walls.shape
    base = trust_map_chart(walls, path=path, zones=zones, title=title, cell=cell, show_path=bool(path),
                           teacher_names=teacher_names, segments=segments)
    rows, cols = np.nonzero(~walls)
    acts = actions[rows, cols]
    good = np.where(acts >= 0, optimal[rows, cols, np.clip(acts, 0, optimal.shape[2] - 1)], False)
    kind = np.where(acts < 0, "no preference", np.where(good, "optimal", "not optimal"))
    frame = pl.DataFrame({"row": rows, "col": cols, "x": cols + 0.5, "y": rows + 0.5,
                          "x0": cols.astype(float), "x1": cols + 1.0, "y0": rows.astype(float), "y1": rows + 1.0,
                          "arrow": [arrows[a] if a >= 0 else "·" for a in acts],
                          "angle": [ARROW_ANGLES.get(arrows[a], -1) if a >= 0 else -1 for a in acts], "action": kind})
    qx = alt.Scale(domain=[0, n_cols], range=[0, n_cols * cell], nice=False, zero=False)
    qy = alt.Scale(domain=[0, n_rows], range=[0, n_rows * cell], nice=False, zero=False)
    kinds = alt.Scale(domain=["optimal", "not optimal", "no preference"], range=[GOOD_COLOR, BAD_COLOR, UNKNOWN_COLOR])
    color = alt.Color("action:N", title="greedy action", scale=kinds)
    tooltip = ["row:O", "col:O", "arrow:N", "action:N"]
    tint = alt.Chart(frame).mark_rect(opacity=0.22).encode(
        x=alt.X("x0:Q", scale=qx, axis=None), x2="x1:Q", y=alt.Y("y0:Q", scale=qy, axis=None), y2="y1:Q",
        color=color, tooltip=tooltip)
    if select:
        tint = tint.add_params(alt.selection_point(name=select, fields=["row", "col"], on="click", clear=False))
    chosen = frame.filter(pl.col("action") != "no preference")
    moves = alt.Chart(chosen.filter(pl.col("angle") >= 0)).mark_point(
        shape=ARROW_SHAPE, filled=True, opacity=1.0, strokeWidth=0).encode(
        x=alt.X("x:Q", scale=qx, axis=None), y=alt.Y("y:Q", scale=qy, axis=None),
        angle=alt.Angle("angle:Q", scale=None), size=alt.value(max(9.0, (cell * 0.8) ** 2)),
        color=alt.Color("action:N", scale=kinds, legend=None), tooltip=tooltip)
    layers = [base, tint, moves]
    others = chosen.filter(pl.col("angle") < 0)
    if others.height:   # actions that are not moves (a gym env's pick-up, drop-off): their label
        layers.append(alt.Chart(others).mark_text(fontSize=max(6, int(cell * 0.8)), fontWeight="bold",
                                                  baseline="middle").encode(
            x=alt.X("x:Q", scale=qx, axis=None), y=alt.Y("y:Q", scale=qy, axis=None), text="arrow:N",
            color=alt.Color("action:N", scale=kinds, legend=None), tooltip=tooltip))
    if highlight is not None:
        r, c = highlight
        box = pl.DataFrame({"x0": [c], "x1": [c + 1], "y0": [r], "y1": [r + 1]})
        layers.append(alt.Chart(box).mark_rect(fillOpacity=0, stroke="black", strokeWidth=2.5).encode(
            x=alt.X("x0:Q", scale=qx, axis=None), x2="x1:Q", y=alt.Y("y0:Q", scale=qy, axis=None), y2="y1:Q"))
    chart = alt.layer(*layers).resolve_scale(x="independent", y="independent", color="independent",
                                             stroke="independent").properties(title=title)
    # a clickable map renders as SVG: each cell is an element the browser (and a test) can aim at
    return chart.properties(usermeta={"embedOptions": {"renderer": "svg"}}) if select else chart


def action_values_chart(values: dict[str, np.ndarray], optimal: np.ndarray, *, title: str = "",
                        width: int = 150, height: int = 150, labels: list[str] | None = None) -> alt.Chart:
    """Side-by-side bars of per-action values at one state (H_k(s, .), pi(. | s)); optimal bars green.
    ``labels``: one per action (default the maze's arrows and names)."""
    labels = labels or [f"{ARROWS[a]} {ACTION_NAMES[a]}" for a in range(len(ARROWS))]
    rows = []
    for name, vals in values.items():
        for a, v in enumerate(np.asarray(vals, dtype=float)):
            rows.append({"table": name, "action": labels[a],
                         "value": None if np.isnan(v) else float(v),
                         "optimal": "optimal" if optimal[a] else "not optimal"})
    frame = pl.DataFrame(rows)
    finite = [r["value"] for r in rows if r["value"] is not None]
    top = max([1.0] + [abs(v) for v in finite])   # one y scale for every table: H's and pi's bars compare
    bottom = -top if min([0.0] + finite) < 0 else 0.0
    return alt.Chart(frame).mark_bar().encode(
        x=alt.X("action:N", sort=None, title=None),
        y=alt.Y("value:Q", title=None, scale=alt.Scale(domain=[bottom, top])),
        color=alt.Color("optimal:N", scale=alt.Scale(domain=["optimal", "not optimal"], range=[GOOD_COLOR, BAD_COLOR]),
                        title="action"),
        tooltip=["table:N", "action:N", alt.Tooltip("value:Q", format=".4f"), "optimal:N"],
    ).properties(width=width, height=height).facet(column=alt.Column("table:N", title=title or None, sort=None)
                                                   ).resolve_scale(y="shared")


INSIDE_COLOR, OUTSIDE_COLOR = "#d62728", "#1f77b4"   # inside a teacher's zone / outside it


def signals_chart(frame: pl.DataFrame, *, color: str = "signal", facet: str | None = None, title: str = "",
                  swap_episode: int | None = None, y_title: str = "per episode", width: int = 560,
                  height: int = 200, log_y: bool = False, columns: int = 2,
                  colors: dict[str, str] | None = None) -> alt.Chart:
    """Lines of teacher signals over episodes. ``frame``: episode, value, ``color`` (and ``facet``).
    ``colors``: value of ``color`` -> colour (e.g. inside / outside the zone); else each value's group colour."""
    scale = alt.Scale(type="symlog") if log_y else alt.Scale(zero=True)
    base = alt.Chart(frame)
    domain = list(colors) if colors else frame[color].unique(maintain_order=True).to_list()
    rng = list(colors.values()) if colors else [group_color(v) for v in domain]
    layers = [base.mark_line(strokeWidth=1.6).encode(
        x=alt.X("episode:Q", axis=axis_x("episode")), y=alt.Y("value:Q", title=y_title, scale=scale,
                                                               axis=alt.Axis(format="~g", labelOverlap="greedy")),
        color=alt.Color(f"{color}:N", title=color, sort=None, scale=alt.Scale(domain=domain, range=rng)),
        tooltip=["episode:Q", f"{color}:N", alt.Tooltip("value:Q", format=",.3g")])]
    if swap_episode is not None:  # a datum rule shares the lines' data, so it survives faceting
        layers.append(base.mark_rule(color=SWAP_COLOR, strokeDash=[5, 4]).encode(x=alt.datum(swap_episode)))
    if facet is None:
        return alt.layer(*layers).properties(title=title, width=width, height=height)
    return alt.layer(*layers).properties(width=width // columns, height=height).facet(
        facet=alt.Facet(f"{facet}:N", title=None, sort=None), columns=columns).properties(title=title)


# ----------------------------------------------------------------------------- runs in flight

def live_lengths_chart(frame: pl.DataFrame, *, title: str = "", width: int = 620, height: int = 260,
                       colors: dict[str, str] | None = None) -> alt.Chart:
    """Episode lengths of runs in flight (the dashboard's Live view): one line per run, log y with
    labels that never overlap, each run in its group's colour (``colors``: group -> colour, e.g. the
    ``group_color`` of its sparsity, as Compare and the report draw it; else the group's own), the
    run named in the tooltip.

    ``frame``: columns run (label), group (the legend's entry), episode, length.
    """
    groups = frame["group"].unique(maintain_order=True).to_list()
    colors = colors or {}
    axis = alt.Axis(format="~s", labelOverlap="greedy", labelSeparation=4, tickCount=5)
    return alt.Chart(frame).mark_line(strokeWidth=1.4, point=alt.OverlayMarkDef(size=10)).encode(
        x=alt.X("episode:Q", title="episode", axis=alt.Axis(format="d", labelOverlap="greedy", tickMinStep=1)),
        y=alt.Y("length:Q", scale=alt.Scale(type="log"), title="steps to complete the episode", axis=axis),
        color=alt.Color("group:N", title="sparsity",
                        scale=alt.Scale(domain=groups, range=[colors.get(g) or group_color(g) for g in groups]),
                        legend=alt.Legend(orient="right", labelLimit=200)),
        detail="run:N",
        tooltip=["run:N", "episode:Q", alt.Tooltip("length:Q", format=",d")],
    ).properties(title=title, width=width, height=height)


# ----------------------------------------------------------------------------- trust detection (Exp 3 vs Exp 1)

def trust_detection_chart(frame: pl.DataFrame, threshold: float, *, title: str = "", width: int = 200,
                          height: int = 70) -> alt.Chart:
    """Final trust on the final route's cells inside and outside a zone, an Exp 3 group beside its
    Exp 1 control (the paper's Figs 5-7 pairing): one panel per group (a row per ``reading``, in the
    frame's order, a panel per ``sparsity``), in it a row per ``who`` (Exp 3 / Exp 1), a dot per run
    and the mean with its 95% CI per ``where`` (inside / outside the zone), the trust threshold dashed.

    ``frame``: reading, sparsity (text), who, where ('inside the zone' / 'outside the zone'), kind
    ('run' or 'mean'), value, lo, hi (lo and hi on the 'mean' rows). Panels are concatenated, not
    faceted: a row facet sorted by a given order drew the layered panels under the wrong headers."""
    colors = {"inside the zone": INSIDE_COLOR, "outside the zone": OUTSIDE_COLOR}
    color = alt.Color("where:N", title=None, sort=list(colors),
                      scale=alt.Scale(domain=list(colors), range=list(colors.values())),
                      legend=alt.Legend(orient="top"))
    scale = alt.Scale(domain=[0, 1])
    rows = []
    for reading in frame["reading"].unique(maintain_order=True).to_list():
        panels = []
        for s in sorted(frame.filter(pl.col("reading") == reading)["sparsity"].unique().to_list(), key=float):
            data = frame.filter((pl.col("reading") == reading) & (pl.col("sparsity") == s))
            y = alt.Y("who:N", title=None, sort=data["who"].unique(maintain_order=True).to_list())
            enc = {"y": y, "yOffset": alt.YOffset("where:N", sort=list(colors)), "color": color}
            runs = alt.Chart(data.filter(pl.col("kind") == "run")).mark_point(size=14, opacity=0.45, filled=True)
            means = alt.Chart(data.filter(pl.col("kind") == "mean"))
            panels.append(alt.layer(
                runs.encode(x=alt.X("value:Q", title="final trust", scale=scale), **enc),
                means.mark_rule(strokeWidth=2).encode(x=alt.X("lo:Q", scale=scale), x2="hi:Q", **enc),
                means.mark_tick(thickness=2.5, size=12).encode(
                    x=alt.X("value:Q", scale=scale), **enc,
                    tooltip=["who:N", "where:N", alt.Tooltip("value:Q", format=".3f"),
                             alt.Tooltip("lo:Q", format=".3f"), alt.Tooltip("hi:Q", format=".3f")]),
                alt.Chart(data.head(1)).mark_rule(color="#555555", strokeDash=[4, 3]).encode(x=alt.datum(threshold)),
            ).properties(title=f"{reading}, sparsity {s}", width=width, height=height))
        rows.append(alt.hconcat(*panels))
    return alt.vconcat(*rows).properties(title=title)
