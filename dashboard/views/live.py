"""Live: the sweeps and runs of the store that are running or just finished, refreshed every few
seconds inside a fragment (the rest of the page does not rerun): a progress bar per sweep (done /
running / failed / to go, ETA from its own runs' speed), the episode-length curves of the runs in
flight, and for one of them its live Rerun stream and its trust map so far.

Everything shown is what the runs and sweeps publish while in flight (``tirl_logging.live``:
``progress.json`` beside a run's manifest, ``.sweeps/<id>.json``), read fresh at each refresh.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import polars as pl
import streamlit as st

import tirl_logging
from dashboard import charts, data, ui
from dashboard.launching import LIVE
from tirl_core.spec.records import ACTOR_COLOR, group_color
from tirl_logging.live import (decimated, progress_trust_maps, progress_visited, read_progress, read_sweeps,
                               sweep_counts)
from tirl_report import figures

REFRESH_S = 3
RECENT = dt.timedelta(minutes=30)
STATUS_ORDER = ("complete", "failed", "running", "stale", "incompatible", "corrupt")

st.title("Live")
root = data.store_root()
if not root.is_dir():
    st.info(f"`{root}` does not exist yet: launch a sweep from **Launch** or `tirl sweep --out {root}`.",
            icon=":material/info:")
    st.stop()
st.session_state["live_page_runs"] = st.session_state.get("live_page_runs", 0) + 1
st.caption("Sweeps and runs in flight, and the last runs finished in the last 30 minutes, refreshed every "
           f"{REFRESH_S} s without rerunning the page.")
FINISHED_SHOWN = int(st.number_input("finished runs shown beside those in flight", 0, 50, 5, key="live_finished",
                                     help="the latest finished runs (of the last 30 minutes) shown with the runs "
                                          "still running"))


def _age(stamp: str | None) -> dt.timedelta | None:
    try:
        return dt.datetime.now(dt.timezone.utc) - dt.datetime.fromisoformat(stamp)
    except (TypeError, ValueError):
        return None


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "after its first run"
    seconds = int(round(seconds))
    return f"{seconds // 60} min {seconds % 60:02d} s" if seconds >= 60 else f"{seconds} s"


def _sweeps(runs: pl.DataFrame) -> None:
    status_of: dict[str, str] = {}
    for run_id, status in runs.select("run_id", "status").iter_rows():
        old = status_of.get(run_id)
        if old is None or STATUS_ORDER.index(status) < STATUS_ORDER.index(old):
            status_of[run_id] = status
    shown = [d for d in read_sweeps(root) if d.get("status") == "running"
             or ((_age(d.get("finished") or d.get("updated")) or RECENT) < RECENT)][:6]
    if not shown:
        st.caption("No sweep running or finished lately.")
    for doc in shown:
        c = sweep_counts(doc, status_of)
        frac = (c["done"] + c["failed"]) / c["total"] if c["total"] else 1.0
        state = doc.get("status")
        text = (f"sweep {doc.get('sweep_id')} · {state} · {c['done']} done · {c['running']} running · "
                f"{c['failed']} failed · {c['to_go']} to go"
                + (f" · ETA {_duration(c['eta_s'])}" if state == "running" and (c["to_go"] or c["running"]) else ""))
        st.progress(min(1.0, frac), text=text)


def _recent_runs(runs: pl.DataFrame, finished: int) -> list[dict]:
    """The runs in flight (oldest first), then at most ``finished`` of those finished in the last
    30 minutes (the latest first): a sweep of 144 runs does not bury the ones still running."""
    rows = []
    for row in runs.iter_rows(named=True):
        if row["status"] == "running" or (row["status"] in ("complete", "failed")
                                          and (_age(row.get("finished")) or RECENT) < RECENT):
            rows.append(row)
    running = sorted((r for r in rows if r["status"] == "running"), key=lambda r: str(r.get("started")))
    done = sorted((r for r in rows if r["status"] != "running"), key=lambda r: str(r.get("finished")), reverse=True)
    return running + done[:finished]


def _run_label(row: dict) -> str:
    return f"{row['run_id']} ({row['status']}, {data.sparsity_of(row)})"


def _live_link(doc: dict | None) -> None:
    live = (doc or {}).get("live")
    if not live:
        st.caption("Not streamed live (`tirl run --live`, or tick *stream live* when launching).")
        return
    web = live.get("web")
    served = LIVE.viewer.live if LIVE.viewer is not None and LIVE.viewer.proc.poll() is None else None
    if not web and served and served["grpc"] == live.get("grpc"):
        web = served["web"]        # a launch of this dashboard streams to its own web viewer
    if web:
        st.link_button("Open the live Rerun stream", web, icon=":material/live_tv:")
        st.caption("The viewer lists every run streamed to it: pick this one in its recordings panel.")
    else:
        st.code(f"rerun --connect {live['grpc']}", language="bash")


def _trust_so_far(row: dict, doc: dict | None) -> None:
    try:
        maps = progress_trust_maps(doc) if doc else None
    except tirl_logging.StoreError as exc:
        st.caption(f"Its trust map cannot be drawn: {exc}")
        return
    if not maps:
        st.caption("No trust map yet (a run without teacher, or before its first episode).")
        return
    maze_doc = data.attempt(f"the maze of {row['run_id']}", tirl_logging.open_store(root).maze, row["run_id"])
    if maze_doc is None:
        return
    names = doc.get("teachers") or []
    k = st.radio("teacher", list(range(len(maps))), format_func=lambda i: names[i] if i < len(names) else str(i),
                 horizontal=True, key="live_teacher") if len(maps) > 1 else 0
    walls = maze_doc["walls"]
    if maps[k].shape != walls.shape:
        st.caption("Its trust map does not fit its maze document.")
        return
    try:
        visited = progress_visited(doc)     # never-visited cells hatched, as in the Trust view
    except tirl_logging.StoreError:
        visited = None
    chart = charts.figure(figures.trust_map_chart,
        walls, values=np.where(walls, np.nan, maps[k]), path=maze_doc["optimal_path"],
        zones=figures.zone_geometries(maze_doc), segments=maze_doc["wall_segments"], teacher_names=names,
        cell=max(4, min(24, 420 // max(walls.shape))), visited=visited,
        title=f"trust in {names[k] if k < len(names) else k} after episode {doc.get('trust_episode')}"
              + (" (hatched: never visited)" if visited is not None else ""))
    ui.maze_chart(chart, key="live_trust_chart")
    st.caption(f"trust map after episode {doc.get('trust_episode')}"
               + (" (the run is still in flight)" if doc.get("status") == "running" else ""))


@st.fragment(run_every=REFRESH_S)
def live_panel() -> None:
    st.session_state["live_refreshes"] = st.session_state.get("live_refreshes", 0) + 1
    if st.session_state.get("live_store_root") != str(root):   # one Store per session: manifests parsed once
        st.session_state.update(live_store=tirl_logging.open_store(root), live_store_root=str(root))
    try:
        runs = st.session_state["live_store"].runs()
    except data.READ_ERRORS as exc:
        st.error(f"Could not read the store: {data.error_line(exc)}")
        return
    st.subheader("Sweeps")
    _sweeps(runs)
    st.subheader("Runs")
    recent = _recent_runs(runs, FINISHED_SHOWN)
    if not recent:
        st.caption("No run in flight or finished lately.")
    else:
        docs = {r["run_id"]: read_progress(root, Path(r["path"])) for r in recent}
        table = pl.DataFrame([{
            "run": r["run_id"], "status": r["status"],
            "episode": (docs[r["run_id"]] or {}).get("episodes", r.get("episodes")),
            "of at most": (docs[r["run_id"]] or {}).get("episode_budget"),
            "steps": (docs[r["run_id"]] or {}).get("total_steps", r.get("total_steps")),
            "seconds": (docs[r["run_id"]] or {}).get("wall_time_s", r.get("wall_time_s")),
            "last episode length": ((docs[r["run_id"]] or {}).get("lengths") or [None])[-1],
        } for r in recent], infer_schema_length=None)
        st.table(table.head(30))
        group_of = {r["run_id"]: data.sparsity_of(r) for r in recent}    # "sparsity 0.6"
        colors = {group_of[r["run_id"]]: group_color(r["sparsity"]) if r.get("sparsity") is not None else ACTOR_COLOR
                  for r in recent}
        curves = pl.DataFrame([{"run": _run_label(r), "group": group_of[r["run_id"]], "episode": i, "length": v}
                               for r in recent for i, v in decimated((docs[r["run_id"]] or {}).get("lengths") or [])],
                              schema={"run": pl.String, "group": pl.String, "episode": pl.Int64, "length": pl.Int64})
        if curves.height:
            n_running = sum(r["status"] == "running" for r in recent)
            st.altair_chart(figures.live_lengths_chart(
                curves, title=f"episode length: {n_running} run(s) in flight, {len(recent) - n_running} finished",
                colors=colors),
                key="live_curves", theme=None)
        ids = [r["run_id"] for r in recent]
        rows = {r["run_id"]: r for r in recent}
        if st.session_state.get("live_run") not in rows or not st.session_state.get("live_run_picked"):
            st.session_state["live_run"] = ids[0]   # follows the runs in flight until one is picked
        run_id = st.selectbox("run", ids, format_func=lambda rid: _run_label(rows[rid]), key="live_run",
                              on_change=lambda: st.session_state.update(live_run_picked=True))
        row = rows[run_id]
        left, right = st.columns([1, 2])
        with left:
            _live_link(docs.get(run_id))
            if row["status"] == "complete":
                st.markdown(f"[Trust view of this run](trust?run={run_id}) · [Replay](replay?run={run_id})")
        with right:
            _trust_so_far(row, docs.get(run_id))
    st.caption(f"updated {dt.datetime.now().strftime('%H:%M:%S')} · refresh {st.session_state['live_refreshes']} "
               f"· page run {st.session_state['live_page_runs']}")


live_panel()
