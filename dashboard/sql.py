"""SQL over the run store for the Query view: ``query(store_root, sql) -> polars.DataFrame`` and the
example questions, on a DuckDB connection that can only read the store.

Views: ``runs`` (one row per run folder, with ``variant``), ``episodes``, ``steps``, ``maps`` (complete
runs). They come from ``tirl_logging.query.connect`` when the store has it (issue 12: DuckDB-readable
tables, per-cell maps, ``docs/queries.sql``); until then from a small stand-in here: the tables as
pyarrow datasets registered in DuckDB (DuckDB cannot read the float16 step columns of this store
version itself), maps as stored (one row per map, values as a float32 blob).

Read-only, two locks: only SELECT statements run (no COPY, ATTACH, INSTALL, SET, CREATE...), and
the connection has file access switched off (``enable_external_access = false``, then the
configuration locked) except, for views that read Parquet files themselves, the store folder.
"""

from __future__ import annotations

import importlib
import threading
from dataclasses import dataclass
from pathlib import Path

import polars as pl

import tirl_logging

VIEWS = ("runs", "episodes", "steps", "maps")
EXAMPLES_FILE = Path(__file__).resolve().parent.parent / "docs" / "queries.sql"
MAX_ROWS = 10_000           # rows shown in the page (downloads: up to MAX_DOWNLOAD_ROWS)
MAX_DOWNLOAD_ROWS = 1_000_000

# Questions that run on the stand-in views and on the store issue's views alike.
BUILTIN_EXAMPLES = [
    ("runs per experiment and reading", """
select experiment, variant, count(*) as runs, sum(case when status = 'complete' then 1 else 0 end) as complete,
       sum(case when outcome = 'trapped' then 1 else 0 end) as trapped
from runs group by experiment, variant order by experiment, variant"""),
    ("Exp 2: mean episode length per sparsity over episodes 120-140 (after the swap)", """
with per_seed as (
    select sparsity, seed, avg(length) as mean_length
    from episodes where experiment = 'exp2' and episode between 120 and 140
    group by sparsity, seed)
select sparsity, count(*) as seeds, avg(mean_length) as mean_length, stddev_samp(mean_length) as sd_over_seeds
from per_seed group by sparsity order by sparsity"""),
    ("trapped runs and their cut episodes", """
select r.run_id, r.experiment, r.sparsity, r.seed, r.episodes, r.total_steps,
       sum(case when not e.reached_goal then 1 else 0 end) as cut_episodes
from runs r join episodes e using (run_id)
where r.outcome = 'trapped' group by all order by r.experiment, r.sparsity, r.seed"""),
    ("Exp 3: trust in / out of the zone at the last episode of each run", """
select seed, sparsity, episode, trust_in_zone_t0, trust_out_zone_t0
from episodes where experiment = 'exp3'
qualify row_number() over (partition by run_id order by episode desc) = 1
order by sparsity, seed"""),
    ("steps spent inside teacher 0's zone in the first 10 episodes, per experiment and sparsity", """
select experiment, sparsity, count(distinct run_id) as runs,
       sum(case when in_zone_t0 then 1 else 0 end) / count(distinct run_id) as steps_in_zone_per_run
from steps where episode < 10 and in_zone_t0 is not null
group by experiment, sparsity order by experiment, sparsity"""),
]


def _store_query_module():
    """tirl_logging.query when the store has it (the store issue), else None. Looked up by name so
    this module works before and after that merge."""
    try:
        return importlib.import_module("tirl_logging.query")
    except ImportError:
        return None


@dataclass
class Connection:
    con: object
    lock: threading.Lock
    source: str          # "tirl_logging.query" or "stand-in"


def _stand_in(store) -> object:
    import duckdb
    import pyarrow as pa
    import pyarrow.dataset as ds
    con = duckdb.connect(":memory:", config={"autoinstall_known_extensions": "false",
                                             "autoload_known_extensions": "false"})
    runs = store.runs()
    if runs.height:
        runs = runs.select([c for c, t in runs.schema.items() if not t.is_nested() and t != pl.Object])
        from tirl_core.records import variant_of
        reading = [c for c in runs.columns if c.startswith("reading_")]
        runs = runs.with_columns(pl.Series("variant", [
            variant_of({c.removeprefix("reading_"): r[c] for c in reading if r[c] is not None}, int(r["n_teachers"] or 0))
            for r in runs.select(reading + ["n_teachers"]).iter_rows(named=True)], dtype=pl.String))
    con.register("_runs", runs.to_arrow())
    con.execute("create table runs as select * from _runs")
    con.unregister("_runs")
    complete = runs.filter(pl.col("status") == "complete")["run_id"].to_list() if runs.height else []
    from tirl_logging.layout import TABLE_FILES
    root = Path(store.root).resolve()
    for table in ("episodes", "steps", "maps"):
        files = []
        for rid in complete:
            path = Path(store.run_dir(rid)) / TABLE_FILES[table]
            if path.is_file() and path.resolve().is_relative_to(root):
                files.append(str(path))
        if files:
            schema = pa.unify_schemas([ds.dataset(f, format="parquet").schema for f in files],
                                      promote_options="permissive")
            # DuckDB takes no Arrow float16: the dataset casts those columns to float32 as it reads
            schema = pa.schema([f.with_type(pa.float32()) if pa.types.is_float16(f.type) else f for f in schema])
            con.register(table, ds.dataset(files, format="parquet", schema=schema))
        else:
            con.execute(f"create view {table} as select cast(null as varchar) as run_id where false")
    return con


def _lock_down(con, root: Path, file_views: bool) -> None:
    """No file access from SQL (the store folder only, when the views read files themselves)."""
    if file_views:
        con.execute("set allowed_directories = [?]", [str(root.resolve()) + "/"])
    con.execute("set enable_external_access = false")
    con.execute("set lock_configuration = true")


_connections: dict[tuple[str, str], Connection] = {}
_guard = threading.Lock()


def connect(store_root: str | Path, signature: str = "", store=None) -> Connection:
    """The store's read-only connection, built once per (root, store signature). ``store``: an open
    Store of that root (the dashboard's snapshot, which lists the run folders once)."""
    key = (str(store_root), signature)
    with _guard:
        if key not in _connections:
            store = store if store is not None else tirl_logging.open_store(store_root)
            module = _store_query_module()
            if module is not None and hasattr(module, "connect"):
                con, source = module.connect(store), "tirl_logging.query"
            else:
                con, source = _stand_in(store), "stand-in"
            _lock_down(con, Path(store_root), file_views=source != "stand-in")
            for old in [k for k in _connections if k[0] == key[0]]:
                _connections.pop(old).con.close()
            _connections[key] = Connection(con, threading.Lock(), source)
        return _connections[key]


class QueryError(ValueError):
    """A statement that is not allowed or that DuckDB rejects: one line for the page."""


def check_read_only(con, sql: str) -> list:
    """The statements of ``sql``; QueryError unless every one is a SELECT."""
    import duckdb
    try:
        statements = con.extract_statements(sql)
    except duckdb.Error as exc:
        raise QueryError(first_line(exc)) from None
    if not statements:
        raise QueryError("no statement")
    for s in statements:
        if s.type != duckdb.StatementType.SELECT:
            raise QueryError(f"only SELECT statements run here (this one is {s.type.name}): the store is read-only")
    return statements


def first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def query(store_root: str | Path, sql: str, *, signature: str = "", limit: int = MAX_ROWS,
          store=None) -> tuple[pl.DataFrame, bool]:
    """The result of the last statement of ``sql`` (up to ``limit`` rows) and whether it was cut."""
    import duckdb
    c = connect(store_root, signature, store)
    with c.lock:
        statements = check_read_only(c.con, sql)
        try:
            for s in statements[:-1]:
                c.con.execute(s.query)
            rel = c.con.sql(statements[-1].query)
            frame = rel.limit(limit + 1).pl()
        except duckdb.Error as exc:
            raise QueryError(first_line(exc)) from None
    return frame.head(limit), frame.height > limit


def examples() -> list[tuple[str, str]]:
    """(title, SQL) of the example questions: docs/queries.sql when the store's views are there
    (it is written for them), else the built-in ones."""
    module = _store_query_module()
    if module is not None and hasattr(module, "split_statements") and EXAMPLES_FILE.is_file():
        try:
            found = module.split_statements(EXAMPLES_FILE.read_text())
            if found:
                return [(title or f"question {i + 1}", body) for i, (title, body) in enumerate(found)]
        except (OSError, ValueError):
            pass
    return [(title, body.strip()) for title, body in BUILTIN_EXAMPLES]
