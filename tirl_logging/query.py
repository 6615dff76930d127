"""DuckDB over a run store: ready views, so SQL needs no project code.

    con = tirl_logging.query.connect("runs")
    con.sql("select experiment, avg(length) from episodes group by 1").pl()

Views (complete runs only, except ``runs``):

- ``runs``: one row per run folder: status, outcome, key columns, counts, times and the resolved
  config flattened (``"agent.tau"``, ``"teachers.0.sparsity"``: quote names with dots);
- ``steps``, ``episodes``: the tables of every complete run (``union_by_name``: a run without
  teacher k has nulls in the ``_t{k}`` columns), with the columns readers give back
  (``next_state``, ``followed_t{k}``) computed as ``schema.GiveBack`` says;
- ``map_changes``: the maps tables as stored (the values that changed since the episode before);
- ``maps``: every map per cell at every episode it was taken at: ``episode``, ``map``, ``teacher``,
  ``cell``, ``row``, ``col``, ``action`` (h and policy; null for trust and v), ``value``;
- ``episode_teachers``: episodes with one row per (episode, teacher) and the per-teacher columns
  without their ``_t{k}`` suffix, for questions over any number of teachers;
- ``cells`` (run_id, cell, row, col, wall, on_optimal_path) and ``zone_cells`` (run_id, teacher,
  name, cell, row, col: the cells inside teacher k's zones), from each run's ``maze.json``.

Only paths the store lists (manifests checked by ``Store``) go into the views.
"""

from __future__ import annotations

from pathlib import Path

import polars as pl

from . import layout as L
from . import schema as S
from .errors import StoreError
from .store import Store, open_store

# DuckDB type names of the dtypes readers return (for the typed empty views of an empty store).
_SQL_TYPES = {pl.String: "VARCHAR", pl.Int8: "TINYINT", pl.Int16: "SMALLINT", pl.Int32: "INTEGER",
              pl.Int64: "BIGINT", pl.UInt8: "UTINYINT", pl.Float32: "FLOAT", pl.Float64: "DOUBLE",
              pl.Boolean: "BOOLEAN"}
VIEWS = ("runs", "steps", "episodes", "maps", "map_changes", "episode_teachers", "cells", "zone_cells")


def _sql_type(dtype: pl.DataType) -> str:
    return _SQL_TYPES[dtype]


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _literal(text: str) -> str:
    return "'" + str(text).replace("'", "''") + "'"


def _file_list(paths: list[Path]) -> str:
    return "[" + ", ".join(_literal(p) for p in paths) + "]"


def _table_view(con, table: S.Table, paths: list[Path], n_teachers: int, name: str) -> None:
    cols = table.expanded(n_teachers)
    if not paths:
        select = ", ".join(f"cast(null as {_sql_type(c.dtype)}) as {_quote(c.name)}" for c in cols)
        con.execute(f"create or replace view {name} as select {select} where false")
        return
    joined = {c.name for c in table.joined_keys}
    exprs = []
    for c in cols:
        if c.name in joined:  # from the manifests: the file holds run_id only
            exprs.append(f"k.{_quote(c.name)}")
        elif c.give_back is None:
            exprs.append(f"t.{_quote(c.name)}")
        else:
            exprs.append(f"{c.give_back.sql.format(k=c.teacher)} as {_quote(c.name)}")
    source = f"read_parquet({_file_list(paths)}, union_by_name = true) t"
    if joined:
        source += " left join _run_keys k using (run_id)"
    con.execute(f"create or replace view {name} as select {', '.join(exprs)} from {source}")


def _episode_teachers_view(con, n_teachers: int) -> None:
    keys = [c.name for c in S.KEY_COLUMNS] + ["episode"]
    per_teacher = [c for c in S.EPISODES.columns if c.per_teacher]
    parts = []
    for k in range(max(1, n_teachers)):
        cols = [_quote(n) for n in keys] + [f"{k} as teacher"]
        if k < n_teachers:
            cols += [f"{_quote(c.name.format(k=k))} as {_quote(c.name.replace('_t{k}', ''))}" for c in per_teacher]
            where = f"where {_quote(per_teacher[0].name.format(k=k))} is not null"
        else:  # no run has a teacher: typed, empty
            cols += [f"cast(null as {_sql_type(c.dtype)}) as {_quote(c.name.replace('_t{k}', ''))}" for c in per_teacher]
            where = "where false"
        parts.append(f"select {', '.join(cols)} from episodes {where}")
    con.execute("create or replace view episode_teachers as " + " union all ".join(parts))


def _maps_view(con) -> None:
    """maps: every cell (and action) of every map at every episode it was taken at, from the change
    rows: the value of the latest row at or before the episode (an ASOF join)."""
    keys = ", ".join(f"g.{_quote(c.name)}" for c in S.KEY_COLUMNS)
    key_cols = ", ".join(_quote(c.name) for c in S.KEY_COLUMNS)
    # Subqueries, not CTEs: DuckDB materializes a CTE used twice, and then no filter reaches the scans.
    con.execute(f"""
        create or replace view maps as
        select {keys}, g.episode, g.map, g.teacher, g.size, g.cell,
               case when g.size > 0 then g.cell // g.size end as "row", case when g.size > 0 then g.cell % g.size end as col,
               cast(nullif(g.a, -1) as TINYINT) as action, c.value
        from (select p.*, t.episode
              from (select distinct run_id, map, teacher, episode from map_changes where cell = 0) t
              join (select distinct {key_cols}, map, teacher, size, cell, coalesce(action, -1) as a
                    from map_changes) p using (run_id, map, teacher)) g
        asof join (select run_id, map, teacher, cell, coalesce(action, -1) as a, episode, value from map_changes) c
          on c.run_id = g.run_id and c.map = g.map and c.teacher = g.teacher and c.cell = g.cell and c.a = g.a
         and c.episode <= g.episode""")


def _maze_views(con, mazes: dict[str, Path]) -> None:
    """cells and zone_cells from the runs' maze.json (read lazily by DuckDB, only when asked)."""
    if not mazes:
        con.execute("create or replace view cells as select cast(null as VARCHAR) as run_id, 0 as cell, 0 as \"row\", "
                    "0 as col, false as wall, false as on_optimal_path where false")
        con.execute("create or replace view zone_cells as select cast(null as VARCHAR) as run_id, 0 as teacher, "
                    "cast(null as VARCHAR) as name, 0 as cell, 0 as \"row\", 0 as col where false")
        return
    files = ", ".join(f"({_literal(rid)}, {_literal(path)})" for rid, path in mazes.items())
    columns = ("{'size': 'INTEGER', 'shape': 'INTEGER[]', 'walls': 'VARCHAR[]', 'optimal_path': 'INTEGER[][]', "
               "'teachers': 'STRUCT(\"index\" INTEGER, name VARCHAR, zone_mask VARCHAR[])[]'}")
    # The maze is size x size; a gym env's document says its grid (rows, cols) in "shape".
    con.execute(f"""
        create or replace view _mazes as
        select f.run_id, coalesce(m.shape[1], m.size) as n_rows, coalesce(m.shape[2], m.size) as n_cols,
               m.walls, m.optimal_path, m.teachers
        from read_json({_file_list(list(mazes.values()))}, columns = {columns}, filename = true) m
        join (values {files}) f(run_id, path) on m.filename = f.path""")
    con.execute("""
        create or replace view cells as
        with grid as (select run_id, n_cols, optimal_path, walls, unnest(range(n_rows * n_cols)) as cell from _mazes)
        select run_id, cell, cell // n_cols as "row", cell % n_cols as col,
               substr(walls[cell // n_cols + 1], cell % n_cols + 1, 1) = '#' as wall,
               list_contains(optimal_path, [cell // n_cols, cell % n_cols]) as on_optimal_path
        from grid""")
    con.execute("""
        create or replace view zone_cells as
        with t as (select run_id, n_cols, unnest(teachers) as t from _mazes),
        r as (select run_id, n_cols, t."index" as teacher, t.name as name,
                     unnest(range(len(t.zone_mask))) as "row", unnest(t.zone_mask) as mask from t),
        c as (select run_id, n_cols, teacher, name, "row", unnest(range(n_cols)) as col, mask from r)
        select run_id, teacher, name, "row" * n_cols + col as cell, "row", col
        from c where substr(mask, col + 1, 1) = 'z'""")


def connect(store: Store | str | Path, database: str = ":memory:"):
    """A DuckDB connection with the store's views (see the module doc). Needs the ``duckdb`` package."""
    import duckdb
    store = store if isinstance(store, Store) else open_store(store)
    con = duckdb.connect(database, config={"autoinstall_known_extensions": "false"})
    runs = store.runs()
    con.register("_runs_frame", runs.to_arrow())
    con.execute("create or replace table runs as select * from _runs_frame")
    con.unregister("_runs_frame")
    entries = store._results(None)  # complete runs, checked by the store
    n_teachers = max((e.n_teachers for e in entries), default=0)
    keys = pl.DataFrame([{c.name: (e.manifest.get("key") or {}).get(c.name) for c in S.KEY_COLUMNS} | {"run_id": e.run_id}
                         for e in entries], schema={c.name: c.dtype for c in S.KEY_COLUMNS})
    con.register("_run_keys_frame", keys.to_arrow())
    con.execute("create or replace table _run_keys as select * from _run_keys_frame")
    con.unregister("_run_keys_frame")
    for table, name in ((S.STEPS, "steps"), (S.EPISODES, "episodes"), (S.MAPS, "map_changes")):
        paths = []
        for e in entries:
            path = e.path / L.TABLE_FILES[table.name]
            if path.is_file() and L.inside(store.root, path):
                store._check_parquet(path, e.run_id, table.name, e.grid, e.n_teachers)
                paths.append(path)
        _table_view(con, table, paths, n_teachers, name)
    _episode_teachers_view(con, n_teachers)
    _maps_view(con)
    _maze_views(con, {e.run_id: e.path / L.MAZE for e in entries
                      if (e.path / L.MAZE).is_file() and L.inside(store.root, e.path / L.MAZE)})
    return con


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
    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    return StoreError(f"SQL{f' ({title})' if title else ''}: {first}")


def relations(con, text: str):
    """(title, relation or None) for every statement of ``text``, executed in order; DuckDB errors
    (here or when the caller fetches, see ``fetch``) become one-line StoreErrors."""
    import duckdb
    for title, statement in split_statements(text):
        try:
            yield title, con.sql(statement)
        except duckdb.Error as exc:
            raise sql_error(title, exc) from None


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


def write(rel, fmt: str, path: Path, title: str = "") -> None:
    """A result as csv, parquet or json (an array of objects) at ``path``: written, then renamed."""
    import os
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        if fmt in ("table", "csv"):
            fetch(title, rel.write_csv, str(tmp))
        elif fmt == "parquet":
            fetch(title, rel.write_parquet, str(tmp))
        else:
            view = "_tirl_result"
            fetch(title, rel.create_view, view)
            fetch(title, rel.query, view, f"copy {view} to {_literal(tmp)} (format json, array true)")
        os.replace(tmp, path)
    except OSError as exc:
        raise StoreError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        tmp.unlink(missing_ok=True)


def text(rel, fmt: str, title: str = "") -> str:
    """A result as csv or json text."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"result.{fmt}"
        write(rel, fmt, out, title)
        return out.read_text()
