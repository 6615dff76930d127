"""The chosen episode of a run whose environment the in-browser player does not draw (a gym env's
non-square grid, CliffWalking's 4x12, or a state list, Taxi): the trust map with never-visited
cells hatched and the episode's trajectory coloured by the trust used along it, as Altair charts."""

from __future__ import annotations

import numpy as np
import polars as pl
import streamlit as st

from dashboard import charts, data, teacher_labels, ui
from tirl_logging.layout import wall_segments
from tirl_report import figures, metrics


def episode_panels(k: data.StoreKey, panels: list[tuple[str, int]], titles: tuple[str, ...], docs: dict,
                   episode: int) -> None:
    for (rid, t), title in zip(panels, titles):
        doc = docs[rid]
        if len(panels) > 1:
            st.markdown(f"**{data.md_escape(title)}**")
        left, right = st.columns(2)
        tmap = data.attempt(f"the trust map of {rid} at episode {episode}", data.trust_map, k, rid, episode, t)
        steps = data.attempt(f"the steps of {rid} at episode {episode}", data.episode_steps, k, rid, episode,
                             ("state", f"trust_t{t}"))
        first = data.attempt("the visited states", data.first_visits, k, rid)
        zones = figures.zone_geometries(doc)
        n_rows, n_cols = doc["walls"].shape
        cell = max(3, min(24, 340 // max(n_rows, n_cols)))
        name = data.teacher_names(doc)[t]
        if data.grid_kind(doc) == "states":   # a gym env without a grid (Taxi): one value per state
            states = steps["state"].to_numpy() if steps is not None and steps.height else np.zeros(0, int)
            layout = doc["layout"]
            if layout.kind == "factored":     # Taxi, Minigrid: their grid first, the states' means per cell
                layout_panels(doc, layout, tmap, first, episode, states, steps, t, name, rid, left, right)
            ui.maze_chart(charts.figure(figures.state_values_chart,
                np.full(doc["walls"].size, np.nan) if tmap is None else tmap, zone=metrics.zone_of(doc, t),
                free=~doc["walls"], title=f"trust in {name} per state after episode {episode} "
                f"(rings: the {len(states)} steps of the episode)",
                trajectory=(states, steps[f"trust_t{t}"].cast(pl.Float64).to_numpy() if len(states) else states)),
                key=f"trust_states_{rid}_{t}", where=st)
            continue
        walls = _drawn_dark(doc)
        if tmap is not None:
            visited = None if first is None else ((first >= 0) & (first <= episode)).reshape(n_rows, n_cols)
            ui.maze_chart(charts.figure(figures.trust_map_chart,
                walls, values=np.where(walls, np.nan, tmap), path=doc["optimal_path"], zones=zones,
                title=f"trust in {name} after episode {episode} (hatched: never visited)", visited=visited,
                segments=doc["wall_segments"], teacher_names=data.teacher_names(doc), cell=cell),
                key=f"trust_map_{rid}_{t}", where=right)
        if steps is not None and steps.height:
            states = steps["state"].to_numpy()
            ui.maze_chart(charts.figure(figures.trust_map_chart,
                walls, path=doc["optimal_path"], zones=zones, trajectory=list(zip(*np.divmod(states, n_cols))),
                trajectory_values=steps[f"trust_t{t}"].cast(pl.Float64).to_numpy(),
                title=f"trust along the trajectory of episode {episode} ({steps.height} steps)",
                segments=doc["wall_segments"], teacher_names=data.teacher_names(doc), cell=cell),
                key=f"trust_traj_{rid}_{t}", where=left)
        elif steps is not None:
            left.info(f"No steps stored for episode {episode}.")
        if walls is not doc["walls"]:
            st.caption("Dark cells: walls and the layout's " + ", ".join(_dark_kinds(doc)) + " (no value drawn).")
        label = teacher_labels.label_at(teacher_labels.phases(doc, t, data.run_row(k, rid)), episode)
        if label:
            st.caption(f"teacher at episode {episode}: {label}")


def _dark_kinds(doc: dict) -> list[str]:
    from tirl_core.spec.state_layout import CELL_KINDS
    names = list(CELL_KINDS)
    return [names[c] for c in np.unique(doc["layout"].kinds) if names[c] in ("hole", "cliff", "lava")]


def _drawn_dark(doc: dict) -> np.ndarray:
    """The cells drawn dark, without a value: the document's walls, and on a one-state-per-cell layout
    of the same grid its holes, cliff or lava (CliffWalking's cliff)."""
    layout = doc.get("layout")
    if layout is None or not layout.one_state_per_cell or layout.shape != tuple(doc["walls"].shape) \
            or not _dark_kinds(doc):
        return doc["walls"]
    return doc["walls"] | layout.wall_cells()


def layout_panels(doc: dict, layout, tmap, first, episode: int, states: np.ndarray, steps, t: int, name: str,
                  rid: str, left, right) -> None:
    """A factored layout's grid (the run's maze.json ``layout``): the trust map as each cell's mean over
    its states visited by then (hatched: none of them yet), the episode's trajectory at its cells."""
    segments = None if layout.east is None else wall_segments(layout.east, layout.south)
    cell = max(6, min(40, 340 // max(layout.shape)))
    walls = layout.wall_cells()
    right.caption(f"{layout.n_states} states drawn on a {layout.describe()}: a cell shows the mean over its "
                  "states visited so far; the chart below has every state.")
    if tmap is not None:
        seen = (np.zeros(layout.n_states, bool) if first is None
                else ((first >= 0) & (first <= episode)).ravel()[:layout.n_states])
        values = layout.to_cells(np.asarray(tmap, np.float64).ravel(), seen if seen.any() else None)
        ui.maze_chart(charts.figure(figures.trust_map_chart,
            walls, values=np.where(walls, np.nan, values), show_path=False, segments=segments, cell=cell,
            visited=layout.cell_mask(seen), title=f"trust in {name} after episode {episode} (hatched: never visited)"),
            key=f"trust_layout_{rid}_{t}", where=right)
    if len(states):
        rows, cols = np.divmod(layout.cell[states], layout.cols)
        ui.maze_chart(charts.figure(figures.trust_map_chart,
            walls, show_path=False, segments=segments, cell=cell, trajectory=list(zip(rows, cols)),
            trajectory_values=steps[f"trust_t{t}"].cast(pl.Float64).to_numpy(),
            title=f"trust along the trajectory of episode {episode} ({len(states)} steps)"),
            key=f"trust_layout_traj_{rid}_{t}", where=left)
