"""DuckDB over a run store: ready views, so SQL needs no project code.

    con = tirl_logging.query.connect("runs")
    tirl_logging.query.run_sql(con, "select experiment, avg(length) from episodes group by 1")

Views (complete runs only, except ``runs``); every view carries the key columns and the run labels
(``labels.LABEL_COLUMNS``: ``variant``, a person's measured sparsities) after them:

- ``runs``: one row per run folder: status, outcome, key columns, labels, counts, times and the
  resolved config flattened (``"agent.tau"``, ``"teachers.0.sparsity"``: quote names with dots);
- ``steps``, ``episodes``: the tables of every complete run (a run without teacher k has nulls in
  the ``_t{k}`` columns), with the columns readers give back (``next_state``, ``followed_t{k}``);
- ``map_changes``: the maps tables as stored (the values that changed since the episode before);
- ``maps``: every map per cell at every episode it was taken at: ``episode``, ``map``, ``teacher``,
  ``cell``, ``row``, ``col``, ``action`` (h and policy; null for trust and v), ``value``;
- ``episode_teachers``: episodes with one row per (episode, teacher) and the per-teacher columns
  without their ``_t{k}`` suffix, for questions over any number of teachers;
- ``cells`` (run_id, cell, row, col, wall, on_optimal_path) and ``zone_cells`` (run_id, teacher,
  name, cell, row, col: the cells inside teacher k's zones), from each run's ``maze.json``.

Only paths the store lists (manifests checked by ``Store``) go into the views (``query_views``);
``connect`` lists the store once and keeps what the views need per run in its ``_catalog`` table;
a shared run's trajectory file and zone masks (``_zone_masks``) are added when a statement's views
first read it (a question of one run never opens the 100 shared runs' manifests). ``connect(views=False)`` (``tirl query``)
leaves the store views, and the ``runs`` table, for the first statement that needs them: a SELECT
reads views of its own.
``relations`` / ``run_sql`` give each statement views over only the runs its filters can touch
(``query_scope``); a plain scan of ``maps`` with a LIMIT is answered a slice of runs and episodes at
a time. A connection's memory is capped (``memory_limit``, no spilling to disk, ``threads``): a
result that does not fit is a one-line error naming the limit.
"""

from __future__ import annotations

import json
import os
import re
import stat
import weakref
from dataclasses import dataclass, replace
from pathlib import Path

import polars as pl

from tirl_core.spec.text import one_line

from . import catalog as C
from . import layout as L
from . import query_scope as QS
from . import query_views as QV
from . import schema as S
from . import trajectories as T
from . import validate as V
from .errors import StoreError
from .labels import LABEL_COLUMNS
from .store import EXTRAS, Store, open_store

VIEWS = (QS.RUNS, *QS.SCOPED_VIEWS)   # the runs table, then the views a statement's scope narrows
# DuckDB's caps for every connection (tirl query, the dashboard): memory bounded by the result, not
# the store, and no spilling (DuckDB spills into <cwd>/.tmp by default: 17 GB once, from one query).
QUERY_MEMORY = "2GB"
QUERY_THREADS = 2
MEMORY_HINT = ("narrow the question (a where clause on run keys, a limit) or raise the limit first: "
               "set memory_limit = '8GB';")
# A plain scan of maps (an ASOF join per slice) grows to slices of about this many dense rows.
SLICE_ROWS = 2_000_000


def _catalog_frame(listing: pl.DataFrame) -> pl.DataFrame:
    """One row per complete run (the first folder of each run id, as ``Store``'s readers take it):
    what the views need (files, grid, run columns), in scan order, from the store's listing alone. A
    shared run (``shared``) gets its trajectory's steps file and zone masks when a statement's views
    first read it (``_SharedRuns``): a question of a few runs never opens the others' manifests."""
    keep = ["run_id", "status", "path", "shared", "episodes", C.GRID, C.MAZE_KEY, C.STAMP,
            *(c.name for c in QV.RUN_COLUMNS if c.name != "run_id" and c.name in listing.columns),
            *(f"{C.LABEL_PREFIX}{c.name}" for c in LABEL_COLUMNS)]
    done = (listing.select(keep).filter(pl.col("status") == L.STATUS_COMPLETE)   # the columns it needs, not ~140
            .unique("run_id", keep="first", maintain_order=True).sort("run_id").with_row_index("index"))
    schema = {"index": pl.Int32, **{c.name: c.dtype for c in QV.RUN_COLUMNS}, "episodes": pl.Int64,
              "size": pl.Int32, "n_cells": pl.Int64, "n_actions": pl.Int32,
              **{f"{t}_file": pl.String for t in L.TABLE_FILES}, "maze_file": pl.String, "zone_at": pl.String,
              "file_episodes": pl.Int64, "maze_key": pl.String, "shared": pl.Boolean, "folder": pl.String,
              "stamp": pl.String}
    # Every run at once: its grid (checked in the bounds any checked maze has: a catalog row is store
    # content) and its files as the listing checked them (its stamp; ``create_views`` proves them
    # against the folder before a statement reads them, ``_proven``).
    grid = pl.col(C.GRID).str.json_decode(pl.List(pl.Int64))
    sep = pl.col("path") + os.sep
    frame = done.with_columns(
        grid.list.get(0, null_on_oob=True).alias("size"), grid.list.get(1, null_on_oob=True).alias("_rows"),
        grid.list.get(2, null_on_oob=True).alias("_cols"), grid.list.get(3, null_on_oob=True).alias("n_actions"),
        grid.list.len().alias("_len"), pl.col("episodes").fill_null(0))
    frame = _stamped_files(frame)
    frame = frame.with_columns((pl.col("_rows") * pl.col("_cols")).alias("n_cells"))
    bad = frame.filter(~((pl.col("_len") == 4) & pl.col("size").is_between(0, V.MAX_MAZE_SIZE)
                         & pl.col("n_cells").is_between(1, V.MAX_STATES) & pl.col("n_actions").is_between(1, V.MAX_ACTIONS))
                       .fill_null(False))
    if bad.height:
        _grid(bad[C.GRID][0], bad["run_id"][0])   # raises: names the first run without a valid grid
    frame = frame.with_columns(
        pl.when(pl.col(C.MAZE_KEY).is_not_null()).then(sep + L.MAZE).alias("maze_file"),
        pl.lit(None, pl.String).alias("zone_at"), pl.lit(None, pl.Int64).alias("file_episodes"),
        pl.col("shared").is_not_null().alias("shared"),
        pl.col("path").alias("folder"), pl.col(C.STAMP).alias("stamp"), pl.col(C.MAZE_KEY).alias("maze_key"),
        *(pl.col(f"{C.LABEL_PREFIX}{c.name}").alias(c.name) for c in LABEL_COLUMNS))
    return frame.select([pl.col(c).cast(t) for c, t in schema.items()])


def _stamped_files(frame: pl.DataFrame) -> pl.DataFrame:
    """``frame`` with ``<table>_file`` per table: the path of the run's table when its stamp
    recorded a regular file there (``catalog.STAMP_MODES``), else null."""
    sep = pl.col("path") + os.sep
    modes = pl.col(C.STAMP).str.extract_groups(C.STAMP_MODES)
    files = []
    for i, name in enumerate(C.STAMPED, 1):
        table = next((t for t, f in L.TABLE_FILES.items() if f == name), None)
        if table is not None:
            mode = modes.struct.field(str(i)).cast(pl.Int64, strict=False)
            regular = ((mode & 0o170000) == stat.S_IFREG).fill_null(False)   # stat.S_ISREG (its S_IFMT mask), per row
            files.append(pl.when(regular).then(sep + name).alias(f"{table}_file"))
    return frame.with_columns(files)


class _SharedRuns:
    """A connection's shared runs (their steps are a trajectory's, cut, with its silent teachers),
    resolved when a statement's views first read them: the trajectory's checked steps file and the
    episodes it holds (``steps_file``, ``file_episodes`` in ``_catalog``), and where their zone
    masks start in ``ZONE_MASKS``' list (one mask of n_cells booleans per (maze document, teacher),
    read and checked once; ``zone_at``). The listing the connection was made from keeps the entries."""

    def __init__(self, store: Store, listing, folders: dict[int, str]) -> None:
        self.store, self.listing = store, listing
        self.folders = folders                      # per shared run's catalog index, its folder
        self.done: dict[int, QV.CatalogRun] = {}    # the shared runs resolved so far
        self.masks: list[bool] = []
        self.zone_at: dict[tuple, list[int]] = {}   # per checked maze document (its digest): per teacher, its mask's start
        self.steps_of: dict[tuple, tuple] = {}      # per (trajectory reference, episodes, steps, grid): its checked
                                                    # steps file and the episodes it holds

    def of(self, con, runs: list[QV.CatalogRun]) -> list[QV.CatalogRun]:
        """``runs`` with every shared one resolved (recorded in the connection's tables)."""
        mine = [r for r in runs if r.index in self.folders]
        if not mine:
            return runs
        todo = [r for r in mine if r.index not in self.done]
        if todo:
            self._resolve(con, todo)
        elif con.execute(f"select len(mask) from {QV.ZONE_MASKS}").fetchall()[0][0] != len(self.masks):
            self._write_masks(con, self.masks)   # a user's transaction rolled the table back
        if len(self.done) == len(self.folders):
            self.listing = None   # every shared run resolved: the listing's rows are not needed again
        return [self.done.get(r.index, r) for r in runs]

    def _resolve(self, con, runs: list[QV.CatalogRun]) -> None:
        """Resolve ``runs`` as one step: nothing is kept of a batch that fails part way (a trajectory
        file that no longer passes its check, an interrupt), so the masks this object holds are always
        the ones ``ZONE_MASKS`` holds."""
        entries = self.listing.by_id({r.run_id for r in runs})
        masks, zone_at, steps_of = list(self.masks), dict(self.zone_at), dict(self.steps_of)
        done, fixed = {}, []
        for r in runs:
            folder = Path(self.folders[r.index])
            e = next(e for e in entries[r.run_id] if e.path == folder)
            m = e.manifest
            ref = (json.dumps(m.get("shared"), sort_keys=True), m.get("episodes"), m.get("total_steps"), e.grid)
            if ref not in steps_of:   # the runs of one trajectory and length read it once
                steps_of[ref] = self.store._shared_file(m, e.grid)
            key = (r.maze_key, e.maze_size, e.n_teachers)
            if key[0] is None or key not in zone_at:
                starts = []
                for states in T.zone_cells(self.store._maze_doc(e.path, e.maze_size, e.n_teachers)):
                    mask = [False] * r.n_cells
                    for state in states.tolist():
                        mask[state] = True
                    starts.append(len(masks))
                    masks += mask
                zone_at[key] = starts
            steps_file, file_episodes = steps_of[ref]
            fixed.append({"index": r.index, "steps_file": str(steps_file), "file_episodes": file_episodes,
                          "zone_at": json.dumps(zone_at[key])})
            done[r.index] = replace(r, files={**r.files, "steps": str(steps_file)}, zone_at=tuple(zone_at[key]),
                                    file_episodes=file_episodes)
        patch = pl.DataFrame(fixed, schema={"index": pl.Int32, "steps_file": pl.String,
                                            "file_episodes": pl.Int64, "zone_at": pl.String})
        con.register("_shared_patch", patch.to_arrow())
        try:
            con.execute(f"update {QV.CATALOG} set steps_file = p.steps_file, file_episodes = p.file_episodes, "
                        f"zone_at = p.zone_at from _shared_patch p where {QV.CATALOG}.index = p.index")
        finally:
            con.unregister("_shared_patch")
        self._write_masks(con, masks)
        self.masks, self.zone_at, self.steps_of = masks, zone_at, steps_of
        self.done.update(done)

    @staticmethod
    def _write_masks(con, masks: list[bool]) -> None:
        con.execute(f"create or replace table {QV.ZONE_MASKS} as select ?::BOOLEAN[] as mask", [masks])


_SHARED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()   # connection -> its _SharedRuns


def _grid(text: str | None, run_id: str) -> tuple[int, int, int, int]:
    """(size, rows, cols, actions) of a listed complete run, in the bounds any checked maze has (a
    catalog row is store content: a forged one names no grid a view could not build)."""
    try:
        grid = json.loads(text or "null")
        size, rows, cols, actions = (int(v) for v in grid)
        if 0 <= size <= V.MAX_MAZE_SIZE and 0 < rows * cols <= V.MAX_STATES and 0 < actions <= V.MAX_ACTIONS:
            return size, rows, cols, actions
    except (TypeError, ValueError):
        pass
    raise StoreError(f"run {run_id!r}: its listing holds no valid grid ({one_line(str(text), 80)}); "
                     "tirl store reindex checks every run again")


def _runs_frame(listing: pl.DataFrame) -> pl.DataFrame:
    """Store.runs() with the run labels after the key columns (every folder, any status)."""
    labels = listing.select([pl.col(f"{C.LABEL_PREFIX}{c.name}").alias(c.name) for c in LABEL_COLUMNS])
    runs = listing.drop(list(EXTRAS))
    keys = [c for c in runs.columns if c in {k.name for k in S.KEY_COLUMNS}]
    at = max(runs.columns.index(c) for c in keys) + 1 if keys else len(runs.columns)
    return pl.concat([runs.select(runs.columns[:at]), labels, runs.select(runs.columns[at:])], how="horizontal")


def _table(con, name: str, frame: pl.DataFrame) -> None:
    con.register(f"{name}_frame", frame.to_arrow())
    con.execute(f"create or replace table {name} as select * from {name}_frame")
    con.unregister(f"{name}_frame")


_CATALOGS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()   # connection -> catalog()


class Catalog:
    """A connection's complete runs (its ``_catalog`` table) in scan order, made into
    ``CatalogRun``s only as far as asked: a statement whose scope names a few runs of 100,000
    builds those few (``of_ids``); iterating builds them all, once."""

    def __init__(self, con) -> None:
        self._con = con
        self._all: list[QV.CatalogRun] | None = None
        self.n_teachers = int(con.execute(f"select coalesce(max(n_teachers), 0) from {QV.CATALOG}").fetchall()[0][0])

    def _runs(self, where: str = "", params: list | None = None) -> list[QV.CatalogRun]:
        frame = self._con.sql(f"select * from {QV.CATALOG} {where} order by index", params=params or None).pl()
        return [QV.CatalogRun(r["index"], r["run_id"], int(r["n_teachers"] or 0), r["episodes"], r["size"],
                              r["n_cells"], r["n_actions"], {t: r[f"{t}_file"] for t in L.TABLE_FILES}, r["maze_file"],
                              r["maze_key"], {c.name: r[c.name] for c in QV.RUN_COLUMNS},
                              None if r["zone_at"] is None else tuple(json.loads(r["zone_at"])), r["file_episodes"])
                for r in frame.iter_rows(named=True)]

    def every(self) -> list[QV.CatalogRun]:
        if self._all is None:
            self._all = self._runs()
        return self._all

    def of_ids(self, run_ids) -> list[QV.CatalogRun]:
        """The runs of ``run_ids`` in scan order."""
        if self._all is not None:
            return [r for r in self._all if r.run_id in run_ids]
        return self._runs("where run_id in (select unnest(?::VARCHAR[]))", [sorted(run_ids)])

    def __iter__(self):
        return iter(self.every())

    def __len__(self) -> int:
        return len(self.every())

    def __getitem__(self, i):
        return self.every()[i]


def catalog(con) -> Catalog:
    """The connection's complete runs (its ``_catalog`` table), in scan order: one ``Catalog`` per
    connection (``connect`` writes the table once; every statement's views need the list)."""
    known = _CATALOGS.get(con)
    if known is None:
        known = _CATALOGS[con] = Catalog(con)
    return known


# How a statement refused for a run that changed since its connection listed the store ends (the
# dashboard says its own way of listing again).
RELIST_HINT = "connect again to query the store as it is"
# connection -> (store, each run's (index, folder, stamp) as listed, the run indices proven)
_PROVEN: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _proven(con, runs: list[QV.CatalogRun]) -> None:
    """The catalog's trust rule for the SQL reader (DuckDB opens the files itself): before a view
    reads a run, its folder's stamp (every file a reader opens) is the one it was listed with, once
    per connection. A run that changed is checked again (and catalogued so); one that is no longer
    a complete result, or is another one than the connection listed (its grid, teachers, episodes,
    shared trajectory or files differ: the views were made for those), stops the statement with one line."""
    store, listed, proven = _PROVEN[con]
    todo = [r for r in runs if r.index not in proven]
    if not todo:
        return
    stamps = {i: (f, s) for i, f, s in listed.filter(pl.col("index").is_in([r.index for r in todo])).iter_rows()}
    for r in todo:
        folder, as_listed = stamps[r.index]
        now = C.stamp_now(folder)
        if now != as_listed:
            entry = store._recheck(Path(folder), now)
            if entry.status != L.STATUS_COMPLETE:
                why = f" ({entry.error})" if entry.error else ""
                raise StoreError(one_line(f"run {r.run_id!r} changed since the store was listed and is {entry.status} "
                                          f"now{why}: {RELIST_HINT}"))
            listed_as = (r.run_id, (r.size, r.n_cells, r.n_actions), r.n_teachers, r.episodes,
                         r.index in _SHARED[con].folders, C.regular_files(as_listed))
            size, rows, cols, actions = entry.grid
            if (entry.run_id, (size, rows * cols, actions), entry.n_teachers, entry.manifest.get("episodes"),
                    T.shared_of(entry.manifest) is not None, C.regular_files(now)) != listed_as:
                raise StoreError(one_line(f"run {r.run_id!r} was written again since the store was listed (another "
                                          f"complete result): {RELIST_HINT}"))
        proven.add(r.index)


def create_views(con, runs: list[QV.CatalogRun], n_all: int, names: dict[str, str] | None = None, *,
                 next_state: bool = True, inner: dict[str, dict] | None = None, needed: set[str] | None = None) -> None:
    """The store views over ``runs`` (``names``: view -> the name to create it under, as temp views;
    ``inner``: per view, the conditions applied in its scans; ``needed``: the run columns a statement
    can read; see ``query_views``), once their folders are proven (``_proven``)."""
    _proven(con, runs)
    runs = _SHARED[con].of(con, runs)
    kind = "temp view" if names is not None else "view"
    names = names if names is not None else {v: v for v in VIEWS if v != "runs"}
    inner = inner or {}
    sql = {"steps": lambda: QV.table_sql(S.STEPS, runs, n_all, next_state=next_state, needed=needed,
                                         **inner.get("steps", {})),
           "episodes": lambda: QV.table_sql(S.EPISODES, runs, n_all, needed=needed),
           "map_changes": lambda: QV.table_sql(S.MAPS, runs, n_all, needed=needed),
           "maps": lambda: QV.maps_sql(runs, needed=needed, **inner.get("maps", {})),
           # the connection's reads its episodes view (a statement's may have none)
           "episode_teachers": lambda: QV.episode_teachers_sql(runs, n_all, needed,
                                                               None if kind == "temp view" else "episodes"),
           "cells": lambda: QV.cells_sql(runs), "zone_cells": lambda: QV.zone_cells_sql(runs)}
    for view, name in names.items():
        con.execute(f"create or replace {kind} {QV.quote(name)} as {sql[view]()}")


_LATER: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()   # connection -> its store views wait
_RUNS_LATER: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()   # connection -> its runs table's frame, waiting
RUNS_NAME = re.compile(rf"\b{QS.RUNS}\b", re.IGNORECASE)


TRANSACTION_START = re.compile(r"\s*(begin|start\s+transaction)\b", re.IGNORECASE)


def _on_demand_tables(con, sql: str) -> None:
    """The connection's ``runs`` table, made when a statement of a ``views=False`` connection could
    read it (names it, or reads the connection's metadata): a copy of every run folder's row and
    config columns (~1 s at 100,000 runs) that a question of episodes or steps never needs.
    Before a person's transaction begins, the runs table and the store views are made at once: made
    inside it, a rollback would take them back (and the connection has let go of what makes them)."""
    if con in _RUNS_LATER and (RUNS_NAME.search(sql) or METADATA.search(sql) or TRANSACTION_START.match(sql)):
        _table(con, QS.RUNS, _RUNS_LATER.pop(con))
    if con in _LATER and TRANSACTION_START.match(sql):
        store_views(con)


STORE_VIEW_NAMES = re.compile(r"\b(" + "|".join(QS.SCOPED_VIEWS) + r")\b", re.IGNORECASE)
# Statements that list what the connection holds (``show tables``, ``information_schema.columns``):
# they see the store views only where the views exist, whatever names they write.
METADATA = re.compile(r"\b(show|describe|summarize|pragma|information_schema|pg_catalog|duckdb_\w+)\b",
                      re.IGNORECASE)


def connect(store: Store | str | Path, database: str = ":memory:", *, memory_limit: str = QUERY_MEMORY,
            threads: int = QUERY_THREADS, views: bool = True):
    """A DuckDB connection with the store's views (see the module doc). Needs the ``duckdb`` package.
    ``views`` false (``tirl query``): the store views are created when a statement ``statement`` runs
    without views of its own names one (a SELECT reads views of its own: binding the store's seven
    is ~0.3 s of a command that answers in a second), and the ``runs`` table when a statement may
    read it (``_on_demand_tables``)."""
    import duckdb
    store = store if isinstance(store, Store) else open_store(store)
    con = duckdb.connect(database, config={"autoinstall_known_extensions": "false"})
    con.execute("set temp_directory = ''")
    con.execute(f"set memory_limit = {QV.literal(memory_limit)}")
    con.execute(f"set threads = {int(threads)}")
    con.execute("set enable_progress_bar = false")
    con.execute("set parquet_metadata_cache = true")
    # The maps view's ASOF join: DuckDB turns one with a small estimated left side into a nested loop
    # (left x right comparisons: 23 s for one 60x60 run's first episode), whatever the right side holds.
    con.execute("set asof_loop_join_threshold = 0")
    with store.listed_once():   # the shared runs, resolved later, keep the listing's entries
        listing = store.listing()
        frame = _catalog_frame(listing)
        shared = dict(frame.filter("shared").select("index", "folder").iter_rows())
        _SHARED[con] = _SharedRuns(store, store._list(), shared)
    if views:
        _table(con, QS.RUNS, _runs_frame(listing))
    else:   # 100,000 folders x every config column: copied into DuckDB only for a statement that may read it
        _RUNS_LATER[con] = _runs_frame(listing)
    _table(con, QV.CATALOG, frame.drop("folder", "stamp"))   # (the stamps stay here: ~150 bytes a run)
    _PROVEN[con] = (store, frame.select("index", "folder", "stamp"), set())
    con.execute(f"create table {QV.ZONE_MASKS} as select ?::BOOLEAN[] as mask", [[]])   # filled by _SharedRuns
    # one row: per run column its values in catalog order (the frame is in it), made by polars (DuckDB's
    # list(... order by index) of 100,000 runs took 0.25 s)
    _table(con, QV.RUN_LISTS, frame.sort("index").select([pl.col(c.name).implode() for c in QV.RUN_COLUMNS]))
    if views:
        store_views(con)
    else:
        _LATER[con] = True
    return con


def _needs_store_views(con, sql: str) -> bool:
    """Could ``sql``, run without views of its own, read a store view? A statement that is no SELECT
    and names one; a SELECT only through a name its scope does not take (``memory.main.steps``);
    any statement that reads the connection's own metadata (``METADATA``)."""
    if METADATA.search(sql):
        return True
    if not STORE_VIEW_NAMES.search(sql):
        return False
    tree = QS.parse(con, sql)
    if tree is None:
        return True
    return any(node.get("type") == "BASE_TABLE" and node.get("table_name", "").lower() in QS.SCOPED_VIEWS
               for node in QS._nodes(tree))


def store_views(con) -> None:
    """The connection's store views (``VIEWS``, over every complete run)."""
    _LATER.pop(con, None)
    runs = catalog(con)
    create_views(con, runs.every(), runs.n_teachers)


# ----------------------------------------------------------------------------- one statement's views

def _pruned(use: QS.ViewUse, everything: Catalog) -> list[QV.CatalogRun]:
    """The runs a view's references may read (every run unless the scope narrowed them)."""
    if use.run_ids is None or use.run_ids is QS.ALL:
        return everything.every()
    return everything.of_ids(use.run_ids)


def _inner(view: str, use: QS.ViewUse, lo_hi: tuple[int, int] | None = None) -> dict:
    """The conditions a statement's view applies in its scans (see query_views)."""
    if view == "steps":
        where = [sql for cols, sql in use.inner]
        return {"where": " and ".join(f"({w})" for w in where)} if where else {}
    if view != "maps":
        return {}
    taken = [sql for cols, sql in use.inner if cols <= {"episode", "map", "teacher"}]
    changes = [sql for cols, sql in use.inner if cols <= {"map", "teacher", "cell", "action"}]
    bound = use.episode_bound
    if lo_hi is not None:
        taken.append(f"episode >= {lo_hi[0]} and episode < {lo_hi[1]}")
        bound = lo_hi[1] - 1 if bound is None else min(bound, lo_hi[1] - 1)
    if bound is not None:
        changes.append(f"episode <= {bound}")
    join = lambda parts: " and ".join(f"({p})" for p in parts) or None  # noqa: E731
    return {"taken": join(taken), "changes": join(changes)}


def scoped(con, sql: str, *, count_only: bool = False, create: bool = True) -> tuple[str, QS.Scope | None, list]:
    """``sql`` rewritten on views of its own over the runs it can touch (created here unless
    ``create`` is false: ``create_scope_views``), its scope and the catalog; ``sql`` itself when it
    names no store view."""
    _on_demand_tables(con, sql)
    scope = QS.scope(con, sql, count_only=count_only)
    if scope is None:
        return sql, None, []
    everything = catalog(con)
    if create:
        create_scope_views(con, scope, everything)
    return scope.sql, scope, everything


def create_scope_views(con, scope: QS.Scope, everything: Catalog) -> None:
    n_all = everything.n_teachers
    for view, name in scope.views.items():
        use = scope.uses[view]
        create_views(con, _pruned(use, everything), n_all, {view: name}, next_state=scope.next_state,
                     inner={view: _inner(view, use)}, needed=scope.columns)


def _slices(view: str, runs: list[QV.CatalogRun]):
    """(runs, episode range or None) slices of a view, each about four times the one before: runs
    (1, 4, 16...), and for maps (an ASOF join per slice) a first episode of the first run, then
    more of its episodes, then runs, by their dense rows (cells x values x maps per episode)."""
    if view != "maps":
        at, size = 0, 1
        while at < len(runs):
            yield runs[at:at + size], None
            at, size = at + size, size * 4
        return
    budget = SLICE_ROWS // 64
    per_episode = lambda r: r.n_cells * (1 + r.n_actions) * (r.n_teachers + 1)  # noqa: E731
    rest = list(runs)
    if rest:
        first = rest.pop(0)
        episodes = max(first.episodes, 1)
        lo = 0
        while lo < episodes:
            hi = min(episodes, lo + max(1, budget // max(1, per_episode(first))))
            yield [first], (lo, hi)
            lo, budget = hi, min(SLICE_ROWS, budget * 4)
    batch, rows = [], 0
    for r in rest:
        batch.append(r)
        rows += per_episode(r) * max(r.episodes, 1)
        if rows >= budget:
            yield batch, None
            batch, rows, budget = [], 0, min(SLICE_ROWS, budget * 4)
    if batch:
        yield batch, None


def sliced(con, scope: QS.Scope, everything: list[QV.CatalogRun], rows: int, deadline: float | None = None):
    """The first ``rows`` rows of a plain scan of one view (``scope.simple``), a slice of runs (and
    of maps' episodes) at a time: any rows of such a scan are its answer, and a slice's view is
    small (maps: a small ASOF join; every view: a few literals). Past ``deadline``
    (``time.monotonic``) it stops between slices as an interrupted query would."""
    import time

    import duckdb
    import pyarrow as pa
    view, limit, offset = scope.simple
    name, use = scope.views[view], scope.uses[view]
    runs = _pruned(use, everything)
    n_all = everything.n_teachers
    want = offset + rows
    unlimited = QS.without_limit(con, scope.sql)
    parts, got = [], 0
    for batch, lo_hi in _slices(view, runs):
        if deadline is not None and time.monotonic() > deadline:
            raise duckdb.InterruptException("INTERRUPT Error: Interrupted!")
        create_views(con, batch, n_all, {view: name}, next_state=scope.next_state,
                     inner={view: _inner(view, use, lo_hi)}, needed=scope.columns)
        part = con.sql(unlimited).limit(want - got).to_arrow_table()
        parts.append(part)
        got += part.num_rows
        if got >= want:
            break
    if not parts:   # no run to read: the view without rows
        create_views(con, [], n_all, {view: name}, next_state=scope.next_state, needed=scope.columns)
        parts.append(con.sql(unlimited).to_arrow_table())
    return pa.concat_tables(parts).slice(offset, rows)


def statement(con, sql: str, *, rows: int | None = None, deadline: float | None = None):
    """One statement run on its own views: a relation (None for a statement without a result). A
    plain scan of one view with a LIMIT (or ``rows``: the caller wants at most that many) is answered
    slice by slice and comes back materialized (``deadline``: see ``sliced``). DuckDB's errors are
    raised as they are (``relations`` makes them one line)."""
    text, scope, everything = scoped(con, sql, create=False)
    if scope is None:
        if con in _LATER and _needs_store_views(con, sql):   # e.g. create table ... as select ... from steps
            store_views(con)
        return con.sql(sql)
    if scope.simple is not None:
        limit = scope.simple[1]
        cap = limit if rows is None else (rows if limit is None else min(limit, rows))
        if cap is not None:
            return con.from_arrow(sliced(con, scope, everything, cap, deadline))
    create_scope_views(con, scope, everything)
    return con.sql(text)


def drop_statement_views(con) -> None:
    """Drop the views statements made for themselves (a long-lived connection, the dashboard's, calls
    this once it has fetched a result: each is a few hundred kB of SQL over a large store)."""
    rows = con.execute("select view_name from duckdb_views() where temporary and starts_with(view_name, ?)",
                       [QS.VIEW_PREFIX]).fetchall()
    for (name,) in rows:
        con.execute(f"drop view if exists temp.{QV.quote(name)}")


def row_count(con, sql: str) -> int:
    """How many rows ``sql`` (one SELECT) gives, without reading what the count does not need (its
    star does not bring back the next_state window). DuckDB's errors are raised as they are."""
    text, _, _ = scoped(con, f"select count(*) from ({sql}\n)", count_only=True)
    return int(con.execute(text).fetchall()[0][0])


# ----------------------------------------------------------------------------- SQL text

def split_statements(text: str) -> list[tuple[str, str]]:
    """(title, statement) per top-level ``;``-separated statement; the title is the first line of the
    last ``--`` comment block before the statement (empty when there is none). Quotes and comments
    are honoured."""
    out, start, i, n = [], 0, 0, len(text)
    while i < n:
        ch = text[i]
        if ch in "'\"":
            end = text.find(ch, i + 1)
            while end != -1 and text[end + 1:end + 2] == ch:  # doubled quote inside
                end = text.find(ch, end + 2)
            i = n if end == -1 else end + 1
        elif text.startswith("--", i):
            end = text.find("\n", i)
            i = n if end == -1 else end + 1
        elif text.startswith("/*", i):
            end = text.find("*/", i + 2)
            i = n if end == -1 else end + 2
        elif ch == ";":
            out.append(text[start:i])
            start = i = i + 1
        else:
            i += 1
    out.append(text[start:])
    result = []
    for chunk in out:
        lines = chunk.strip().splitlines()
        body = "\n".join(ln for ln in lines if not ln.strip().startswith("--")).strip()
        if not body:
            continue
        title, block_start = "", True  # the first line of the last comment block before the statement
        for ln in lines:
            text = ln.strip()
            if text.startswith("--"):
                if block_start:
                    title, block_start = text[2:].strip(), False
            elif text:
                break
            else:
                block_start = True
        result.append((title, body))
    return result


def sql_error(title: str, exc: BaseException) -> StoreError:
    """A DuckDB error on one line; running out of memory names the limit and what to do."""
    import duckdb
    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    where = f"SQL{f' ({title})' if title else ''}"
    if isinstance(exc, duckdb.OutOfMemoryException):
        used = re.search(r"\(([^()/]+)/([^()/]+) used\)", first)
        limit = used.group(2).strip() if used else f"{QUERY_MEMORY} unless set otherwise"
        return StoreError(f"{where}: the query needs more memory than DuckDB's memory_limit ({limit}; nothing "
                          f"spills to disk): {MEMORY_HINT}")
    return StoreError(f"{where}: {first}")


def relations(con, text: str):
    """(title, relation or None) for every statement of ``text``, executed in order, each on views
    over the runs it can touch (``statement``); DuckDB errors (here or when the caller fetches, see
    ``fetch``) become one-line StoreErrors."""
    import duckdb
    for title, sql in split_statements(text):
        try:
            rel = statement(con, sql)
        except duckdb.Error as exc:
            raise sql_error(title, exc) from None
        yield title, rel


def fetch(title: str, fn, *args):
    """``fn(*args)`` (a relation's ``pl``, ``write_csv``...), its DuckDB errors as StoreErrors."""
    import duckdb
    try:
        return fn(*args)
    except duckdb.Error as exc:
        raise sql_error(title, exc) from None


def run_sql(con, text: str) -> list[tuple[str, pl.DataFrame | None]]:
    """Every statement of ``text``; a statement with a result gives a polars DataFrame."""
    return [(title, None if rel is None else fetch(title, rel.pl)) for title, rel in relations(con, text)]


# A result a page (or a terminal) receives is capped in rows *and* bytes: DuckDB's memory_limit covers
# its own buffers only, and `select repeat('x', 10000000) from range(200)` once drove a server past
# 9 GB converting the result. It is read a batch at a time and cut where either cap is reached.
RESULT_MAX_BYTES = 64 << 20
RESULT_BATCH_ROWS = 64
CLI_MAX_ROWS = 1_000_000      # a printed table shows its head and tail: more rows only cost memory


@dataclass(frozen=True)
class Capped:
    """What a capped fetch kept and why it stopped (``cut``: None, "rows" or "bytes")."""

    frame: pl.DataFrame
    cut: str | None
    nbytes: int

    def message(self, max_bytes: int = RESULT_MAX_BYTES) -> str | None:
        """One line saying what was dropped (None when nothing was)."""
        if self.cut != "bytes":
            return None
        return (f"The result was cut after {self.frame.height:,} rows ({self.nbytes / 2**20:.1f} MB): the rest "
                f"would pass the {max_bytes / 2**20:.0f} MB a result may hold; select fewer or shorter columns.")


def capped_fetch(rel, rows: int, max_bytes: int = RESULT_MAX_BYTES) -> Capped:
    """At most ``rows`` rows and ``max_bytes`` bytes (Arrow buffers) of ``rel``, read in small batches."""
    import pyarrow as pa
    reader = rel.to_arrow_reader(RESULT_BATCH_ROWS)
    kept, n, size, cut = [], 0, 0, None
    for batch in reader:
        if n + batch.num_rows > rows:
            batch, cut = batch.slice(0, rows - n), "rows"
        if size + batch.nbytes <= max_bytes:
            size += batch.nbytes
        else:               # the rows of this batch that still fit, one at a time
            take = 0
            while take < batch.num_rows and size + batch.slice(take, 1).nbytes <= max_bytes:
                size += batch.slice(take, 1).nbytes
                take += 1
            batch, cut = batch.slice(0, take), "bytes"
        kept.append(batch)
        n += batch.num_rows
        if cut is not None:
            break
    table = pa.Table.from_batches(kept, schema=reader.schema)
    return Capped(pl.from_arrow(table) if table.num_columns else pl.DataFrame(), cut, size)


def write(rel, fmt: str, path: Path, title: str = "") -> None:
    """A result as csv, parquet or json (an array of objects) at ``path``: written, then renamed."""
    from tirl_core.spec.atomic_file import replace_from_temp
    path = Path(path)

    def fill(tmp: Path) -> None:
        if fmt in ("table", "csv"):
            fetch(title, rel.write_csv, str(tmp))
        elif fmt == "parquet":
            fetch(title, rel.write_parquet, str(tmp))
        else:
            view = "_tirl_result"
            fetch(title, rel.create_view, view)
            fetch(title, rel.query, view, f"copy {view} to {QV.literal(str(tmp))} (format json, array true)")
    try:
        replace_from_temp(path, fill)
    except OSError as exc:
        raise StoreError(f"cannot write {path}: {exc.strerror or exc}") from None


def text(rel, fmt: str, title: str = "") -> str:
    """A result as csv or json text."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"result.{fmt}"
        write(rel, fmt, out, title)
        return out.read_text()
