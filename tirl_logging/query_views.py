"""The SQL of the store's DuckDB views over a set of runs (``query`` puts them in a connection).

Every view reads its runs' files with one ``read_parquet`` (or ``read_json``) call per teacher
count (``table_sql``; and one for the shared runs' trajectories), so a LIMIT stops the scan early, a
projection reads only its columns and a filter on a stored column skips row groups by their
statistics. A run column (key column or label) a file does not hold is a per-file constant: a lookup
by the scan's ``file_index`` in a list (no join, and no row-by-row work beyond an array index). A
run column a statement never reads is a typed null, even one the file stores (``run_id``): a UNION ALL
keeps its first column when nothing is read (``count(*)``), and a null lets DuckDB count the rows from
the files' footers instead of reading that column.
Derived columns are computed inside one scan in file order, never across the whole store:

- ``next_state`` (``schema.NEXT_STATE``): the next row's state. A run's rows are in step order and the
  file stores ``next_state`` at every episode's last step, so ``lead(state) over ()`` over the scan
  (files in order, each whole) is the next row of the same episode; ``OVER ()`` is DuckDB's streaming
  window (a partitioned window would sort the whole input first). A window stops filters from
  reaching the scan, so the statement scope (``query_scope``) asks for it only when a statement
  reads ``next_state`` (by name or ``*``), and then passes its run and episode filters below it.
- a shared run's steps (``trajectories``): its trajectory's rows of its episodes, its silent
  teachers' columns computed per row (in zone: a lookup in the zone masks of ``ZONE_MASKS``).
- ``maps``: each map per cell at every episode it was taken at, from the change rows: an ASOF join of
  the grid (taken episodes x the run's cells, from the catalog) against the change rows.

Each builder gives the same columns, in the same order, for any set of runs (teacher columns the
set's runs lack are typed nulls), so a statement binds the same way against the whole store and
against the few runs its filters leave.
"""

from __future__ import annotations

from dataclasses import dataclass

import polars as pl

from . import schema as S
from . import trajectories as T
from .labels import LABEL_COLUMNS

_SQL_TYPES = {pl.String: "VARCHAR", pl.Int8: "TINYINT", pl.Int16: "SMALLINT", pl.Int32: "INTEGER",
              pl.Int64: "BIGINT", pl.UInt8: "UTINYINT", pl.Float32: "FLOAT", pl.Float64: "DOUBLE",
              pl.Boolean: "BOOLEAN"}
RUN_COLUMNS: tuple[S.Column, ...] = S.KEY_COLUMNS + LABEL_COLUMNS   # constant within a run, in every view
PER_ACTION_MAPS = tuple(kind for kind, (_, per_action, _, _) in S.MAP_KINDS.items() if per_action)
NO_ACTION = -1      # the action of a map without one (trust, v) in join keys (null does not join)


def sql_type(dtype: pl.DataType) -> str:
    return _SQL_TYPES[dtype]


def quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def literal(value) -> str:
    """A Python value as a SQL literal (text quoted, floats exact)."""
    if value is None:
        return "NULL"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return "'" + str(value).replace("'", "''") + "'"


def file_list(paths: list[str]) -> str:
    return "[" + ", ".join(literal(p) for p in paths) + "]"


@dataclass(frozen=True)
class CatalogRun:
    """What the views need of one complete run (one row of the connection's ``_catalog`` table)."""

    index: int              # position in the catalog (the order of every scan)
    run_id: str
    n_teachers: int
    episodes: int           # episodes run (manifest): slices of the maps view
    size: int               # grid facts of the checked maze document (validate.grid_of)
    n_cells: int
    n_actions: int
    files: dict             # table name -> path, or None when the run has no such file
    maze: str | None        # maze.json path
    maze_key: str | None    # a digest of its bytes: runs of one condition share one document
    values: dict            # RUN_COLUMNS values
    zone_at: tuple | None = None   # a shared run (its steps file the trajectory's): per teacher, where its
                                   # zone mask (n_cells booleans) starts in ZONE_MASKS' list
    file_episodes: int | None = None   # a shared run: the episodes its steps file holds (its footer's
                                       # statistics; None: unknown): more than the run's are cut


RUN_LISTS = "_run_lists"   # one row: per run column, the list of its values in catalog order (query.connect)
CATALOG = "_catalog"       # one row per complete run (query.connect)
ZONE_MASKS = "_zone_masks"  # one row, ``mask``: the shared runs' zone masks end to end (query.connect)
RUN_COLUMN_NAMES = frozenset(c.name for c in RUN_COLUMNS)   # the names of the run columns (RUN_COLUMNS)


def _catalog_index(runs: list[CatalogRun], table: str) -> str:
    """The catalog index of the run whose file a row of ``table``'s scan comes from."""
    first = runs[0].index
    if [r.index for r in runs] == list(range(first, first + len(runs))):
        return f"({table}.file_index::BIGINT + {first})"
    return f"(cast([{', '.join(str(r.index) for r in runs)}] as INTEGER[]))[{table}.file_index::BIGINT + 1]"


def _catalog_runs(runs: list[CatalogRun]) -> str:
    """A condition on the catalog's ``index`` that keeps ``runs``."""
    first = runs[0].index
    if [r.index for r in runs] == list(range(first, first + len(runs))):
        return f"index between {first} and {first + len(runs) - 1}"
    return f"index in ({', '.join(str(r.index) for r in runs)})"


def _per_file(col: S.Column, runs: list[CatalogRun], run: str) -> str:
    """A run column as an expression of a scan's rows: a literal when every run agrees (DuckDB folds a
    condition on it), else the row's run's entry of the column's list in ``RUN_LISTS`` (alias ``l``;
    ``run``: the expression of the row's catalog index). A list in the view's text instead costs
    ~25 ms of binding per 1,000 runs and column, at every statement."""
    values = [r.values[col.name] for r in runs]
    if len(set(map(repr, values))) == 1:
        return f"cast({literal(values[0])} as {sql_type(col.dtype)})"
    return f"l.{quote(col.name)}[{run} + 1]"


def _null(col: S.Column) -> str:
    return f"cast(null as {sql_type(col.dtype)})"


def columns(table: S.Table, n_teachers: int) -> list[S.Column]:
    """A view's columns: the key columns, the run labels, then the table's own (readers' order)."""
    cols = table.expanded(n_teachers)
    keys = [c for c in cols if c in S.KEY_COLUMNS]
    return keys + list(LABEL_COLUMNS) + [c for c in cols if c not in S.KEY_COLUMNS]


def empty_sql(cols: list[S.Column]) -> str:
    """A typed view without rows (no run has the table, or the filters left no run)."""
    return "select " + ", ".join(f"{_null(c)} as {quote(c.name)}" for c in cols) + " where false"


OWN, WHOLE, CUT = 0, 1, 2   # a run's own file; a shared run reading all of its trajectory, or its first episodes


def table_sql(table: S.Table, runs: list[CatalogRun], n_all: int, *, next_state: bool = True,
              where: str | None = None, needed: set[str] | None = None) -> str:
    """steps, episodes or map_changes over ``runs``: the columns of ``columns(table, n_all)``.

    Runs with the same number of teachers hold the same columns: one scan of their files per teacher
    count (DuckDB reads one file's schema to bind it), one after the other, then the shared runs'
    (steps) one scan of their trajectories per teacher count.
    ``next_state``: give it back with the window (else the stored, partial column: for statements
    that never read it); ``where``: a condition on the file's columns applied in the scan (below
    the window; only whole episodes may be cut, so only conditions on ``episode``); ``needed``: the
    columns a statement can read (None: all): run columns it cannot read are typed nulls (a lookup
    list per run column is most of a view's text over many runs; a stored one is not read)."""
    cols = columns(table, n_all)
    with_files = [r for r in runs if r.files.get(table.name)]
    if not with_files:
        return empty_sql(cols)
    per_teacher = any(c.per_teacher for c in table.columns)
    groups: dict[tuple[int, int], list[CatalogRun]] = {}   # (OWN, WHOLE or CUT, teachers) -> runs
    for r in with_files:
        kind = OWN if table is not S.STEPS or r.zone_at is None else (
            WHOLE if r.file_episodes is not None and r.file_episodes <= r.episodes else CUT)
        groups.setdefault((kind, r.n_teachers if per_teacher else 0), []).append(r)
    return " union all ".join(
        _scan_sql(table, group, n_k, cols, next_state, where, needed) if kind == OWN
        else _shared_scan_sql(group, n_k, cols, next_state, where, needed, cut=kind == CUT)
        for (kind, n_k), group in sorted(groups.items()))



def _scan_sql(table: S.Table, runs: list[CatalogRun], n_teachers: int, cols: list[S.Column], next_state: bool,
              where: str | None, needed: set[str] | None) -> str:
    """One scan of the runs' files, whose teachers are ``n_teachers``."""
    stored = {c.name for c in table.stored(n_teachers)}
    derivable = {c.name for c in table.expanded(n_teachers)}
    inner, outer = ["t.*"], []
    for c in cols:
        name = quote(c.name)
        if c.name in RUN_COLUMN_NAMES and needed is not None and c.name not in needed:
            outer.append(f"{_null(c)} as {name}")
        elif c.name in stored and c.give_back is not S.NEXT_STATE:
            outer.append(f"s.{name}")
        elif c.name in RUN_COLUMN_NAMES:
            outer.append(_per_file(c, runs, "s._run") + f" as {name}")
        elif c.give_back is S.NEXT_STATE:
            inner.append(("coalesce(t.next_state, lead(t.state) over ())" if next_state else "t.next_state")
                         + " as _next_state")
            outer.append(f"s._next_state as {name}")
        elif c.give_back is not None and c.name in derivable:
            outer.append(f"{c.give_back.sql.format(k=c.teacher)} as {name}")
        else:   # a teacher these runs do not have
            outer.append(f"{_null(c)} as {name}")
    lookups = any(e.startswith("l.") for e in outer)
    if lookups:
        inner.append(f"{_catalog_index(runs, 't')} as _run")
    scan = (f"select {', '.join(inner)} from read_parquet({file_list([r.files[table.name] for r in runs])}) t"
            + (f" where {where}" if where else ""))
    return f"select {', '.join(outer)} from ({scan}) s" + (f" cross join {RUN_LISTS} l" if lookups else "")


def _per_scan_file(values: list[int], sql_type_name: str) -> str:
    """An integer per file of a scan (``t.file_index``): a literal when every file agrees."""
    if len(set(values)) == 1:
        return str(int(values[0]))
    return f"(cast([{', '.join(str(int(v)) for v in values)}] as {sql_type_name}[]))[t.file_index::BIGINT + 1]"


def _shared_scan_sql(runs: list[CatalogRun], n_k: int, cols: list[S.Column], next_state: bool, where: str | None,
                     needed: set[str] | None, *, cut: bool) -> str:
    """Shared runs of ``n_k`` teachers: one scan of their trajectories' steps files (a file once per
    run that reads it) with the runs' run columns, their silent teachers' columns (``_silent_sql``)
    and the columns of ``cols``. ``cut``: each file is cut to its run's episodes (a condition on
    every row; without it, runs whose file holds only their episodes, nothing is read to count)."""
    own = {c.name for c in S.STEPS.stored(n_k)} - RUN_COLUMN_NAMES
    silent = [c for c in S.STEPS.stored(n_k) if c.teacher is not None]
    wanted = lambda c: needed is None or c.name in needed or any(  # noqa: E731 - read, or derived from it
        d.give_back is not None and d.teacher == c.teacher and d.name in needed for d in cols)
    inner, outer, zoned = ["t.*"], [], {}
    for c in silent:
        if not wanted(c):
            continue
        if T.silent_base(c) == T.IN_ZONE:   # looked up after the window (it copies the rows it holds)
            at = _per_scan_file([r.zone_at[c.teacher] for r in runs], "BIGINT")
            if not at.isdigit():
                inner.append(f"{at} as _zone_at_{c.teacher}")
                at = f"s._zone_at_{c.teacher}"
            zoned[c.name] = f"z.mask[{at} + s.state + 1]"
        else:
            inner.append(f"{_silent_sql(c)} as {quote(c.name)}")
    for c in cols:
        name = quote(c.name)
        if c.name in zoned:
            outer.append(f"{zoned[c.name]} as {name}")
        elif c.name in RUN_COLUMN_NAMES:
            outer.append((_null(c) if needed is not None and c.name not in needed else _per_file(c, runs, "s._run"))
                         + f" as {name}")
        elif c.give_back is S.NEXT_STATE:
            inner.append(("coalesce(t.next_state, lead(t.state) over ())" if next_state else "t.next_state")
                         + " as _next_state")
            outer.append(f"s._next_state as {name}")
        elif c.name in own and c.give_back is None and (c.teacher is None or wanted(c)):
            outer.append(f"s.{name}")
        elif c.give_back is not None and c.teacher is not None and c.teacher < n_k and wanted(c):
            outer.append(f"{c.give_back.sql.format(k=c.teacher)} as {name}")
        else:   # a teacher these runs do not have (or a silent column nothing reads)
            outer.append(f"{_null(c)} as {name}")
    lookups = any(e.startswith("l.") for e in outer)
    if lookups:
        inner.append(f"{_catalog_index(runs, 't')} as _run")
    conds = ([f"t.episode < {_per_scan_file([r.episodes for r in runs], 'INTEGER')}"] if cut else []) + (
        [f"({where})"] if where else [])
    scan = (f"select {', '.join(inner)} from read_parquet({file_list([r.files['steps'] for r in runs])}) t"
            + (f" where {' and '.join(conds)}" if conds else ""))
    return (f"select {', '.join(outer)} from ({scan}) s" + (f" cross join {RUN_LISTS} l" if lookups else "")
            + (f" cross join {ZONE_MASKS} z" if zoned else ""))


def _silent_sql(col: S.Column) -> str:
    """``trajectories.silent_value`` in SQL of a silent teacher's column other than in zone (that one
    is the row's state in its run's zone mask, ``ZONE_MASKS``): a constant."""
    return f"cast({literal(T.silent_stored(col))} as {sql_type(col.dtype)})"


def episode_teachers_sql(runs: list[CatalogRun], n_all: int, needed: set[str] | None = None,
                         source: str | None = None) -> str:
    """Episodes with one row per (episode, teacher) and the per-teacher columns without ``_t{k}``.
    ``source``: an episodes view over the same runs to read (else its SQL, once per teacher)."""
    per_teacher = [c for c in S.EPISODES.columns if c.per_teacher]
    lead = [c.name for c in RUN_COLUMNS] + ["episode"]
    parts = []
    for k in range(max(1, n_all)):
        cols = [quote(n) for n in lead] + [f"cast({k} as TINYINT) as teacher"]
        names = [quote(c.name.replace("_t{k}", "")) for c in per_teacher]
        if k < n_all:
            cols += [f"{quote(c.name.format(k=k))} as {n}" for c, n in zip(per_teacher, names)]
            where = f"where {quote(per_teacher[0].name.format(k=k))} is not null"
        else:  # no run has a teacher: typed, empty
            cols += [f"{_null(c)} as {n}" for c, n in zip(per_teacher, names)]
            where = "where false"
        episodes = quote(source) if source else f"({table_sql(S.EPISODES, runs, n_all, needed=needed)})"
        parts.append(f"select {', '.join(cols)} from {episodes} e {where}")
    return " union all ".join(parts)


def maps_columns() -> list[S.Column]:
    """The maps view's columns: the run columns, then the table's own with the cell's row and col."""
    own = {c.name: c for c in S.MAPS.columns}
    grid = [S.Column("row", pl.Int32, "row of the cell (null for a gym env's grid of size 0)"),
            S.Column("col", pl.Int32, "column of the cell")]
    return list(RUN_COLUMNS) + [own[n] for n in ("episode", "map", "teacher", "size", "cell")] + grid + [
        own["action"], own["value"]]


def maps_sql(runs: list[CatalogRun], *, taken: str | None = None, changes: str | None = None,
             needed: set[str] | None = None) -> str:
    """Every map per cell (and action) at every episode it was taken at (the episodes with a cell-0
    row), the value of the latest change row at or before it. ``taken``: a condition on the change
    rows that picks the episodes (and maps) shown; ``changes``: one on the change rows read (an
    episode upper bound, the same maps): both cut rows in the scan, so row groups are skipped.
    ``needed``: as for ``table_sql``."""
    with_files = [r for r in runs if r.files.get("maps")]
    if not with_files:
        return empty_sql(maps_columns())
    files = file_list([r.files["maps"] for r in with_files])
    keys = [(_null(c) if needed is not None and c.name not in needed else _per_file(c, with_files, "g._run"))
            + f" as {quote(c.name)}" for c in RUN_COLUMNS]
    lookups = any(k.startswith("l.") for k in keys)
    per_action = ", ".join(literal(m) for m in PER_ACTION_MAPS)
    taken_where = " and ".join(["cell = 0"] + ([f"({taken})"] if taken else []))
    # The grid of each run (its cells, and actions for h and policy) comes from the catalog.
    return f"""
        select {', '.join(keys)}, g.episode, g.map, g.teacher, cast(g.size as SMALLINT) as size, g.cell,
               case when g.size > 0 then g.cell // g.size end as "row",
               case when g.size > 0 then g.cell % g.size end as col,
               cast(nullif(g.a, {NO_ACTION}) as TINYINT) as action, c.value
        from (select t.file_index, t._run, t.map, t.teacher, t.episode, s.size, cast(s.cell as INTEGER) as cell,
                     unnest(case when t.map in ({per_action}) then range(s.n_actions) else [{NO_ACTION}] end) as a
              from (select distinct file_index::BIGINT as file_index, {_catalog_index(with_files, "r")} as _run,
                           map, teacher, episode
                    from read_parquet({files}) r where {taken_where}) t
              join (select index, size, n_actions, unnest(range(n_cells)) as cell
                    from {CATALOG} where {_catalog_runs(with_files)}) s on s.index = t._run) g
        asof join (select file_index::BIGINT as file_index, map, teacher, cell, coalesce(action, {NO_ACTION}) as a,
                          episode, value
                   from read_parquet({files}){f' where {changes}' if changes else ''}) c
          on c.file_index = g.file_index and c.map = g.map and c.teacher = g.teacher and c.cell = g.cell
         and c.a = g.a and c.episode <= g.episode{f" cross join {RUN_LISTS} l" if lookups else ""}"""


def _mazes(runs: list[CatalogRun]) -> tuple[str, str] | None:
    """(the distinct maze documents of ``runs`` as rows, the run -> document map from the catalog):
    runs of one condition share their document (same bytes, ``CatalogRun.maze_key``), read once."""
    with_maze = [r for r in runs if r.maze]
    if not with_maze:
        return None
    first: dict[str, str] = {}
    for r in with_maze:
        first.setdefault(r.maze_key, r.maze)
    docs = list(first)
    columns = ("{'size': 'INTEGER', 'shape': 'INTEGER[]', 'walls': 'VARCHAR[]', 'optimal_path': 'INTEGER[][]', "
               "'teachers': 'STRUCT(\"index\" INTEGER, name VARCHAR, zone_mask VARCHAR[])[]'}")
    paths = ", ".join(f"({i}, {literal(first[key])})" for i, key in enumerate(docs))
    # The maze is size x size; a gym env's document says its grid (rows, cols) in "shape".
    mazes = f"""
        select f.doc, coalesce(m.shape[1], m.size) as n_rows, coalesce(m.shape[2], m.size) as n_cols,
               m.walls, m.optimal_path, m.teachers
        from read_json({file_list([first[key] for key in docs])}, columns = {columns}, filename = true) m
        join (values {paths}) f(doc, path) on m.filename = f.path"""
    keys = ", ".join(f"({literal(key)}, {i})" for i, key in enumerate(docs))
    return mazes, (f"(select c.run_id, d.doc from {CATALOG} c join (values {keys}) d(maze_key, doc) on c.maze_key = d.maze_key"
                   f" where c.maze_file is not null and c.{_catalog_runs(with_maze)}) k")


def cells_sql(runs: list[CatalogRun]) -> str:
    """run_id, cell, row, col, wall, on_optimal_path: every cell of each run's maze.json."""
    mazes = _mazes(runs)
    if mazes is None:
        return ("select cast(null as VARCHAR) as run_id, 0::BIGINT as cell, 0::BIGINT as \"row\", 0::BIGINT as col, "
                "false as wall, false as on_optimal_path where false")
    docs, owners = mazes
    return f"""
        select k.run_id, g.cell, g."row", g.col, g.wall, g.on_optimal_path
        from {owners}
        join (select d.doc, d.cell, d.cell // d.n_cols as "row", d.cell % d.n_cols as col,
                     substr(d.walls[d.cell // d.n_cols + 1], d.cell % d.n_cols + 1, 1) = '#' as wall,
                     p.cell is not null as on_optimal_path
              from (select doc, n_cols, walls, unnest(range(n_rows * n_cols)) as cell from ({docs})) d
              left join (select distinct doc, p[1] * n_cols + p[2] as cell
                         from (select doc, n_cols, unnest(optimal_path) as p from ({docs}))) p
                on p.doc = d.doc and p.cell = d.cell) g on g.doc = k.doc"""


def zone_cells_sql(runs: list[CatalogRun]) -> str:
    """run_id, teacher, name, cell, row, col: the cells inside teacher k's zones (maze.json)."""
    mazes = _mazes(runs)
    if mazes is None:
        return ("select cast(null as VARCHAR) as run_id, 0 as teacher, cast(null as VARCHAR) as name, 0::BIGINT as cell, "
                "0::BIGINT as \"row\", 0::BIGINT as col where false")
    docs, owners = mazes
    return f"""
        select k.run_id, z.teacher, z.name, z.cell, z."row", z.col
        from {owners}
        join (select doc, teacher, name, "row" * n_cols + col as cell, "row", col
              from (select doc, n_cols, teacher, name, "row", unnest(range(n_cols)) as col, mask
                    from (select doc, n_cols, t."index" as teacher, t.name as name,
                                 unnest(range(len(t.zone_mask))) as "row", unnest(t.zone_mask) as mask
                          from (select doc, n_cols, unnest(teachers) as t from ({docs}))))
              where substr(mask, col + 1, 1) = 'z') z on z.doc = k.doc"""
