"""Readers of a run store: the list of runs (from manifests), LazyFrames over many runs, maps and mazes.

Only complete runs are results: ``steps`` / ``episodes`` / ``maps`` and the map readers refuse the
others, and ``runs()`` lists every folder with its status. Every path a reader opens is found by
listing the store root and opened below it without following a symlink (``layout.open_in_store``);
a run id is never joined into a path. Every manifest is checked field by field (``validate``) and a
run is its folder: a manifest that lies about its run, a symlink, a table that is not a Parquet
file of that run, or a maze document whose numbers leave the grid make the run ``corrupt``, with
the reason, and leave every other run as it was.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import polars as pl

from tirl_core.spec.text import one_line

from . import catalog as C
from . import layout as L
from . import schema as S
from . import trajectories as T
from . import validate as V
from .errors import StoreError
from .labels import LABEL_COLUMNS, labels_of

# Sort keys of each table: polars' streaming engine does not keep file or row order.
SORT_KEYS = {"steps": ["run_id", "global_step"], "episodes": ["run_id", "episode"],
             "maps": ["run_id", "episode", "map", "teacher", "cell", "action"]}
STATUS_INCOMPATIBLE = "incompatible"  # written by another schema version: listed, never read as a result
STATUS_CORRUPT = "corrupt"            # a document or file of the run fails its checks: listed with the reason
# What a catalog row may stand for: a folder that no longer changes by itself (``catalog``). A running
# run turns stale when its process dies, a corrupt one is read again until it is repaired.
CATALOGUED = (L.STATUS_COMPLETE, L.STATUS_FAILED, STATUS_INCOMPATIBLE)
STATUS_PREFERENCE = (L.STATUS_COMPLETE, L.STATUS_FAILED, L.STATUS_RUNNING, L.STATUS_STALE, STATUS_INCOMPATIBLE,
                     STATUS_CORRUPT)

RUN_COLUMNS: dict[str, pl.DataType] = {
    "run_id": pl.String, "experiment": pl.String, "status": pl.String, "outcome": pl.String,
    **{c.name: c.dtype for c in S.KEY_COLUMNS if c.name not in ("run_id", "experiment")},
    "episodes": pl.Int64, "total_steps": pl.Int64, "converged": pl.Boolean, "final_streak": pl.Int64,
    "wall_time_s": pl.Float64, "started": pl.String, "finished": pl.String, "error": pl.String,
    "has_parquet": pl.Boolean, "has_recording": pl.Boolean,
    "shared": pl.String,   # the stored trajectory whose steps the run's are (trajectories.py), null: its own
    "path": pl.String,
}

# What a listing knows of each folder beyond runs() (``Store.listing``, the SQL views): the run labels,
# the grid its tables were checked on (JSON list), its maze document's digest (complete runs) and the
# stamp it was checked at (``catalog.stamp``: which files it holds, proven again by a reader).
LABELS = {f"{C.LABEL_PREFIX}{c.name}": c.dtype for c in LABEL_COLUMNS}
EXTRAS = {C.GRID: pl.String, C.MAZE_KEY: pl.String, C.STAMP: pl.String} | LABELS
CATALOG_SCHEMA = RUN_COLUMNS | LABELS   # the typed columns of a catalog row (the rest: config columns, text)


class RunEntry:
    """One run folder as listed: its run id, folder, status, checked manifest, the reason it is
    corrupt and (complete runs) the (size, rows, cols, actions) grid its tables were checked on.

    A catalogued run (``stamp``: its row's) is proven when a reader first uses it (``checked``): the
    folder's stamp now (every file a reader opens) must be the row's and its run.json must say what
    the row says, else the run is checked afresh from its folder and catalogued again."""

    def __init__(self, run_id: str, path: Path | str, status: str, manifest: dict | None, error: str | None = None,
                 grid: tuple | str | None = None, *, stamp: str | None = None, store: "Store | None" = None) -> None:
        self.run_id, self._path, self.status, self.error, self._grid = run_id, path, status, error, grid
        self._manifest, self._stamp, self._store = manifest, stamp, store

    @property
    def path(self) -> Path:
        if not isinstance(self._path, Path):   # a catalogued row's folder: a Path only when asked for
            self._path = Path(self._path)
        return self._path

    @property
    def grid(self) -> tuple | None:
        if isinstance(self._grid, str):   # a catalog row's JSON list, parsed when a reader needs it
            self._grid = tuple(json.loads(self._grid))
        return self._grid

    @property
    def manifest(self) -> dict:
        return self.checked()._manifest

    def checked(self) -> "RunEntry":
        """The entry proven for a reader: a catalogued run's folder still has the row's stamp and its
        run.json (read and checked as ever) the row's run id and status; otherwise (a file rewritten
        in place, replaced, removed or added, a forged row) the run is checked again from its folder,
        which the catalog then records (a corrupt run: read from its folder at every listing)."""
        if self._manifest is not None:
            return self
        store, path = self._store, self.path
        now = C.stamp_now(path)
        manifest = None
        if now is not None and now == self._stamp:
            try:
                manifest = store._read_manifest(path / L.MANIFEST)
            except StoreError:
                manifest = None
            if manifest is not None and (manifest.get("run_id") != self.run_id or
                                         _status(manifest, path.name.startswith("."), None) != self.status):
                manifest = None   # the row says another run or status than its folder: a forged row
        if manifest is not None:
            self._manifest = manifest
            return self
        fresh = store._recheck(path, now)
        self.run_id, self.status, self.error, self._grid, self._manifest = (fresh.run_id, fresh.status, fresh.error,
                                                                            fresh._grid, fresh._manifest)
        if self.status == STATUS_CORRUPT:
            self.error = one_line(f"{self.error} (changed since the catalog listed it: checked again)")
        return self

    @property
    def n_teachers(self) -> int:
        return int(self.manifest.get("n_teachers") or 0)  # checked: 0..MAX_TEACHERS

    @property
    def maze_size(self) -> int:
        return int(self.manifest["key"]["maze_size"])      # checked: 3..MAX_MAZE_SIZE, 0 for a gym env


@dataclass
class Listing:
    """One listing of the store: the catalog rows that stand for listed folders (``rows``, with the
    ``_exp`` / ``_name`` of their folder) and the folders checked now (``checked``: experiment,
    folder name, entry). Entries of catalogued runs are made only when a reader asks for them."""

    store: "Store"
    rows: pl.DataFrame
    checked: list[tuple[str, str, RunEntry]]
    _entries: list[RunEntry] | None = None

    def _of_rows(self, rows: pl.DataFrame) -> list[tuple[str, str, RunEntry]]:
        root = str(self.store.root) + os.sep
        return [(exp, name, RunEntry(rid, root + folder.replace("/", os.sep), status, None, None, grid, stamp=stamp,
                                     store=self.store))
                for exp, name, rid, status, grid, stamp, folder in
                zip(*(rows[c].to_list() for c in ("_exp", "_name", "run_id", "status", C.GRID, C.STAMP, C.FOLDER)))]

    def entries(self) -> list[RunEntry]:
        """Every listed run folder's entry, in folder order (experiment, then folder name)."""
        if self._entries is None:
            both = self._of_rows(self.rows) + self.checked
            both.sort(key=lambda t: (t[0], t[1]))
            self._entries = [e for _, _, e in both]
        return self._entries

    def by_id(self, run_ids) -> dict[str, list[RunEntry]]:
        """The entries of the given run ids (every listed folder of each), without making the others'."""
        if self._entries is not None:
            return _by_id([e for e in self._entries if e.run_id in run_ids])
        rows = self.rows.filter(pl.col("run_id").is_in(list(run_ids)))
        both = self._of_rows(rows) + [t for t in self.checked if t[2].run_id in run_ids]
        both.sort(key=lambda t: (t[0], t[1]))
        return _by_id([e for _, _, e in both])


class Store:
    """A run store root (``runs/``). Cheap to create; every call re-reads the manifests."""

    def __init__(self, root: str | Path) -> None:
        root = Path(root)
        if not root.exists():
            raise StoreError(f"store root {root} does not exist")
        if not root.is_dir():
            raise StoreError(f"store root {root} is not a folder")
        self.root = root.resolve()
        # Checks are kept per file version for the whole process: a dashboard opens a new Store for
        # every new store signature and must not re-check 500 unchanged runs each time.
        self._manifests = V.MANIFESTS
        self._listed: Listing | None = None                  # set inside listed_once()

    # ------------------------------------------------------------------ listing
    @contextmanager
    def listed_once(self):
        """Inside the block the run folders are listed once: an analysis of a finished store makes a
        lookup per run, and each would list every run again (quadratic in the store size). Nested
        blocks keep the outermost block's listing."""
        if self._listed is not None:
            yield self
            return
        self._listed = self._list()
        try:
            yield self
        finally:
            self._listed = None

    def _entries(self) -> list[RunEntry]:
        return self._list().entries()

    def _list(self) -> Listing:
        """Every run folder (``<root>/<experiment>/<folder>`` with a run.json; an experiment never
        starts with a dot), never through a symlink (a symlinked experiment or run folder is listed
        corrupt, not followed).

        A settled folder whose stamp now (``catalog.stamp``: the folder's (inode, mtime) and the
        version of every file a reader opens) is its catalog row's, and whose row names the run the
        folder's name stands for (``validate.identity``), is taken from the row; every other
        folder is checked (manifest, maze, tables, recording) and, once settled, catalogued for the
        next listing. A reader proves a row again when it first uses the run (``RunEntry.checked``):
        a folder may change between the listing and the read."""
        if self._listed is not None:
            return self._listed
        catalog = C.load(self.root, CATALOG_SCHEMA)
        exps: list[str] = []
        names: list[str] = []
        stamps: list[str] = []
        checked: list[tuple[str, str, RunEntry]] = []
        for exp in _listing(self.root):
            if exp.name.startswith("."):   # the store's own folders (.catalog, .trajectories, .locks...)
                continue
            if exp.is_symlink():
                checked.append((exp.name, "", _refused(Path(exp.path), exp.name)))
                continue
            if not exp.is_dir(follow_symlinks=False):
                continue
            for run in _listing(Path(exp.path)):
                try:
                    if run.is_symlink():
                        checked.append((exp.name, run.name, _refused(Path(run.path), exp.name)))
                        continue
                    if not run.is_dir(follow_symlinks=False):
                        continue
                    stamp = C.stamp(run.path, run.inode(), run.stat(follow_symlinks=False).st_mtime_ns)
                except OSError:   # gone while listed (a finalizer's .old- folder, a dead attempt removed)
                    continue
                if stamp is None:   # no run.json: no run folder
                    continue
                exps.append(exp.name)
                names.append(run.name)
                stamps.append(stamp)
        found = pl.DataFrame({"_exp": exps, "_name": names, "_now": stamps},
                             schema={"_exp": pl.String, "_name": pl.String, "_now": pl.String})
        found = found.with_columns(pl.concat_str("_exp", pl.lit("/"), "_name").alias(C.FOLDER))
        joined = found.join(catalog.rows.select(C.FOLDER, C.STAMP, "status", "run_id"), on=C.FOLDER, how="left")
        # A row is taken only for its own folder's run: the run id the folder's name stands for (a
        # forged row naming another run would hide that run from a reader asking for it by id), and
        # never complete for a writer's hidden working folder (``_status``: a hidden folder is no result).
        hidden = pl.col("_name").str.starts_with(".")
        own_id = pl.when(hidden).then(pl.col("_name").str.extract(V.ATTEMPT_NAME, 1)).otherwise(pl.col("_name"))
        trusted = ((pl.col(C.STAMP) == pl.col("_now")) & pl.col("status").is_in(list(CATALOGUED))
                   & (pl.col("run_id") == own_id) & ~(hidden & (pl.col("status") == L.STATUS_COMPLETE))).fill_null(False)
        taken = joined.filter(trusted).select(C.FOLDER, "_exp", "_name")
        rows = catalog.rows.join(taken, on=C.FOLDER, how="inner", maintain_order="left")
        fresh = []
        for exp_name, name, stamp, had_row in (joined.filter(~trusted)
                                               .select("_exp", "_name", "_now",
                                                       pl.col("status").is_in(list(CATALOGUED)).fill_null(False))
                                               .iter_rows()):
            entry = self._entry_of(self.root / exp_name / name)
            entry._stamp = stamp
            # settled: catalogued; otherwise a settled row it had is replaced by one no listing trusts
            if entry.status in CATALOGUED or had_row:
                fresh.append((f"{exp_name}/{name}", stamp, entry))
            checked.append((exp_name, name, entry))
        if fresh:
            C.append(self.root, self._catalog_rows(fresh))
        if (catalog.broken or C.deltas(self.root) > C.COMPACT_AFTER
                or catalog.rows.height > found.height + C.COMPACT_AFTER):
            C.compact(self.root, CATALOG_SCHEMA, set(found[C.FOLDER].to_list()))
        return Listing(self, rows, checked)

    def _recheck(self, folder: Path, stamp: str | None) -> RunEntry:
        """A catalogued run whose folder no longer matches its row, checked afresh and recorded: a
        settled run gets a row of its stamp now, any other one a row no listing trusts (it is then
        checked at every listing, as an uncatalogued corrupt run is)."""
        entry = self._entry_of(folder)
        # a folder without run.json has no stamp: its row gets one no folder has, so no listing trusts it
        C.append(self.root, self._catalog_rows([(f"{folder.parent.name}/{folder.name}", stamp or "-", entry)]))
        return entry

    def _catalog_rows(self, settled: list[tuple[str, str, RunEntry]]) -> pl.DataFrame:
        """The catalog rows of checked run folders: (``experiment/folder``, stamp, entry); a row of a
        status outside ``CATALOGUED`` is never trusted by a listing (``_recheck``)."""
        rows = [self._row(e, extras=True) | {C.FOLDER: name, C.STAMP: stamp} for name, stamp, e in settled]
        return self._runs_frame(rows, hidden=True)

    def _entry_of(self, folder: Path) -> RunEntry:
        hidden = folder.name.startswith(".")
        try:
            manifest, error, grid = self._read_manifest(folder / L.MANIFEST), None, None
            status = _status(manifest, hidden, None)
            if status == L.STATUS_COMPLETE:
                versions = V.folder_versions(folder) + T.versions(self.root, manifest)
                if versions not in V.VERIFIED:
                    try:
                        V.remember(V.VERIFIED, versions, (None, self._verify(folder, manifest)))
                    except StoreError as exc:
                        V.remember(V.VERIFIED, versions, (str(exc), None))
                reason, grid = V.VERIFIED[versions]
                if reason is not None:
                    raise StoreError(reason)
        except StoreError as exc:
            manifest, error, status = {}, one_line(str(exc)), STATUS_CORRUPT
            grid = None
        # a folder name that is no run id is anyone's text (escape codes, newlines): listed printable
        return RunEntry(manifest.get("run_id") or one_line(folder.name, 200), folder, status, manifest, error,
                        grid)

    def _read_manifest(self, path: Path) -> dict:
        """Read and checked once per file version: listing a 500-run store is then a stat per run."""
        try:
            st = os.lstat(path)
        except OSError:
            raise StoreError(f"{path}: missing") from None
        stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        cached = self._manifests.get(str(path))
        if cached is not None and cached[0] == stamp:
            if isinstance(cached[1], StoreError):
                raise cached[1]
            return cached[1]
        try:
            manifest = V.check_manifest(L.read_json(self.root, path, L.MANIFEST_MAX_BYTES), path)
        except StoreError as exc:
            V.remember(self._manifests, str(path), (stamp, exc))
            raise
        V.remember(self._manifests, str(path), (stamp, manifest))
        return manifest

    def _verify(self, folder: Path, manifest: dict) -> tuple:
        """What a result read would open, checked now (once per file version): the maze document
        fits its grid, every table is a Parquet file of this run with values its columns can hold on
        that grid, the recording is a recording. Returns the grid; a StoreError names the first problem."""
        run_id, n_k = manifest["run_id"], int(manifest["n_teachers"])
        grid = V.grid_of(self._maze_doc(folder, int(manifest["key"]["maze_size"]), n_k))
        rows = {table: self._check_parquet(folder / name, run_id, table, grid, n_k)
                for table, name in L.TABLE_FILES.items() if os.path.lexists(folder / name)}
        V.check_counts(self.root, folder, manifest, rows)
        if T.shared_of(manifest) is not None:   # its steps are the shared trajectory's, checked there
            if "steps" in rows:
                raise StoreError(f"{folder}: a shared run holds a {L.TABLE_FILES['steps']} of its own")
            self._shared_steps(manifest, grid)
        if os.path.lexists(folder / L.RECORDING):
            self._check_recording(folder / L.RECORDING)
        return grid

    def runs(self, **filters: Any) -> pl.DataFrame:
        """One row per run folder: status, key columns, counts, path and the flattened config.

        Filter by any column: ``runs(experiment='exp2', status='complete')``; a list/tuple/set means
        "one of"; a config column is named with dots (``**{'agent.tau': 2.5}``) or ``agent__tau=2.5``.
        """
        table = self._table(extras=False)
        for name, value in filters.items():
            column = name if name in table.columns else name.replace("__", ".")
            if column not in table.columns:
                known = ", ".join(list(RUN_COLUMNS)[:12])
                raise StoreError(f"runs(): unknown column {name!r} (e.g. {known}, or a config path like agent.tau)")
            expr = pl.col(column)
            if value is None:
                table = table.filter(expr.is_null())
            elif isinstance(value, (list, tuple, set, frozenset)):
                table = table.filter(expr.is_in(list(value)))
            else:
                table = table.filter(expr == value)
        return table

    def listing(self) -> pl.DataFrame:
        """``runs()`` with what the SQL views need of each folder without opening it (``EXTRAS``): its
        labels (``_label_variant``...), the grid its tables were checked on (``_grid``, a JSON list)
        and its maze document's digest (``_maze_key``), from the catalog where it stands for the folder."""
        return self._table(extras=True)

    def versions(self, run_ids: Iterable[str] | None = None) -> pl.DataFrame:
        """Per complete run (run_id, its folder ``path``), the ``version`` of every file a reader of it
        opens: its folder's stamp (``catalog.stamp``) and, for a shared run, its trajectory's files
        (``trajectories.versions`` less the folder that holds them all: a new trajectory changes
        it). What is computed from a run's files holds while its version is unchanged."""
        table = self.listing().filter(pl.col("status") == L.STATUS_COMPLETE)
        if run_ids is not None:
            table = table.filter(pl.col("run_id").is_in(list(run_ids)))
        trajectories = {t: repr(T.versions(self.root, {"shared": {"trajectory": t}})[1:])
                        for t in table["shared"].drop_nulls().unique().to_list()}
        shared = pl.col("shared").replace_strict(trajectories, default=None, return_dtype=pl.String).fill_null("")
        return table.select("run_id", "path", pl.concat_str(pl.col(C.STAMP), shared, separator="|").alias("version"))

    def _table(self, extras: bool) -> pl.DataFrame:
        listing = self._list()
        rows = [self._row(e, extras) | {"_exp": exp, "_name": name} for exp, name, e in listing.checked]
        fresh = self._runs_frame(rows, hidden=extras, sort_keys=True)
        kept = list(EXTRAS) if extras else []
        catalogued = listing.rows
        hidden = [C.FOLDER] + ([] if extras else [C.STAMP])
        if not catalogued.height:
            table = fresh.drop(*hidden, strict=False).sort("_exp", "_name")
        else:
            catalogued = catalogued.drop(hidden[1:]).with_columns(
                path=pl.lit(str(self.root) + os.sep) + pl.col(C.FOLDER).str.replace_all("/", os.sep, literal=True))
            table = pl.concat([fresh.drop(*hidden, strict=False), catalogued.drop(C.FOLDER)], how="diagonal_relaxed")
            order = table.select(pl.arg_sort_by("_exp", "_name")).to_series()
            if not (order == pl.int_range(0, table.height, eager=True, dtype=order.dtype)).all():
                table = table[order]   # (a compacted catalog is in folder order: no gather of every column)
        config = sorted(set(table.columns) - set(RUN_COLUMNS) - set(C.HIDDEN) - set(EXTRAS) - {"_exp", "_name"})
        return table.select(*RUN_COLUMNS, *kept, *config)

    def _row(self, e: RunEntry, extras: bool = False) -> dict:
        """The ``runs()`` row of one listed run folder (``extras``: with ``EXTRAS``)."""
        m = e.manifest
        key = m.get("key") or {}
        row = {"run_id": e.run_id, "experiment": m.get("experiment", _experiment_of(e.path)), "status": e.status,
               "outcome": m.get("outcome")}
        row.update({c: key.get(c) for c in RUN_COLUMNS if c in key and c not in row})
        row.update({"episodes": m.get("episodes"), "total_steps": m.get("total_steps"),
                    "converged": m.get("converged"), "final_streak": m.get("final_streak"),
                    "wall_time_s": m.get("wall_time_s"), "started": m.get("started"),
                    "finished": m.get("finished"), "error": why_not_result(m, e.error) or (
                        S.incompatible_hint(m.get("schema_version")) if e.status == STATUS_INCOMPATIBLE else None),
                    "has_parquet": is_regular_file(e.path / L.TABLE_FILES["episodes"]),
                    "has_recording": is_regular_file(e.path / L.RECORDING),
                    "shared": (T.shared_of(m) or {}).get("trajectory"), "path": str(e.path)})
        if e.status == L.STATUS_RUNNING:  # in flight: its progress so far (live.py)
            row.update(progress_columns(self.root, e.path))
        row.update(flatten_config(m.get("config") or {}))
        if extras:
            maze = e.path / L.MAZE
            row[C.GRID] = json.dumps(list(e.grid)) if e.grid else None
            row[C.STAMP] = e._stamp
            row[C.MAZE_KEY] = (hashlib.blake2b(L.read_in_store(self.root, maze, L.MAZE_MAX_BYTES)).hexdigest()
                               if e.status == L.STATUS_COMPLETE and is_regular_file(maze) else None)
            if e.status != STATUS_CORRUPT:
                row.update({f"{C.LABEL_PREFIX}{k}": v for k, v in labels_of(m).items()})
        return row

    @staticmethod
    def _runs_frame(rows: list[dict], *, hidden: bool = False, sort_keys: bool = False) -> pl.DataFrame:
        """``runs()``' table of rows (``hidden``: with the catalog's own columns, as text)."""
        fixed_schema = RUN_COLUMNS | ({c: pl.String for c in C.HIDDEN} | EXTRAS if hidden else {})
        if sort_keys:   # the folder's (experiment, name): the listing's order
            fixed_schema = fixed_schema | {"_exp": pl.String, "_name": pl.String}
        if not rows:
            return pl.DataFrame(schema=fixed_schema)
        extra = sorted({k for r in rows for k in r} - set(fixed_schema))
        fixed = pl.DataFrame([{c: r.get(c) for c in fixed_schema} for r in rows], schema=fixed_schema, strict=False)
        if not extra:
            return fixed
        try:
            config = pl.from_dicts([{c: r.get(c) for c in extra} for r in rows], infer_schema_length=None)
        except (TypeError, ValueError, pl.exceptions.PolarsError):
            # Values of one config path with clashing types (hand-edited manifests): keep them as text.
            config = pl.DataFrame({c: [None if r.get(c) is None else str(r.get(c)) for r in rows] for c in extra})
        return pl.concat([fixed, config], how="horizontal")

    # ------------------------------------------------------------------ lookup
    def _entry(self, run_id: str, *, result: bool = False, by_id: dict | None = None) -> RunEntry:
        if not isinstance(run_id, str):
            raise StoreError(f"run id must be a string, got {type(run_id).__name__}")
        L.check_name(run_id, "run id")
        listed = (by_id if by_id is not None else self._list().by_id({run_id})).get(run_id, ())
        # a catalogued entry is proven when first used: a forged row may turn out to be another run
        matches = [e for e in (e.checked() for e in listed) if e.run_id == run_id]
        if not matches:
            raise StoreError(f"no run {run_id!r} in {self.root}")
        entry = min(matches, key=lambda e: STATUS_PREFERENCE.index(e.status))
        if result and entry.status == STATUS_INCOMPATIBLE:
            raise StoreError(f"run {run_id!r} was {S.incompatible_hint(entry.manifest.get('schema_version'))}")
        if result and entry.status != L.STATUS_COMPLETE:
            reason = why_not_result(entry.manifest, entry.error)
            because = f" ({reason})" if reason else ""
            raise StoreError(f"run {run_id!r} is {entry.status}, not a complete result{because}")
        return entry

    def run_dir(self, run_id: str) -> Path:
        return self._entry(run_id).path

    def is_complete(self, run_id: str, experiment: str | None = None) -> bool:
        """True when the run is a complete result, by the listing's rules. With its experiment, one
        run folder read (sweeps ask this for every grid point, so no listing of the store)."""
        if experiment is None:
            try:
                return self._entry(run_id).status == L.STATUS_COMPLETE
            except StoreError:
                return False
        L.check_name(run_id, "run id")
        L.check_name(experiment, "experiment")
        folder = self.root / experiment / run_id
        try:
            st = os.lstat(folder)
        except OSError:
            return False
        if not stat.S_ISDIR(st.st_mode) or os.path.islink(folder.parent):
            return False
        # One load: a worker finalizing a run meanwhile changes the catalog. A settled row stands for
        # the folder while the folder's stamp is the row's (a table damaged or a record torn in place
        # changes it: the run is redone), as in a listing.
        known = C.settled(self.root, CATALOG_SCHEMA).get(f"{experiment}/{run_id}")
        if known is not None and C.stamp(str(folder), st.st_ino, st.st_mtime_ns) == known[0]:
            return known[1] == L.STATUS_COMPLETE
        # uncatalogued, corrupt or of another schema version: redone by a resumed sweep, not counted as done
        return self._entry_of(folder).status == L.STATUS_COMPLETE

    def progress(self, run_id: str) -> dict | None:
        """What a run published while in flight (``live.ProgressWriter``): episode lengths, trust
        in / out of zones, steps, speed, latest trust maps; None for a run that published none."""
        from .live import read_progress
        return read_progress(self.root, self._entry(run_id).path)

    def manifest(self, run_id: str) -> dict:
        entry = self._entry(run_id)
        if entry.error:
            raise StoreError(entry.error)
        return entry.manifest

    def recording_path(self, run_id: str) -> Path | None:
        """The run's recording.rrd (complete or failed runs), or None when it was not recorded.

        A file that does not start like a Rerun recording (``RRF2``) is a StoreError, so neither
        ``tirl open`` nor the dashboard hands garbage to the viewer."""
        entry = self._entry(run_id)
        if entry.error:  # a corrupt run (an impostor, a symlink) is served by nobody
            raise StoreError(entry.error)
        path = entry.path / L.RECORDING
        if not os.path.lexists(path):
            return None
        self._check_recording(path)
        return path

    def _check_recording(self, path: Path) -> None:
        magic = L.read_head(self.root, path, 4)
        if magic != b"RRF2":
            raise StoreError(f"{path}: not a Rerun recording (starts with {magic!r}, expected b'RRF2')")

    # ------------------------------------------------------------------ tables
    def _results(self, run_ids: str | Iterable[str] | None) -> list[RunEntry]:
        if run_ids is None:
            best: dict[str, RunEntry] = {}
            for e in self._entries():
                if e.status == L.STATUS_COMPLETE and e.checked().status == L.STATUS_COMPLETE:
                    best.setdefault(e.run_id, e)
            return [best[k] for k in sorted(best)]
        if isinstance(run_ids, str):
            run_ids = [run_ids]
        run_ids = list(dict.fromkeys(run_ids))
        by_id = self._list().by_id(set(run_ids))  # one listing for all ids
        return [self._entry(rid, result=True, by_id=by_id) for rid in run_ids]

    def _check_parquet(self, path: Path, run_id: str, table: str, grid: tuple, n_teachers: int) -> int:
        return V.check_parquet_file(self.root, path, run_id, table, grid, n_teachers)

    def _shared_steps(self, manifest: dict, grid: tuple) -> Path:
        """The checked steps file of the trajectory a shared run reads (``trajectories.reference``)."""
        return self._shared_file(manifest, grid)[0]

    def _shared_file(self, manifest: dict, grid: tuple) -> tuple[Path, int | None]:
        """(``_shared_steps``, the episodes that file holds by its footer's statistics, None: unknown)."""
        path, doc = T.reference(self.root, manifest)
        return path, V.checked_parquet(self.root, path, doc["trajectory"], "steps", grid, 0)[1]

    def _shared_scan(self, e: RunEntry, n_max: int) -> pl.LazyFrame:
        """A shared run's steps as a scan of its own would give them (its stored columns, ``n_max`` teachers)."""
        path = self._shared_steps(e.manifest, e.grid)
        zones = T.zone_cells(self._maze_doc(e.path, e.maze_size, e.n_teachers))
        lf = pl.scan_parquet(str(path), schema=S.polars_schema(S.STEPS, 0, stored=True), missing_columns="insert",
                             extra_columns="raise")
        lf = lf.filter(pl.col("episode") < int(e.manifest["episodes"]))
        lf = lf.with_columns(pl.lit(e.run_id, dtype=pl.String).alias("run_id"),
                             *T.silent_columns(e.n_teachers, n_max, zones))
        return lf.select(list(S.polars_schema(S.STEPS, n_max, stored=True)))

    def _scan(self, table: str, run_ids, sort: bool) -> pl.LazyFrame:
        entries = self._results(run_ids)
        explicit = run_ids is not None
        paths, with_files, n_max = [], [], 0
        shared = [e for e in entries if table == "steps" and T.shared_of(e.manifest) is not None]
        n_max = max([e.n_teachers for e in shared], default=0)
        for e in entries:
            if e in shared:
                continue
            path = e.path / L.TABLE_FILES[table]
            if not os.path.lexists(path):
                if explicit:
                    raise StoreError(f"run {e.run_id!r} has no {path.name} (recorded without Parquet?)")
                continue
            self._check_parquet(path, e.run_id, table, e.grid, e.n_teachers)
            paths.append(path)
            with_files.append(e)
            n_max = max(n_max, e.n_teachers)
        spec = S.TABLES[table]
        if not paths and not shared:
            return pl.LazyFrame(schema=S.polars_schema(spec, n_max))
        # One scan per file, concatenated: runs with fewer teachers lack some _t{k} columns (read as
        # null), float16 map values are upcast to the Float32 the schema promises, the key columns a
        # file does not hold come from the run's manifest as literals (no join: filters on them, on
        # run_id and on episode still reach the files), derived columns are given back.
        def scan(files: list[Path]) -> pl.LazyFrame:
            return pl.scan_parquet([str(p) for p in files], schema=S.polars_schema(spec, n_max, stored=True),
                                   missing_columns="insert", extra_columns="raise",
                                   cast_options=pl.ScanCastOptions(float_cast="upcast"))
        own = [scan([path]) for path in paths] if spec.joined_keys else ([scan(paths)] if paths else [])
        frames = own + [self._shared_scan(e, n_max) for e in shared]
        if spec.joined_keys:
            frames = [frame.with_columns([pl.lit((e.manifest.get("key") or {}).get(c.name), dtype=c.dtype)
                                          .alias(c.name) for c in spec.joined_keys])
                      for e, frame in zip(with_files + shared, frames)]
        lf = pl.concat(frames, how="vertical") if len(frames) > 1 else frames[0]
        derived = [c.give_back.polars(c.teacher).alias(c.name) for c in spec.expanded(n_max) if c.give_back]
        if derived:
            lf = lf.with_columns(derived)
        if derived or spec.joined_keys:
            lf = lf.select(spec.names(n_max))
        return lf.sort(SORT_KEYS[table]) if sort else lf

    def steps(self, run_ids: str | Iterable[str] | None = None, *, sort: bool = True) -> pl.LazyFrame:
        """Every step of the given complete runs (all by default), sorted by run and global step."""
        return self._scan("steps", run_ids, sort)

    def episodes(self, run_ids: str | Iterable[str] | None = None, *, sort: bool = True) -> pl.LazyFrame:
        return self._scan("episodes", run_ids, sort)

    def maps(self, run_ids: str | Iterable[str] | None = None, *, sort: bool = True) -> pl.LazyFrame:
        """The maps' rows: values that changed since the map's previous episode (docs/schema.md). A
        table at episode e is, per (cell, action), its latest row at or before e: ``trust_maps``,
        ``trust_map``, ``h_table``, ``v_map`` and ``policy`` fill the rows forward."""
        return self._scan("maps", run_ids, sort)

    # ------------------------------------------------------------------ maze and maps
    def maze(self, run_id: str) -> dict:
        """shape (rows, cols), env (a gym env's description, None for the maze; docs/gymnasium.md),
        action_names (the maze's, or the env's),
        walls (n, n) bool (wall cells), east/south (n, n) bool (walls between cells) and their
        wall_segments, optimal_actions (n, n, 4) bool (None in stores older than the thin-wall maze),
        start, goal, optimal_path [(r, c)], and per teacher name, zones, zone_mask (n, n) bool,
        zone_report (path cells, detour cost), schedule phases, error model and correctness segments
        [(start_episode, map)] (None in stores written before the error models); every number checked
        to fit the run's grid."""
        entry = self._entry(run_id)
        if entry.error:
            raise StoreError(entry.error)
        doc = self._maze_doc(entry.path, entry.maze_size, entry.n_teachers)
        return {**doc, "wall_segments": L.wall_segments(doc["east"], doc["south"])}

    def _maze_doc(self, folder: Path, size: int, n_teachers: int) -> dict:
        return V.read_maze(self.root, folder, size, n_teachers)

    def _teacher_index(self, entry: RunEntry, teacher: int | str) -> int:
        names = [t.get("name") for t in entry.manifest.get("config", {}).get("teachers", [])]
        if isinstance(teacher, str):
            if teacher not in names:
                raise StoreError(f"run {entry.run_id!r} has no teacher {teacher!r} (teachers: {names or 'none'})")
            return names.index(teacher)
        if isinstance(teacher, (int, np.integer)) and not isinstance(teacher, bool) and 0 <= teacher < len(names):
            return int(teacher)
        raise StoreError(f"run {entry.run_id!r} has no teacher {teacher!r} ({len(names)} teacher(s))")

    def _map_stack(self, run_id: str, kind: str, teacher: int, episode: int | None) -> tuple[np.ndarray, np.ndarray]:
        """(episodes, tables) of one map: the change rows up to ``episode`` (all by default), filled forward."""
        entry = self._entry(run_id, result=True)
        path = entry.path / L.TABLE_FILES["maps"]
        if not os.path.lexists(path):
            raise StoreError(f"run {run_id!r} has no {path.name} (recorded without Parquet?)")
        self._check_parquet(path, entry.run_id, "maps", entry.grid, entry.n_teachers)
        cond = (pl.col("map") == kind) & (pl.col("teacher") == teacher)
        if episode is not None:
            cond = cond & (pl.col("episode") <= int(episode))
        try:
            df = (pl.scan_parquet(path).filter(cond).select("episode", "size", "cell", "action", "value")
                  .collect().sort("episode", "cell", "action"))
            if not len(df):
                return np.zeros(0, np.int32), np.zeros((0,), np.float32)
            _, rows, cols, n_actions = entry.grid   # of the checked maze document
            episodes, frames = fill_forward(df, (rows, cols), S.map_width(kind, n_actions))
        except (pl.exceptions.PolarsError, OSError, ValueError) as exc:
            raise StoreError(f"{path}: cannot read maps ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
        if episode is not None:
            keep = episodes == int(episode)
            episodes, frames = episodes[keep], frames[keep]
        return episodes, frames

    def _one_map(self, run_id: str, kind: str, teacher: int, episode: int) -> np.ndarray:
        episodes, stack = self._map_stack(run_id, kind, teacher, episode)
        if not len(episodes):
            raise StoreError(f"run {run_id!r} has no {kind} map at episode {episode}"
                             " (maps may be thinned: see writers.parquet.maps_every in its manifest)")
        return stack[0]

    def trust_map(self, run_id: str, episode: int, teacher: int | str) -> np.ndarray:
        """Trust in ``teacher`` (index or name) at the end of ``episode``: (n, n) float32."""
        k = self._teacher_index(self._entry(run_id, result=True), teacher)
        return self._one_map(run_id, "trust", k, episode)

    def trust_maps(self, run_id: str, teacher: int | str) -> tuple[np.ndarray, np.ndarray]:
        """(episodes (E,), trust (E, n, n)) for an animation over the run."""
        k = self._teacher_index(self._entry(run_id, result=True), teacher)
        return self._map_stack(run_id, "trust", k, None)

    def h_table(self, run_id: str, episode: int, teacher: int | str) -> np.ndarray:
        """Teacher value H at the end of ``episode``: (n, n, 4) float32, last axis the action."""
        k = self._teacher_index(self._entry(run_id, result=True), teacher)
        return self._one_map(run_id, "h", k, episode)

    def v_map(self, run_id: str, episode: int) -> np.ndarray:
        """Critic V at the end of ``episode``: (n, n) float32."""
        return self._one_map(run_id, "v", -1, episode)

    def policy(self, run_id: str, episode: int) -> np.ndarray:
        """Actor policy pi(a | s) at the end of ``episode``: (n, n, 4) float32."""
        return self._one_map(run_id, "policy", -1, episode)


def _listing(folder: Path) -> list[os.DirEntry]:
    try:
        with os.scandir(folder) as it:
            return sorted(it, key=lambda e: e.name)
    except OSError:
        return []


def _refused(path: Path, experiment: str) -> RunEntry:
    """A symlink where a folder of the store belongs: listed, never followed."""
    return RunEntry(one_line(path.name, 200), path, STATUS_CORRUPT, {"experiment": one_line(experiment, 200)},
                    one_line(f"{path} is a symlink: {L.SYMLINK_RULE}"))


def _experiment_of(path: Path) -> str:
    return one_line(path.parent.name, 200)


def _by_id(entries: list[RunEntry]) -> dict[str, list[RunEntry]]:
    out: dict[str, list[RunEntry]] = {}
    for e in entries:
        out.setdefault(e.run_id, []).append(e)
    return out


def _status(manifest: dict, hidden: bool, error: str | None) -> str:
    if error is not None:
        return "corrupt"
    if manifest.get("schema_version") != S.SCHEMA_VERSION:
        return STATUS_INCOMPATIBLE
    status = manifest.get("status")
    if status == L.STATUS_FAILED:
        return L.STATUS_FAILED
    if status == L.STATUS_COMPLETE and not hidden:
        return L.STATUS_COMPLETE
    if status == L.STATUS_RUNNING and L.writer_alive(manifest):
        return L.STATUS_RUNNING
    # Killed while written, or interrupted between its last manifest write and the rename.
    return L.STATUS_STALE


def why_not_result(manifest: dict, error: str | None) -> str | None:
    """Why a run is not a plain result, on one capped line: the failure, the check that failed, or
    what diverged."""
    text = manifest.get("error") or error or (f"diverged: {manifest['diverged']}" if manifest.get("diverged") else None)
    return None if text is None else L.one_line(text)


def is_regular_file(path: Path) -> bool:
    """A regular file at ``path`` itself (a symlink is not followed)."""
    try:
        return os.lstat(path).st_mode & 0o170000 == 0o100000
    except OSError:
        return False


def progress_columns(root: Path, run_dir: Path) -> dict:
    """A running run's episodes, steps and wall time so far, from its progress file (empty if none)."""
    from .live import read_progress
    doc = read_progress(root, run_dir)
    return {} if doc is None else {c: doc.get(c) for c in ("episodes", "total_steps", "wall_time_s")}


def flatten_config(data: Any, prefix: str = "") -> dict:
    """{'maze': {'size': 12}, 'teachers': [{'name': 'a'}]} -> {'maze.size': 12, 'teachers.0.name': 'a'}.

    Lists of tables are flattened by index; other lists become JSON text (filterable as strings).
    """
    out: dict = {}
    if isinstance(data, dict):
        for key, value in data.items():
            out.update(flatten_config(value, f"{prefix}{key}."))
    elif isinstance(data, list) and data and all(isinstance(v, dict) for v in data):
        for i, value in enumerate(data):
            out.update(flatten_config(value, f"{prefix}{i}."))
    elif isinstance(data, list):
        out[prefix[:-1]] = json.dumps(data)
    else:
        out[prefix[:-1]] = data
    return out


def fill_forward(df: pl.DataFrame, shape: tuple[int, int], width: int) -> tuple[np.ndarray, np.ndarray]:
    """Dense tables from one map's change rows (sorted by episode): (episodes it was taken at, (E, rows,
    cols) or (E, rows, cols, width) float32). A map was taken at the episodes with a cell-0 row; the
    first of them holds every value."""
    total = shape[0] * shape[1] * width
    episode = df["episode"].to_numpy()
    pos = df["cell"].to_numpy().astype(np.int64) * width
    if width > 1:
        pos += df["action"].fill_null(0).to_numpy()
    values = df["value"].to_numpy().astype(np.float32)
    taken = np.unique(episode[pos == 0])
    if not len(taken) or np.unique(pos[episode == taken[0]]).size != total or pos.min() < 0 or pos.max() >= total:
        raise ValueError(f"the map rows do not hold {total} values at their first episode")
    bounds = np.searchsorted(episode, taken, side="left")
    ends = np.append(bounds[1:], len(episode))
    frames = np.empty((len(taken), total), np.float32)
    current = np.zeros(total, np.float32)
    for i, (a, b) in enumerate(zip(bounds, ends)):
        current[pos[a:b]] = values[a:b]
        frames[i] = current
    return taken, frames.reshape((len(taken), *shape) + ((width,) if width > 1 else ()))


def catalog_run(root: str | Path, folder: Path) -> None:
    """Add a just-finalized run folder to its store's catalog (``catalog``: the next listing need not
    check it) and fold the deltas into the index when they pile up. A store without a usable
    catalog is only listed slower: this never fails the run."""
    try:
        store = Store(root)
        st = os.lstat(folder)
        stamp = C.stamp(str(folder), st.st_ino, st.st_mtime_ns)
        entry = store._entry_of(folder)
        if stamp is None or entry.status not in CATALOGUED:
            return
        C.append(store.root, store._catalog_rows([(f"{folder.parent.name}/{folder.name}", stamp, entry)]))
        if C.deltas(store.root) > C.COMPACT_AFTER:
            C.compact(store.root, CATALOG_SCHEMA)
    except (OSError, StoreError, pl.exceptions.PolarsError):
        pass


def reindex(root: str | Path) -> tuple[int, int]:
    """Rebuild the store's catalog from its folders (``tirl store reindex``): (run folders listed,
    of them catalogued)."""
    store = Store(root)
    C.clear(store.root)
    entries = store._entries()
    C.compact(store.root, CATALOG_SCHEMA)
    return len(entries), C.load(store.root, CATALOG_SCHEMA).rows.height


def is_complete_in(root: str | Path, point) -> bool:
    """Is the run of a sweep point (anything with run_id and experiment) complete in the store at root?

    A module-level function so sweeps can hand ``functools.partial(is_complete_in, root)`` to
    worker processes, which ask again under the run's lock.
    """
    store = _RESUMING.get(str(root))
    if store is None:   # a sweep asks for each of its grid points: one Store per root (resolving it costs)
        store = _RESUMING[str(root)] = Store(root)
    return store.is_complete(point.run_id, point.experiment)


_RESUMING: dict[str, Store] = {}


def open_store(root: str | Path, *, create: bool = False) -> Store:
    """The store at ``root``; ``create=True`` makes the folder first (sweeps writing a new store)."""
    if create:
        try:
            Path(root).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"cannot create store root {root}: {exc.strerror or exc}") from None
    return Store(root)
