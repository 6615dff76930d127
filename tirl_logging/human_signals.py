"""``human_signals.parquet``: every instruction, feedback and stop a person gave in a teaching
session (columns: ``tirl_core.spec.signal_log.SIGNAL_COLUMNS``, after ``run_id``), and the journal of a
session in flight (``<store>/.teach/<run_id>.json``), from which a session whose process died
resumes.

``HumanSignalsWriter`` is one of the run folder's writers (``RunSink``): it writes the table when
the run ends, to a ``.part`` file renamed into place inside the run's hidden folder, which the
store renames into place whole. ``read_signals`` reads it back checked (one-line ``StoreError``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tirl_core.spec.atomic_file import replace_from_temp, write_atomic
from tirl_core.spec.signal_log import (MAX_SIGNALS, SIGNAL_COLUMNS, SIGNAL_KINDS, SIGNAL_NAMES, SIGNAL_SOURCES,
                                      SIGNALS_FILE)
from tirl_core.spec.text import one_line

from . import layout as L
from .errors import StoreError

TEACH_JOURNALS = ".teach"          # hidden: the store lists <root>/<experiment>/<run>/ folders only
COUNTERPART_FILE = "counterpart.toml"   # the run's config with teacher 0 simulated: tirl sweep --config
_ARROW = {np.int8: pa.int8(), np.int16: pa.int16(), np.int32: pa.int32(), np.int64: pa.int64(),
          np.bool_: pa.bool_(), str: pa.dictionary(pa.int32(), pa.string())}


def signals_schema() -> pa.Schema:
    return pa.schema([pa.field("run_id", pa.dictionary(pa.int32(), pa.string()))]
                     + [pa.field(name, _ARROW[dt]) for name, dt, _ in SIGNAL_COLUMNS])


def signals_table(run_id: str, rows: list[dict]) -> pa.Table:
    schema = signals_schema()
    columns = {"run_id": [run_id] * len(rows)}
    for name, _, _ in SIGNAL_COLUMNS:
        columns[name] = [r[name] for r in rows]
    arrays = []
    for f in schema:
        if pa.types.is_dictionary(f.type):
            arrays.append(pa.array(columns[f.name], pa.string()).dictionary_encode())
        else:
            arrays.append(pa.array(columns[f.name], f.type))
    return pa.Table.from_arrays(arrays, schema=schema)


def write_signals(path: Path, run_id: str, rows: list[dict]) -> int:
    """Write the table (then rename): returns its size in bytes."""
    table = signals_table(run_id, rows)
    replace_from_temp(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))
    return path.stat().st_size


class HumanSignalsWriter:
    """A RunSink writer: ``rows`` (a callable giving the signal rows, read at the end) become the run's
    ``human_signals.parquet``."""

    def __init__(self, rows, counterpart_toml: str | None = None) -> None:
        self.rows, self.counterpart_toml = rows, counterpart_toml
        self.directory: Path | None = None
        self.summary: dict | None = None
        self.run_id = ""

    def start(self, meta) -> None:
        self.run_id = meta.run_id

    def chunk(self, columns) -> None: ...

    def episode(self, summary) -> None: ...

    def end(self, status: str, info: dict) -> None:
        rows = list(self.rows())
        size = write_signals(self.directory / SIGNALS_FILE, self.run_id, rows)
        self.summary = {"rows": len(rows), "files": {SIGNALS_FILE: size}}
        if self.counterpart_toml is not None:   # the simulated teacher at the person's sparsity
            path = self.directory / COUNTERPART_FILE
            write_atomic(path, self.counterpart_toml)
            self.summary["files"][COUNTERPART_FILE] = path.stat().st_size


def read_signals(root: Path, run_dir: Path) -> list[dict]:
    """The stored signal rows of a run (seq order), checked: columns, kinds, sources, counts."""
    path = Path(run_dir) / SIGNALS_FILE
    where = f"{path}"
    if not L.inside(Path(root), path) or not path.is_file() or path.is_symlink():
        raise StoreError(f"{where}: no human signals table in this run (not a teaching session)")
    try:
        meta = pq.ParquetFile(path).metadata
        if meta.num_rows > MAX_SIGNALS:
            raise StoreError(f"{where}: {meta.num_rows} rows, more than {MAX_SIGNALS}")
        table = pq.read_table(path)
    except StoreError:
        raise
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise StoreError(f"{where}: unreadable Parquet ({one_line(str(exc), 160)})") from None
    missing = [n for n in SIGNAL_NAMES if n not in table.column_names]
    if missing:
        raise StoreError(f"{where}: missing column(s) {', '.join(missing)}")
    rows = table.select(SIGNAL_NAMES).to_pylist()
    for r in rows:
        if r["kind"] not in SIGNAL_KINDS or r["source"] not in SIGNAL_SOURCES or any(v is None for v in r.values()):
            raise StoreError(f"{where}: row seq={r['seq']!r} is not a signal "
                             f"(kind {r['kind']!r}, source {r['source']!r})")
    rows.sort(key=lambda r: r["seq"])
    if [r["seq"] for r in rows] != list(range(len(rows))):
        raise StoreError(f"{where}: seq is not 0..{len(rows) - 1}")
    return rows


def journal_path(root: Path, run_id: str) -> Path:
    return Path(root) / TEACH_JOURNALS / f"{L.check_name(run_id, 'run id')}.json"


def write_journal(root: Path, doc: dict) -> None:
    """Rewrite a session's journal (then rename), with the identity of the process writing it."""
    folder = Path(root) / TEACH_JOURNALS
    L.make_store_folder(Path(root), folder)
    L.write_json(journal_path(root, doc["run_id"]), {**doc, **L.process_identity()})


def read_journal(root: Path, run_id: str) -> dict | None:
    path = journal_path(root, run_id)
    if not path.exists():
        return None
    return L.read_json(Path(root), path, max_bytes=256 << 20, max_depth=None)


def journals(root: Path, *, in_flight: bool = False) -> list[str]:
    """Run ids of the sessions whose process died before storing them (a journal left behind);
    ``in_flight``: those whose process is still teaching instead."""
    folder = Path(root) / TEACH_JOURNALS
    if not folder.is_dir() or folder.is_symlink():
        return []
    out = []
    for path in sorted(folder.glob("*.json")):
        if not path.is_file() or path.is_symlink():
            continue
        try:
            alive = L.writer_alive(L.read_json(Path(root), path, max_bytes=256 << 20, max_depth=None))
        except StoreError:
            continue          # unreadable: nothing to resume from
        if alive == in_flight:
            out.append(path.stem)
    return out


def remove_journal(root: Path, run_id: str) -> None:
    try:
        journal_path(root, run_id).unlink()
    except FileNotFoundError:
        pass


WALL_CLOCK_COLUMNS = ("wall_time_s",)     # the only values a replay cannot give back


def differing_tables(root_a: Path, root_b: Path, run_id: str) -> list[str]:
    """The tables (and columns) of run ``run_id`` that differ between two stores, wall-clock columns
    aside: empty when the two runs are the same bit for bit (NaN equal to NaN)."""
    from .store import open_store
    a, b = open_store(root_a), open_store(root_b)
    out = []
    for table in ("steps", "episodes", "maps"):
        order = {"steps": ["global_step"], "episodes": ["episode"]}.get(table)
        x, y = getattr(a, table)(run_id).collect(), getattr(b, table)(run_id).collect()
        if order is None:
            order = [c for c in ("episode", "map", "teacher", "cell", "action") if c in x.columns]
        x, y = x.sort(order), y.sort(order)
        if x.columns != y.columns or x.height != y.height:
            out.append(f"{table} (shape {x.shape} vs {y.shape})")
            continue
        bad = [c for c in x.columns if c not in WALL_CLOCK_COLUMNS and not x[c].equals(y[c], check_names=False)]
        if bad:
            out.append(f"{table} ({', '.join(bad)})")
    return out
