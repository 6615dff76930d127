"""Cached reads of the run store for the views, and the state the views share.

Every read goes through ``tirl_logging.open_store(root)``; the views never build a path. Reads are
keyed by ``(root, signature)``: the signature changes when a manifest appears or is rewritten
(a run starts, finishes or fails), so an open dashboard picks up new runs on its next rerun while
every other rerun is served from ``st.cache_data``. Filters (run ids, columns, episode range) are
pushed into the polars scan before ``collect``.

Run ids reaching a read come from the store's own runs table (``known_run``), never straight
from a query parameter or a widget, so no request can name a path outside the store root.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import re
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import polars as pl
import streamlit as st

import tirl_logging
from dashboard import teacher_labels
from tirl_core.spec.config import ADVICE_FIELD, ADVICE_MODELS
from tirl_core.spec.records import ACTION_NAMES, ARROW_OF
from tirl_core.spec.signal_log import HUMAN_TEACHER, sparsity_text
from tirl_core.spec.text import TEXT_CAP, one_line
from tirl_report import metrics as report_metrics
from tirl_report import registry
from tirl_report.figures import zone_geometries

_log = logging.getLogger("tirl.dashboard")
RUNS_ENV = "TIRL_RUNS"
DEFAULT_ROOT = "runs"
SELECTION_KEY = "tirl_selected_runs"
COMPLETE = "complete"
CORRUPT = tirl_logging.store.STATUS_CORRUPT
LIVE_REFRESH_S = 15
RELOAD_LABEL = "Reload store"   # the sidebar button that forgets every cached read (app.py)
# Trust reads every step of a run for its trajectories; past this steps file size it asks first.
LARGE_STEPS_BYTES = 40_000_000
# What a damaged or half-written store can raise while read: shown as a message, never a traceback.
READ_ERRORS: tuple[type[BaseException], ...] = (tirl_logging.StoreError, pl.exceptions.PolarsError, OSError,
                                                ValueError, KeyError, IndexError)
try:  # pyarrow errors are ValueError/OSError subclasses; named here only for clarity when present
    import pyarrow as _pa
    READ_ERRORS += (_pa.ArrowException,)
except ImportError:  # pragma: no cover
    pass


# ----------------------------------------------------------------------------- the store root

def store_root() -> Path:
    """``streamlit run dashboard/app.py -- --runs DIR``, else ``$TIRL_RUNS``, else ``runs/``."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--runs")
    args, _ = parser.parse_known_args(sys.argv[1:])
    root = args.runs or os.environ.get(RUNS_ENV) or DEFAULT_ROOT
    return Path(root).expanduser().resolve()


def store_signature(root: Path) -> str:
    """Names and mtimes of every manifest (hidden working folders included), hashed.

    A stat per run: ~2 ms for 500 runs, cheaper than any read it saves.
    """
    h = hashlib.sha1()
    live = False
    try:
        experiments = sorted((e for e in os.scandir(root) if e.is_dir(follow_symlinks=False)), key=lambda e: e.name)
    except OSError:
        return "missing"
    for exp in experiments:
        try:
            entries = sorted(os.scandir(exp.path), key=lambda e: e.name)
        except OSError:
            continue
        for run in entries:
            try:
                st_ = os.lstat(os.path.join(run.path, "run.json"))  # never through a symlink
            except OSError:
                continue
            h.update(f"{exp.name}/{run.name}:{st_.st_mtime_ns}:{st_.st_size};".encode())
            live = live or run.name.startswith(".")
    if live:  # a run being written turns stale when its process dies, without touching its manifest
        h.update(str(int(time.time() // LIVE_REFRESH_S)).encode())
    return h.hexdigest()


class _SnapshotStore(tirl_logging.Store):
    """A Store that lists the run folders once. ``Store`` re-reads every manifest on each call, and
    ``episodes(run_ids)`` looks each id up with a fresh listing: 25 s for 500 ids. A store object
    here lives for one signature (the manifests it would re-read have not changed), so one listing
    is the same answer."""

    def _list(self):   # every reader lists through it (runs(), episodes(ids), one run's entry)
        cached = getattr(self, "_dashboard_listing", None)
        if cached is None:
            cached = self._dashboard_listing = super()._list()
        return cached


@st.cache_resource(max_entries=4, show_spinner=False)
def _open_store(root: str, signature: str):
    if not Path(root).is_dir():
        raise tirl_logging.StoreError(f"store root {root} does not exist (yet)")
    return _SnapshotStore(root)


def store(root: Path | str | None = None):
    root = Path(root) if root is not None else store_root()
    return _open_store(str(root), store_signature(root))


@dataclass(frozen=True)
class StoreKey:
    """What every cached read is keyed by."""

    root: str
    signature: str


def key(root: Path | None = None) -> StoreKey:
    root = root if root is not None else store_root()
    return StoreKey(str(root), store_signature(root))


def _store_for(k: StoreKey):
    return _open_store(k.root, k.signature)


# ----------------------------------------------------------------------------- errors

def runs_or_stop(k: StoreKey, empty_hint: str) -> pl.DataFrame:
    """The store's runs table; an unreadable or empty store shows its message and stops the page."""
    runs = attempt("the runs of the store", runs_table, k)
    if runs is None:
        st.stop()
    if runs.height == 0:
        st.info(f"No runs in `{k.root}` yet. {empty_hint}", icon=":material/info:")
        st.stop()
    return runs


def attempt(what: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args)``, or None with a clear message in the page when the store cannot answer.

    A damaged store raises StoreError/polars/pyarrow errors (expected, one line); anything else is
    a reader or view bug on some odd run: the page still says what failed and goes on, and the
    traceback goes to the server log.
    """
    try:
        return fn(*args, **kwargs)
    except READ_ERRORS as exc:
        st.error(f"Could not read {md_escape(what)}: {md_escape(error_line(exc))}", icon=":material/error:")
    except Exception as exc:  # noqa: BLE001 - one odd run must not take the page down
        _log.exception("reading %s failed", what)
        st.error(f"Could not read {md_escape(what)} (unexpected {md_escape(error_line(exc))}; traceback in the server "
                 "log)", icon=":material/bug_report:")
    return None


def error_line(exc: BaseException) -> str:
    """An exception on one line for a page or the server log: its type, then its message."""
    return one_line(f"{type(exc).__name__}: {exc}")


# Markdown that can make something of text in mid-line: emphasis, code, links and images, HTML, tables,
# strike-through, LaTeX, autolinks and Streamlit's :icon: / :color[...] directives.
_MARKDOWN_SPECIAL = re.compile(r"([\\`*_{}\[\]()#!|<>~$:])")


def md_escape(text: object, cap: int = TEXT_CAP) -> str:
    """Store text (names, errors, paths) as literal markdown: one line, at most ``cap`` characters,
    every markdown character escaped, so no image is fetched, no link or HTML made, no LaTeX run."""
    return _MARKDOWN_SPECIAL.sub(r"\\\1", one_line(text, cap))


# ----------------------------------------------------------------------------- runs

RUN_ID_COLUMNS = ("run_id", "experiment", "status", "variant", "sparsity", "seed", "teacher_setup", "n_teachers")


@st.cache_data(max_entries=4, show_spinner=False)
def repeated_columns(k: StoreKey) -> list[str]:
    """The config fields of the store's runs table that repeat a key column over every run (a
    ``reading.td_gate`` of ``reading_td_gate``, a ``teachers.0.sparsity`` of ``sparsity``): a table of
    all its columns shows the key column only. Two fields that merely hold equal values
    (``agent.ifr`` and ``agent.alpha_critic``, both 0.6) are both shown. Per store, not per page."""
    runs = runs_table(k)
    keys = [c for c in runs.columns if "." not in c]

    def named_by(key: str, field: str) -> bool:
        last = field.rsplit(".", 1)[-1]
        return key in (field.replace(".", "_"), last) or key.endswith("_" + last)

    def same(a: str, b: str) -> bool:
        return runs[a].cast(pl.String).equals(runs[b].cast(pl.String), null_equal=True)

    return [c for c in runs.columns if "." in c and not runs.schema[c].is_nested()
            and any(named_by(key, c) and same(key, c) for key in keys)]


@st.cache_data(max_entries=8, show_spinner=False)
def runs_table(k: StoreKey) -> pl.DataFrame:
    """One row per run of any status, plus ``variant`` (the reproduction label of its reading)."""
    runs = _store_for(k).runs()
    if runs.height == 0:
        return runs
    if "variant" not in runs.columns:
        runs = report_metrics.with_variant(runs)
    if ADVICE_FIELD in runs.columns:   # a run stored before the advice models is TIRL's: one group with the new
        runs = runs.with_columns(pl.col(ADVICE_FIELD).fill_null(ADVICE_MODELS[0]))
    first = [c for c in RUN_ID_COLUMNS if c in runs.columns]
    return runs.select(first + [c for c in runs.columns if c not in first]).sort("experiment", "run_id")


def known_run(k: StoreKey, run_id: str | None) -> str | None:
    """``run_id`` if the store lists it, else None: the gate for ids from query params and widgets."""
    if not run_id or not isinstance(run_id, str):
        return None
    runs = runs_table(k)
    if runs.height == 0:
        return None
    return run_id if run_id in set(runs["run_id"].to_list()) else None


def run_row(k: StoreKey, run_id: str) -> dict:
    rows = runs_table(k).filter(pl.col("run_id") == run_id)
    return rows.row(0, named=True) if rows.height else {}


def sparsity_of(row: dict) -> str:
    """A run's sparsity in words ("sparsity 0.6", a person's "measured sparsity 0.69", "no teacher")."""
    return sparsity_text(row.get("sparsity"), teacher_labels.is_person(row, HUMAN_TEACHER))


def run_label(row: dict) -> str:
    sp_text = sparsity_of(row)
    return f"{row.get('experiment')} · {sp_text} · seed {row.get('seed')} · {row.get('variant', '')}"


# ----------------------------------------------------------------------------- selection shared by the views

def selected_runs() -> list[str]:
    return list(st.session_state.get(SELECTION_KEY, []))


def set_selected(run_ids: list[str]) -> None:
    st.session_state[SELECTION_KEY] = list(dict.fromkeys(run_ids))


def keep(widget_key: str, default: Any) -> Any:
    """The last value of a widget on another visit of the page (Streamlit drops the state of widgets
    that were not drawn in a run; a plain session key survives page switches)."""
    return st.session_state.get(f"_keep_{widget_key}", default)


def remember(widget_key: str) -> None:
    st.session_state[f"_keep_{widget_key}"] = st.session_state.get(widget_key)


# ----------------------------------------------------------------------------- tables

@st.cache_data(max_entries=32, show_spinner=False)
def episodes(k: StoreKey, run_ids: tuple[str, ...], columns: tuple[str, ...] | None = None,
             episode_range: tuple[int, int] | None = None) -> tuple[pl.DataFrame, dict[str, str]]:
    """Episode rows of ``run_ids`` (only ``columns``, only ``episode_range``), and the runs that could
    not be read with the reason. One damaged file costs its run, not the whole comparison."""
    def scan(ids: list[str]) -> pl.DataFrame:
        lf = _store_for(k).episodes(run_ids=ids)
        if columns is not None:
            names = lf.collect_schema().names()
            lf = lf.select([c for c in dict.fromkeys(("run_id", "episode") + tuple(columns)) if c in names])
        if episode_range is not None:
            lf = lf.filter(pl.col("episode").is_between(episode_range[0], episode_range[1]))
        return lf.collect()

    if not run_ids:
        return pl.DataFrame(), {}
    try:
        frame = scan(list(run_ids))
        return frame.sort("run_id", "episode"), {}
    except READ_ERRORS:
        pass
    good, bad = [], {}
    for rid in run_ids:  # find the damaged ones; the rest still make a comparison
        try:
            good.append(scan([rid]))
        except READ_ERRORS as exc:
            bad[rid] = error_line(exc)
    frame = pl.concat(good, how="diagonal_relaxed") if good else pl.DataFrame()
    return (frame.sort("run_id", "episode") if frame.height else frame), bad


@st.cache_data(max_entries=64, show_spinner=False)
def maze(k: StoreKey, run_id: str) -> dict:
    return _store_for(k).maze(run_id)


@st.cache_data(max_entries=16, show_spinner=False)
def trust_maps(k: StoreKey, run_id: str, teacher: int) -> tuple[np.ndarray, np.ndarray]:
    episodes_, maps = _store_for(k).trust_maps(run_id, teacher)
    return np.asarray(episodes_), np.asarray(maps, dtype=np.float32)


@st.cache_data(max_entries=16, show_spinner=False)
def trajectories(k: StoreKey, run_id: str, teacher: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(episode, state, trust_t{teacher}) of every step of the run: the trust used along the way."""
    col = f"trust_t{teacher}"
    lf = _store_for(k).steps(run_ids=[run_id])
    frame = lf.select("episode", "step", "state", col).collect().sort("episode", "step")
    return (frame["episode"].to_numpy(), frame["state"].to_numpy(),
            frame[col].cast(pl.Float64).to_numpy())


@st.cache_data(max_entries=16, show_spinner=False)
def first_visits(k: StoreKey, run_id: str) -> np.ndarray:
    """Per state, the first episode the agent visited it (-1: never): the visited states at any episode."""
    frame = (_store_for(k).steps(run_ids=[run_id], sort=False).group_by("state").agg(pl.col("episode").min())
             .collect())
    rows, cols = maze(k, run_id)["walls"].shape      # the maze, or a gym env's grid / row of states
    out = np.full(rows * cols, -1, dtype=np.int64)
    out[frame["state"].to_numpy()] = frame["episode"].to_numpy()
    return out


@st.cache_data(max_entries=32, show_spinner=False)
def episode_steps(k: StoreKey, run_id: str, episode: int, columns: tuple[str, ...]) -> pl.DataFrame:
    lf = _store_for(k).steps(run_ids=[run_id]).filter(pl.col("episode") == episode)
    return lf.select(("step",) + tuple(c for c in columns if c != "step")).collect().sort("step")


@st.cache_data(max_entries=32, show_spinner=False)
def h_table(k: StoreKey, run_id: str, episode: int, teacher: int) -> np.ndarray:
    return np.asarray(_store_for(k).h_table(run_id, episode, teacher), dtype=np.float32)


@st.cache_data(max_entries=32, show_spinner=False)
def policy(k: StoreKey, run_id: str, episode: int) -> np.ndarray:
    return np.asarray(_store_for(k).policy(run_id, episode), dtype=np.float32)


@st.cache_data(max_entries=32, show_spinner=False)
def trust_map(k: StoreKey, run_id: str, episode: int, teacher: int) -> np.ndarray:
    return np.asarray(_store_for(k).trust_map(run_id, episode, teacher), dtype=np.float32)


@st.cache_resource(show_spinner=False)
def _kept_metrics() -> dict:
    """Per store root, the per-run metrics computed last (each row with its run's version), the
    signature of the store they were last made whole for (``("whole", root)``), its background job
    (``("job", root)``) and the lock every update takes: the sessions of one server share them."""
    return {"lock": threading.Lock()}


@st.cache_data(max_entries=4, show_spinner="computing the per-run metrics…")
def run_metrics(k: StoreKey) -> pl.DataFrame:
    """Per complete run, every registry metric (``tirl_report.registry.run_table``: the report's
    run_metrics.csv and the SQL view ``run_metrics``), without the final actor's greedy routes. A
    store that changed (a sweep's next run) computes its new and changed runs only
    (``registry.kept_run_table``)."""
    store_ = _store_for(k)
    kept = _kept_metrics()
    with kept["lock"], store_.listed_once():
        runs = report_metrics.load_runs(store_)
        if runs.height == 0:
            return _no_metrics()
        table = registry.kept_run_table(store_, runs, kept.get(k.root), greedy=False)
        kept[k.root] = table          # the runs listed now only: what is kept never outgrows the store
        kept[("whole", k.root)] = k.signature
    return table.drop(registry.VERSION)


# Over many runs to compute (a first visit to a large store, a cluster's week of runs) the Runs view
# shows its table at once, with the metrics kept so far, while a thread computes the others in
# batches (the full grid's 1,370 runs take ~40 s); fewer are computed before the page is drawn.
METRICS_IN_BACKGROUND_FROM = 100     # runs whose metrics are not kept
METRICS_BATCH = 50


@dataclass
class MetricsProgress:
    """Where a store's per-run metrics are: the complete runs listed and, while a thread computes
    them, how many are still to come (``error``: why it stopped)."""

    runs: int
    pending: int = 0
    error: str | None = None


def run_metrics_progress(k: StoreKey) -> tuple[pl.DataFrame, MetricsProgress]:
    """The per-run metrics as ``run_metrics`` gives them, and their progress: computed before it
    returns when fewer than ``METRICS_IN_BACKGROUND_FROM`` runs need computing, else the rows kept
    so far while one thread per store computes the rest (``METRICS_BATCH`` runs at a time)."""
    kept = _kept_metrics()
    with kept["lock"]:
        job = kept.get(("job", k.root))
        # a job at work, or one that failed on this very store (not started again at every rerun)
        if job is not None and (job["thread"].is_alive() or (job["progress"].error and job["signature"] == k.signature)):
            return _kept_rows(kept.get(k.root)), job["progress"]
        whole = kept.get(("whole", k.root)) == k.signature
    if whole:   # this store's table is made (``run_metrics``' cache): no listing of its runs again
        table = run_metrics(k)
        return table, MetricsProgress(table.height)
    store_ = _store_for(k)
    with store_.listed_once():
        runs = report_metrics.load_runs(store_)
        if runs.height == 0:
            return _no_metrics(), MetricsProgress(0)
        versions = registry.run_versions(store_, runs)
    with kept["lock"]:
        job = kept.get(("job", k.root))
        if job is not None and job["thread"].is_alive():   # another session's, started since the look above
            return _kept_rows(kept.get(k.root)), job["progress"]
        have = kept.get(k.root)
        todo = versions.join(registry.still_true(have, versions).select("run_id"), on="run_id", how="anti")["run_id"]
        if todo.len() >= METRICS_IN_BACKGROUND_FROM:
            job = {"progress": MetricsProgress(runs.height, todo.len()), "signature": k.signature}
            job["thread"] = threading.Thread(target=_compute_metrics, args=(k.root, runs, todo.to_list(), job["progress"]),
                                             daemon=True, name="run-metrics")
            kept[("job", k.root)] = job
            job["thread"].start()
            return _kept_rows(have), job["progress"]
    return run_metrics(k), MetricsProgress(runs.height)


def _compute_metrics(root: str, runs: pl.DataFrame, todo: list[str], progress: MetricsProgress) -> None:
    """The background computation of ``run_metrics_progress``: ``todo``'s runs, a batch at a time,
    each batch's rows kept at once. Its own store object (the page's is not shared across threads)."""
    kept = _kept_metrics()
    store_ = _SnapshotStore(root)
    try:
        with store_.listed_once():
            done = set(runs["run_id"].to_list()) - set(todo)
            for start in range(0, len(todo), METRICS_BATCH):
                done.update(todo[start:start + METRICS_BATCH])
                with kept["lock"]:
                    have = kept.get(root)
                part = registry.kept_run_table(store_, runs.filter(pl.col("run_id").is_in(list(done))), have,
                                               greedy=False)
                with kept["lock"]:
                    kept[root] = part
                    progress.pending = max(0, len(todo) - start - METRICS_BATCH)
    except Exception as exc:  # noqa: BLE001 - shown in the page, one line; the traceback goes to the log
        _log.exception("computing the per-run metrics of %s failed", root)
        progress.error = error_line(exc)


def _kept_rows(table: pl.DataFrame | None) -> pl.DataFrame:
    return _no_metrics() if table is None else table.drop(registry.VERSION)


def _no_metrics() -> pl.DataFrame:
    """The per-run metrics of a store without complete runs (or before any is computed)."""
    return pl.DataFrame(schema={"run_id": pl.String})


@st.cache_data(max_entries=32, show_spinner=False)
def run_metrics_of(k: StoreKey, run_id: str) -> dict:
    """The registry metrics of one run (a view that shows one run needs no whole-store pass); {} for
    a run the report leaves out (the teachers suite's)."""
    store_ = _store_for(k)
    runs = report_metrics.load_runs(store_).filter(pl.col("run_id") == run_id)
    if runs.height == 0:
        return {}
    return registry.run_table(store_, runs, greedy=False).row(0, named=True)


def table_bytes(k: StoreKey, run_id: str, table: str) -> int | None:
    """Size of a run's table file (what opening it costs), None when it is not there."""
    from tirl_logging.layout import TABLE_FILES
    try:
        path = Path(_store_for(k).run_dir(run_id)) / TABLE_FILES[table]
        return path.stat().st_size if path.resolve().is_relative_to(Path(k.root).resolve()) else None
    except (OSError, KeyError, tirl_logging.StoreError):
        return None


def recording_path(k: StoreKey, run_id: str) -> Path | None:
    path = _store_for(k).recording_path(run_id)
    if path is None:
        return None
    path = Path(path)
    return path if path.resolve().is_relative_to(Path(k.root).resolve()) else None


# ----------------------------------------------------------------------------- maze helpers

def swap_episodes(maze_doc: dict, teacher: int | None = None) -> list[int]:
    """Episodes where a teacher's behaviour changes (a schedule phase starting after episode 0)."""
    out = set()
    for k, t in enumerate(maze_doc.get("teachers", [])):
        if teacher is not None and k != teacher:
            continue
        for phase in t.get("schedule", []):
            start = int(phase.get("start_episode", 0))
            if start > 0:
                out.add(start)
    return sorted(out)


def teacher_names(maze_doc: dict) -> list[str]:
    return [str(t.get("name", f"teacher {k}")) for k, t in enumerate(maze_doc.get("teachers", []))]


def grid_kind(maze_doc: dict) -> str:
    """How a run's environment is drawn: 'square' (the maze, FrozenLake), 'grid' (another gym grid,
    CliffWalking's 4x12) or 'states' (a gym env without a grid, Taxi: a value per state)."""
    env = maze_doc.get("env")
    if env is not None and env.get("grid") is None:
        return "states"
    rows, cols = np.asarray(maze_doc["walls"]).shape
    return "square" if rows == cols else "grid"


def action_labels(maze_doc: dict) -> list[str]:
    """'↑ up' ... for the maze's actions, a gym env's action names otherwise (arrows where they are moves)."""
    names = maze_doc.get("action_names") or ACTION_NAMES
    return [f"{ARROW_OF[n]} {n}" if n in ARROW_OF else str(n) for n in names]


def action_arrows(maze_doc: dict) -> tuple[str, ...]:
    names = maze_doc.get("action_names") or ACTION_NAMES
    return tuple(ARROW_OF.get(n, str(n)[:1]) for n in names)


def forget_store() -> None:
    """Drop the opened stores and every shared result (the Reload button: ``st.cache_resource``, beside
    the ``st.cache_data`` reads it clears); the Rerun viewer process is not a cache entry."""
    st.cache_resource.clear()


# ----------------------------------------------------------------------------- trust player

@st.cache_data(max_entries=16, show_spinner=False)
def _square_kinds(doc: dict) -> np.ndarray | None:
    """The layout's cell kinds when it draws one state per cell of the player's square grid (FrozenLake's
    holes); None otherwise (the maze's walls are the document's ``walls``)."""
    layout = doc.get("layout")
    if layout is None or not layout.one_state_per_cell or layout.shape != tuple(doc["walls"].shape):
        return None
    return layout.kinds


def kinds_caption(doc: dict) -> str | None:
    """One line naming the layout's cell kinds drawn without a value (FrozenLake's holes, the cliff,
    lava); None when the layout has none but walls."""
    from tirl_core.spec.state_layout import CELL_KINDS
    layout = doc.get("layout")
    if layout is None:
        return None
    names = list(CELL_KINDS)
    shown = [names[c] for c in np.unique(layout.kinds) if names[c] in ("hole", "cliff", "lava")]
    if not shown:
        return None
    return ("Cells drawn in their kind's colour, without a value (the run's layout, maze.json `layout`): "
            + ", ".join(f"{name} {CELL_KINDS[name][1]}" for name in shown) + ".")


def player_payload(k: StoreKey, panels: tuple[tuple[str, int], ...], titles: tuple[str, ...],
                   with_trajectory: bool, canvas_px: int) -> dict:
    """Everything the in-browser trust player needs for ``panels`` ((run_id, teacher) pairs), once."""
    from dashboard.components.trust_player import PlayerPanel, player_payload as build
    built = []
    for (run_id, teacher), title in zip(panels, titles):
        doc = maze(k, run_id)
        eps, maps = trust_maps(k, run_id, teacher)
        maps = np.where(doc["walls"][None], np.nan, maps) if len(eps) else maps
        frame, _ = episodes(k, (run_id,), ("length",))
        series: dict = {}   # the zone means over visited cells come from the maps and the trajectories
        traj, note = None, ""
        if with_trajectory:
            try:
                traj = trajectories(k, run_id, teacher)
            except READ_ERRORS as exc:   # the maps still animate; the page says why the paths are missing
                _log.warning("no trajectories for %s: %s", run_id, error_line(exc))
                note = "no trajectories (steps unreadable): visited cells unknown, the map shows every cell"
        else:
            note = "trajectories not loaded: visited cells unknown, the map shows every cell"
        lengths = None
        if "length" in frame.columns:
            lengths = (frame["episode"].to_numpy(), frame["length"].fill_null(0).to_numpy())
        row = run_row(k, run_id)
        tthr = row.get("agent.trust_threshold")
        built.append(PlayerPanel(title=title, walls=doc["walls"], segments=doc["wall_segments"], episodes=eps, maps=maps,
                                 path=doc["optimal_path"],
                                 start=doc["start"], goal=doc["goal"], teacher=teacher, zones=zone_geometries(doc),
                                 teacher_names=teacher_names(doc), swaps=swap_episodes(doc, teacher),
                                 phases=teacher_labels.phases(doc, teacher, row), series=series, trajectory=traj,
                                 zone_mask=report_metrics.zone_of(doc, teacher), lengths=lengths,
                                 tthr=None if tthr is None else float(tthr), note=note,
                                 kinds=_square_kinds(doc)))
    return build(built, canvas_px=canvas_px)
