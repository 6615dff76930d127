"""The store's catalog: one index of its finished run folders, so a listing reads one table instead of
every manifest and every Parquet footer (~3 ms a run: 100,000 runs would take minutes to list).

    <root>/.catalog/catalog.parquet            the compacted index, one row per run folder
    <root>/.catalog/delta-<pid>-<ns>.parquet   rows added since: one per finalized run, and one file
                                               per listing that checked folders the index lacked

A row holds what ``Store.runs()`` shows of the run (status, key columns, counts, the flattened config)
and what the readers need without opening the run (``HIDDEN``: the folder, its stamp, the grid its
tables were checked against, the maze document's hash, the run's labels). Only settled folders are
catalogued (complete, failed, of another schema version); running, stale and corrupt runs are read
from their folders at every listing (a corrupt run repaired in place is then seen at once).

**Trust.** A row stands for its folder only while the folder's ``stamp`` is unchanged: the folder's
(inode, mtime) and the (inode, size, mtime, type) of every file a reader opens (a file renamed into
the folder, removed, or rewritten in place changes it). The listing computes each folder's stamp (a
stat per file, ~8 per run, instead of reading the manifest and every Parquet footer); a folder the
index lacks or whose stamp differs (copied in by hand, changed, written by an older version) is
checked as without a catalog and catalogued again (an unsettled one that had a settled row gets a row
no listing trusts). A reader's first use of a catalogued run (``store.RunEntry.checked``; the SQL
views before DuckDB opens a run's files) proves the stamp again, and the folder's run.json against the
row (run id, status): the folder may have changed since it was listed. A sweep's resume
(``Store.is_complete``) takes a complete row while its folder's stamp is the row's (``Catalog.settled``).

(Why not trust each experiment folder's (inode, mtime) instead, with no stat per run: docs/cluster.md.)

**Hostile catalogs.** The catalog is store content like any other: read without following a symlink
(a symlinked ``.catalog`` folder or file is ignored and never written), capped, and a file that is
not a Parquet table of ``COLUMNS`` (truncated, foreign) is skipped and removed at the next
compaction; its runs are then checked from their folders. A row names a folder only by the listing's
own names (``folder`` must be a folder the listing's scan found), and what it says of its run is
proven by the reader that first uses it, as above.

**Writes.** A delta is written under a unique hidden name and renamed into place; compaction folds
the index and every delta into a new ``catalog.parquet`` (write, rename) and only then removes those
deltas, under ``.catalog/.lock`` taken without waiting (a listing never blocks on another). A crash
at any point leaves rows that a later compaction folds again (the last row of a folder wins).
``tirl store reindex`` rebuilds the index from the folders.
"""

from __future__ import annotations

import fcntl
import io
import os
import re
import stat
import time
from dataclasses import dataclass
from pathlib import Path

import polars as pl

from . import layout as L

CATALOG_DIR = ".catalog"          # hidden: the store lists <root>/<experiment>/<run>/ folders only
INDEX = "catalog.parquet"
DELTA_PREFIX = "delta-"
LOCK = ".lock"
CATALOG_MAX_BYTES = 4 << 30       # 100,000 runs: ~30 MB
COMPACT_AFTER = 16                # deltas a listing tolerates before it folds them into the index
FOLDER, STAMP, GRID, MAZE_KEY = "_folder", "_stamp", "_grid", "_maze_key"
LABEL_PREFIX = "_label_"
HIDDEN = (FOLDER, STAMP, GRID, MAZE_KEY)
LEFT_OUT = ("_manifest",)         # columns of older catalogs no reader needs (a manifest's text: ~4 KB a row)


STAMPED = (L.MANIFEST, L.MAZE, L.RECORDING, *L.TABLE_FILES.values())   # every file a reader opens


def stamp(folder: str, folder_inode: int, folder_mtime_ns: int) -> str | None:
    """The version of a run folder the catalog keys its row by: the folder's (inode, mtime) and the
    (inode, size, mtime, type) of every file a reader opens; None when the folder holds no run.json
    (it is no run folder). A listing computes one per folder: kept to the stat calls."""
    lstat, parts = os.lstat, [folder_inode, folder_mtime_ns]
    prefix = folder + os.sep
    for name in STAMPED:
        try:
            st = lstat(prefix + name)
        except OSError:
            if name == L.MANIFEST:
                return None
            parts.append(-1)
            continue
        parts += (st.st_ino, st.st_size, st.st_mtime_ns, st.st_mode)
    return ":".join(map(str, parts))


def stamp_now(folder: str | Path) -> str | None:
    """``stamp`` of ``folder`` as it is now (None when it is gone or holds no run.json): what a
    reader proves a listed run's row against before it opens the run's files."""
    try:
        st = os.lstat(folder)
    except OSError:
        return None
    return stamp(str(folder), st.st_ino, st.st_mtime_ns)


# The layout ``stamp`` writes, read back: the folder's inode and mtime, then per ``STAMPED`` name either
# -1 (absent) or its inode, size, mtime and mode; group i holds the mode of the i-th name.
STAMP_MODES = r"^\d+:\d+" + "".join(r":(?:-1|\d+:\d+:\d+:(\d+))" for _ in STAMPED) + "$"


def regular_files(stamp: str | None) -> frozenset[str]:
    """The ``STAMPED`` names a stamp recorded as regular files (what a reader of the run opens)."""
    found = re.fullmatch(STAMP_MODES, stamp or "")
    if found is None:
        return frozenset()
    return frozenset(name for name, mode in zip(STAMPED, found.groups())
                     if mode is not None and stat.S_ISREG(int(mode)))


def catalog_dir(root: Path) -> Path | None:
    """``<root>/.catalog`` when it is usable: a real folder (made if missing and the store is
    writable), None when it is a symlink or anything but a folder, or cannot be made."""
    path = Path(root) / CATALOG_DIR
    if os.path.islink(path):
        return None
    if not os.path.lexists(path):
        try:
            path.mkdir()
        except OSError:
            return None
    return path if os.path.isdir(path) and not os.path.islink(path) else None


def _files(root: Path) -> tuple[Path | None, list[Path]]:
    """(the index if present, the deltas in write order) of a usable catalog folder."""
    folder = Path(root) / CATALOG_DIR
    if os.path.islink(folder) or not os.path.isdir(folder):
        return None, []
    try:
        names = sorted(e.name for e in os.scandir(folder) if e.is_file(follow_symlinks=False))
    except OSError:
        return None, []
    deltas = [folder / n for n in names if n.startswith(DELTA_PREFIX) and n.endswith(".parquet")]
    return (folder / INDEX if INDEX in names else None), sorted(deltas, key=_delta_order)


def _delta_order(path: Path) -> tuple:
    try:
        return int(path.stem.rsplit("-", 1)[1]), path.name
    except (IndexError, ValueError):
        return 0, path.name


def _read(root: Path, path: Path, schema: dict[str, pl.DataType]) -> pl.DataFrame | None:
    """One catalog file with ``schema``'s columns in its types, or None when it is not a catalog
    table (truncated, foreign, mistyped: it is then left to compaction)."""
    try:
        data = io.BytesIO(L.read_in_store(Path(root), path, CATALOG_MAX_BYTES))
        columns = [c for c in pl.read_parquet_schema(data) if c not in LEFT_OUT]
        frame = pl.read_parquet(data, columns=columns)
        if any(c not in frame.columns or frame.schema[c] != pl.String for c in HIDDEN):
            return None
        return frame.with_columns([pl.col(c).cast(t, strict=True) for c, t in schema.items() if c in frame.columns])
    except Exception:  # noqa: BLE001 - any damage: the file is skipped and its runs checked afresh
        return None


@dataclass
class Catalog:
    """The rows of a catalog (the last of each folder wins), made once per version of its files."""

    rows: pl.DataFrame
    files: list[Path]                  # the catalog files read (the index first, then the deltas)
    broken: list[Path]                 # of those, the ones that are no catalog table
    _settled: dict | None = None

    @property
    def settled(self) -> dict[str, tuple[str, str]]:
        """Per folder, (the stamp it was catalogued at, status): what a sweep's resume asks of each of
        100,000 runs."""
        if self._settled is None:
            self._settled = {f: (p, st) for f, p, st in self.rows.select(FOLDER, STAMP, "status").iter_rows()}
        return self._settled


_LOADED: dict[str, tuple[tuple, Catalog]] = {}   # root -> (the catalog files' versions, what they hold)
_FRAMES: dict[str, tuple[tuple, pl.DataFrame | None]] = {}   # catalog file -> (its version, its rows)


def load(root: Path, schema: dict[str, pl.DataType]) -> Catalog:
    """The catalog of the store at ``root`` (empty when it has none), read once per version of its
    files in this process: a sweep asks whether each of 100,000 runs is complete. ``schema``: the
    columns a row must hold in those types (a file that does not is no catalog table)."""
    index, deltas = _files(root)
    files = ([index] if index else []) + deltas
    versions = tuple(_version(p) for p in files)
    cached = _LOADED.get(str(root))
    if cached is not None and cached[0] == versions:
        return cached[1]
    frames, broken = [], []
    for path, version in zip(files, versions):
        known = _FRAMES.get(str(path))
        if known is None or known[0] != version:   # a sweep adds one delta at a time: read only that
            known = (version, _read(root, path, schema))
            if len(_FRAMES) > 4096:
                _FRAMES.clear()
            _FRAMES[str(path)] = known
        frame = known[1]
        if frame is None:
            broken.append(path)
        elif frame.height:
            frames.append(frame)
    rows = pl.DataFrame(schema={c: pl.String for c in HIDDEN} | schema)
    if frames:
        try:
            rows = pl.concat(frames, how="diagonal_relaxed")
        except pl.exceptions.PolarsError:   # config columns of clashing types across files: newest alone
            rows = frames[-1]
        # the last row of a folder wins; a compacted index alone already holds one row a folder (its
        # check is one pass over one column; the unique() gathers all ~130 columns of 100,000 rows)
        if len(frames) > 1 or not rows[FOLDER].is_unique().all():
            rows = rows.unique(FOLDER, keep="last", maintain_order=True)
    catalog = Catalog(rows, files, broken)
    if len(_LOADED) > 16:
        _LOADED.clear()
    _LOADED[str(root)] = (versions, catalog)
    return catalog


_SETTLED: dict[str, tuple[tuple, dict]] = {}   # root -> (the catalog folder's (inode, mtime), Catalog.settled)


def settled(root: Path, schema: dict[str, pl.DataType]) -> dict[str, tuple[str, str]]:
    """``Catalog.settled`` of the store at ``root``, loaded again only when the catalog folder's
    (inode, mtime) changed (every catalog write is a rename in it): a sweep's resume asks it once per
    grid point. A row this misses (two writes in one tick of the mtime) only sends that run to a
    check from its folder."""
    try:
        st = os.lstat(Path(root) / CATALOG_DIR)
        key = (st.st_ino, st.st_mtime_ns)
    except OSError:
        key = ()
    known = _SETTLED.get(str(root))
    if known is not None and key and known[0] == key:
        return known[1]
    out = load(root, schema).settled
    if len(_SETTLED) > 16:
        _SETTLED.clear()
    _SETTLED[str(root)] = (key, out)
    return out


def _version(path: Path) -> tuple:
    try:
        st = os.lstat(path)
    except OSError:
        return (path.name,)
    return path.name, st.st_ino, st.st_size, st.st_mtime_ns


def append(root: Path, rows: pl.DataFrame) -> Path | None:
    """Write ``rows`` as a new delta (hidden temp name, then rename); None when the store gives no
    usable catalog folder (read-only, symlinked): the listing is then only slower."""
    folder = catalog_dir(root)
    if folder is None or rows.height == 0:
        return None
    name = f"{DELTA_PREFIX}{os.getpid()}-{os.urandom(4).hex()}-{time.time_ns()}.parquet"
    return _write(folder, name, rows)


def _write(folder: Path, name: str, rows: pl.DataFrame) -> Path | None:
    tmp = folder / f"{L.TMP_PREFIX}{name}-{os.urandom(6).hex()}"
    try:
        buffer = io.BytesIO()
        rows.write_parquet(buffer, compression="zstd", statistics=False)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        with os.fdopen(fd, "wb") as out:
            out.write(buffer.getbuffer())
        os.replace(tmp, folder / name)
        return folder / name
    except OSError:
        return None
    finally:
        if os.path.lexists(tmp):
            try:
                os.unlink(tmp)
            except OSError:
                pass


def compact(root: Path, schema: dict[str, pl.DataType], keep_folders: set[str] | None = None) -> bool:
    """Fold the index and every delta into a new index, then remove those deltas (and unreadable
    catalog files); ``keep_folders``: drop rows of folders no longer in the store. Returns False
    when another process is compacting (nobody waits) or the catalog folder is not usable."""
    folder = catalog_dir(root)
    if folder is None:
        return False
    try:
        fd = os.open(folder / LOCK, os.O_CREAT | os.O_RDWR | os.O_NOFOLLOW, 0o644)
    except OSError:
        return False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        catalog = load(root, schema)
        rows = catalog.rows
        if keep_folders is not None:
            rows = rows.filter(pl.col(FOLDER).is_in(list(keep_folders)))
        parts = pl.col(FOLDER).str.split_exact("/", 1)
        rows = rows.sort(parts.struct.field("field_0"), parts.struct.field("field_1"))   # the listing's order
        if _write(folder, INDEX, rows) is None:
            return False
        for path in catalog.files:   # folded into the new index (or unreadable)
            if path.name == INDEX:
                continue
            try:
                os.unlink(path)
            except OSError:
                pass
        return True
    finally:
        os.close(fd)


def deltas(root: Path) -> int:
    """How many delta files wait to be folded into the index."""
    return len(_files(root)[1])


def clear(root: Path) -> None:
    """Remove the index and every delta (``tirl store reindex`` rebuilds them from the folders)."""
    index, deltas = _files(root)
    for path in ([index] if index else []) + deltas:
        try:
            os.unlink(path)
        except OSError:
            pass
    _LOADED.pop(str(root), None)
