"""Widgets the views share: the run picker (selection, query parameter, preferred experiments) and
an episode picker that offers only episodes with stored maps."""

from __future__ import annotations

import numpy as np
import polars as pl
import streamlit as st

from dashboard import charts, data


def runs_with_teacher(k: data.StoreKey) -> pl.DataFrame | None:
    """Complete runs with at least one teacher, restricted to the selection when it has some; None
    (with a message in the page) when there is nothing to show."""
    runs = data.attempt("the runs of the store", data.runs_table, k)
    if runs is None:
        return None
    if runs.height == 0:
        st.info(f"No runs in `{k.root}` yet. `tirl run --preset exp2 --out {k.root}` makes one to look at, "
                f"`tirl reproduce --quick --out {k.root}` a whole grid.", icon=":material/info:")
        return None
    with_teacher = runs.filter((pl.col("status") == data.COMPLETE) & (pl.col("n_teachers").fill_null(0) > 0))
    if with_teacher.height == 0:
        st.info("No complete run with a teacher yet: trust, H and teacher signals exist only for those.",
                icon=":material/info:")
        return None
    chosen = set(data.selected_runs())
    selected = with_teacher.filter(pl.col("run_id").is_in(list(chosen)))
    if chosen and selected.height == 0:
        st.caption("None of the selected runs is a complete run with a teacher: showing every such run.")
    return selected if selected.height else with_teacher


def pick_run(k: data.StoreKey, candidates: pl.DataFrame, key: str, prefer: list[dict], *, label: str = "run",
             where=st) -> str:
    """A run selectbox over ``candidates``. It opens on the ``?run=`` query parameter when the store
    knows that run, else on the last choice, else on the first match of ``prefer`` (column -> value)."""
    rows = {r["run_id"]: r for r in candidates.iter_rows(named=True)}
    ids = list(rows)
    if st.session_state.get(key) not in rows:
        asked = data.known_run(k, st.query_params.get("run"))
        last = data.keep(key, None)
        if asked in rows:
            st.session_state[key] = asked
        elif last in rows:
            st.session_state[key] = last
        else:
            pick = next((r for want in prefer for r in ids
                         if all(rows[r].get(c) == v for c, v in want.items())), ids[0])
            st.session_state[key] = pick
    run_id = where.selectbox(label, ids, key=key, on_change=data.remember, args=(key,),
                             format_func=lambda r: f"{data.run_label(rows[r])}  ({r})")
    data.remember(key)
    st.query_params["run"] = run_id
    return run_id


def pick_episode(label: str, episodes: np.ndarray, default: int, key: str, *, where=st) -> int:
    """A slider over the episodes that have maps (a select slider when maps are thinned)."""
    episodes = np.asarray(episodes, dtype=int)
    if len(episodes) == 0:
        return 0
    wanted = int(st.session_state.get(key, data.keep(key, default)))
    nearest = int(episodes[np.argmin(np.abs(episodes - wanted))])
    st.session_state[key] = nearest          # the widget's value (set here, never also as a default)
    lo, hi = int(episodes[0]), int(episodes[-1])
    if lo == hi:
        where.caption(f"{label}: {lo} (the only episode with maps)")
        return lo
    if len(episodes) == hi - lo + 1:
        value = where.slider(label, lo, hi, key=key, on_change=data.remember, args=(key,))
    else:
        value = where.select_slider(label, episodes.tolist(), key=key, on_change=data.remember, args=(key,))
    return int(value)


def maze_chart(fig: charts.Figure, key: str, where=st, on_select="ignore"):
    """A maze chart (``charts.figure(figures.trust_map_chart, ...)``) at its own pixel size, its spec
    built once for its inputs (``charts``). Streamlit renders Altair with autosize "fit", which
    squeezes the cell grid to make room for the legends while the path/zone overlays keep their pixel
    scale; "pad" keeps the chart as defined (as the report's PNG/SVG export draws it).
    ``on_select="rerun"``: the chart's selections come back (a clicked cell)."""
    return charts.show(fig, key=key, where=where, pad=True, width="content", theme=None, on_select=on_select)


def vega_chart(chart, key: str, where=st, **kwargs):
    """An Altair chart drawn as its Vega-Lite dict without Altair's schema validation: st.altair_chart
    validates the whole layered spec on every rerun (jsonschema, ~0.2 s for Compare's chart); ours are
    built by tirl_report.figures, whose tests render them (vl-convert), so the check adds nothing."""
    return where.vega_lite_chart(chart.to_dict(validate=False), key=key, **kwargs)


def vega_chart_with(spec: dict, datasets: dict, key: str, where=st, **kwargs):
    """A Vega-Lite spec drawn with its named datasets (name -> polars frame) sent beside it as Arrow:
    Streamlit converts a frame in ``datasets`` straight to Arrow, where Altair's ``to_dict`` first
    writes every row as a JSON object (and Streamlit reads them back into a table). The spec can
    then be built once for many tables (``comparisons.chart_spec``)."""
    return where.vega_lite_chart({**spec, "datasets": datasets}, key=key, **kwargs)


def clicked_cell(chart_key: str, selection: str) -> tuple[int, int] | None:
    """The (row, col) last clicked on a maze chart drawn with ``on_select="rerun"`` (None: no click)."""
    state = st.session_state.get(chart_key)
    try:
        points = state.selection[selection] if state is not None else None
    except (AttributeError, KeyError, TypeError):
        return None
    if not points:
        return None
    point = points[0] if isinstance(points, list) else points
    try:
        return int(point["row"]), int(point["col"])
    except (KeyError, TypeError, ValueError):
        return None
