"""SQL over the run store for the Query view: ``query(store_root, sql) -> polars.DataFrame`` and the
example questions, on a DuckDB connection that can only read the store.

The views (``runs``, ``episodes``, ``steps``, ``maps``, ``episode_teachers``, ``cells``, ``zone_cells``,
``map_changes``) are ``tirl_logging.query.connect``'s, the ones ``tirl query`` uses, and ``run_metrics``
(the metric registry's per-run table, as run_metrics.csv; computed the first time a statement names
it); the examples are
``docs/queries.sql`` (the questions the store answers in SQL) and a few of the dashboard's own.

Read-only, two locks: only SELECT statements run (no COPY, ATTACH, INSTALL, SET, CREATE...), and
the connection has file access switched off (``enable_external_access = false``, then the
configuration locked) except for the store folder, which the views read.

Bounded: each statement reads only the runs its filters can touch, a shown result is cut at
``MAX_ROWS`` rows (a plain scan of ``maps`` is answered a slice at a time, so a LIMIT never needs the
whole store), DuckDB's memory is capped (``tirl_logging.query.QUERY_MEMORY``, no spilling), and a
cut result says how many rows the whole would have (``count_rows``, within ``COUNT_SECONDS``).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import polars as pl

from dashboard import data
from tirl_logging import StoreError, open_store
from tirl_logging import query as store_query
from tirl_report import registry

VIEWS = store_query.VIEWS + (registry.SQL_VIEW,)
EXAMPLES_FILE = Path(__file__).resolve().parent.parent / "docs" / "queries.sql"
MAX_ROWS = 10_000           # rows shown in the page (downloads: up to MAX_DOWNLOAD_ROWS)
MAX_DOWNLOAD_ROWS = 1_000_000
# A shared link runs its ?sql= on open: one question must not hold both cores or the connection for long.
QUERY_SECONDS = 60
COUNT_SECONDS = 10          # counting the rows of a cut result: given up after this long
# What the page says instead of query.RELIST_HINT: its connection lists the store as the page last read it.
RELIST = f"press {data.RELOAD_LABEL} in the sidebar to query the store as it is"

# The dashboard's own questions, after docs/queries.sql's.
DASHBOARD_EXAMPLES = [
    ("runs per experiment, status and outcome", """
select experiment, status, outcome, count(*) as runs, sum(total_steps) as steps
from runs group by all order by experiment, status, outcome"""),
    ("trapped runs and their cut episodes", """
select r.run_id, r.experiment, r.sparsity, r.seed, r.episodes, r.total_steps,
       sum(case when e.reached_goal then 0 else 1 end) as cut_episodes
from runs r join episodes e using (run_id)
where r.outcome = 'trapped' group by all order by r.experiment, r.sparsity, r.seed"""),
    ("the metric registry's per-run numbers (as run_metrics.csv and Runs)", """
select run_id, experiment, variant, sparsity, seed, final10, final_success, episodes_to_converge,
       traj_own_t0, map_visited_in_t0, map_in_t0
from run_metrics order by experiment, variant, sparsity, seed"""),
]


@dataclass
class Connection:
    con: object
    lock: threading.Lock
    store: object = None
    has_metrics: bool = False      # the registry's run_metrics view, added the first time a statement names it


def _lock_down(con, root: Path) -> None:
    """No file access from SQL but the store folder (the views read its files). The connection has
    no temp folder (DuckDB would add it to the allowed directories, and it writes) and a memory cap
    (``tirl_logging.query.connect``); locking the configuration keeps them."""
    con.execute("set temp_directory = ''")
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
            con = store_query.connect(store if store is not None else store_root)
            _lock_down(con, Path(store_root))
            for old in [k for k in _connections if k[0] == key[0]]:
                _connections.pop(old).con.close()
            _connections[key] = Connection(con, threading.Lock(), store if store is not None else store_root)
        return _connections[key]


def _forget(con) -> None:
    """Drop the views the last statement made for itself (its result is fetched)."""
    import duckdb
    try:
        store_query.drop_statement_views(con)
    except duckdb.Error:
        pass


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
          store=None) -> tuple[pl.DataFrame, store_query.Capped | None]:
    """The result of the last statement of ``sql`` (up to ``limit`` rows and
    ``tirl_logging.query.RESULT_MAX_BYTES``) and, when it was cut, how (None: the whole result)."""
    import time

    import duckdb
    try:
        c = connect(store_root, signature, store)
    except StoreError as exc:
        raise _relisted(exc) from None
    with c.lock:
        statements = check_read_only(c.con, sql)
        if not c.has_metrics and registry.mentions_sql_view(sql):
            registry.register_sql(c.con, c.store if hasattr(c.store, "episodes") else open_store(c.store))
            c.has_metrics = True
        timer = threading.Timer(QUERY_SECONDS, c.con.interrupt)
        timer.start()
        deadline = time.monotonic() + QUERY_SECONDS
        try:
            for s in statements[:-1]:   # checked, their results not shown
                store_query.statement(c.con, s.query).limit(0).fetchall()
            rel = store_query.statement(c.con, statements[-1].query, rows=limit + 1, deadline=deadline)
            got = store_query.capped_fetch(rel.limit(limit + 1), limit + 1)
        except duckdb.InterruptException:
            raise QueryError(f"stopped after {QUERY_SECONDS} s: narrow the question (a where clause, a limit, "
                             "fewer runs) or run it with `tirl query`") from None
        except duckdb.Error as exc:
            raise QueryError(str(store_query.sql_error("", exc)).removeprefix("SQL: ")) from None
        except StoreError as exc:
            raise _relisted(exc) from None
        finally:
            timer.cancel()
            _forget(c.con)
    if got.cut == "bytes":
        return got.frame, got
    return got.frame.head(limit), got if got.frame.height > limit else None


def _relisted(exc: StoreError) -> QueryError:
    """A run changed since the page listed the store (found by the SQL reader's proof): one line
    that says how to list it again here."""
    return QueryError(str(exc).replace(store_query.RELIST_HINT, RELIST))


def count_rows(store_root: str | Path, sql: str, *, signature: str = "", store=None) -> int | None:
    """How many rows the last statement of ``sql`` gives in full, or None when counting them takes
    longer than ``COUNT_SECONDS`` (or more memory than the cap)."""
    import duckdb
    try:
        c = connect(store_root, signature, store)
    except StoreError:   # (the query itself says so)
        return None
    with c.lock:
        statements = check_read_only(c.con, sql)
        timer = threading.Timer(COUNT_SECONDS, c.con.interrupt)
        timer.start()
        try:
            return store_query.row_count(c.con, statements[-1].query)
        except (duckdb.Error, StoreError):
            return None
        finally:
            timer.cancel()
            _forget(c.con)


def shown_rows(shown: int, total: int | None, cut: bool) -> str:
    """The caption of a result: its rows, or for a cut one how many the whole result has."""
    if not cut:
        return f"{shown:,} row(s)."
    whole = (f"{total:,}" if total is not None
             else f"more than {shown:,} (counting them took longer than {COUNT_SECONDS} s)")
    return (f"The first {shown:,} rows of {whole} (downloads have up to {MAX_DOWNLOAD_ROWS:,}): a where clause "
            "or a limit narrows the result.")


def examples() -> list[tuple[str, str]]:
    """(title, SQL) of the example questions: docs/queries.sql's, then the dashboard's own."""
    found: list[tuple[str, str]] = []
    try:
        found = store_query.split_statements(EXAMPLES_FILE.read_text())
    except (OSError, ValueError):
        pass
    out = [(title.split(":")[0].replace("_", " ") if title else f"question {i + 1}", body)
           for i, (title, body) in enumerate(found)]
    return out + [(title, body.strip()) for title, body in DASHBOARD_EXAMPLES]
