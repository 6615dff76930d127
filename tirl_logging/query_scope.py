"""What one SQL statement asks of the store's views, read from DuckDB's own parse tree
(``json_serialize_sql``), so ``query`` can build the views of that statement over only the runs it
can touch, before DuckDB opens a file.

For every reference to a store view (``steps``, ``maps``...) the scope collects the conditions of
its SELECT's WHERE clause (top-level ANDs) that name only the view's run columns (key columns and
labels); conditions on a ``runs`` table joined to it on ``run_id`` (USING, ON or WHERE equality)
narrow it too. The runs a reference can touch are those that satisfy them, in DuckDB's own rules
(evaluated on the ``_catalog`` and ``runs`` tables). Pruning a reference's rows by a condition its
WHERE applies anyway changes no result as long as the reference is not on the null-padded side of an
outer join (a pruned row would come back as nulls): those keep their own conditions out, and a
null-padded entry narrows nothing it is joined to. For a view referenced once, conditions on its
``episode`` (and the map keys of ``maps``) are handed to the view, to be applied in its scans (below
the ``next_state`` window, inside the ASOF join), and its run conditions become ``true`` (every row
of its view satisfies them). The statement also says which columns it can read at all.

Anything the scope does not understand leaves the statement on the views over every run: a scope
only ever narrows what DuckDB reads, never what a statement means. The statement is rewritten to
name the statement's own views (``_tirl_<n>_<view>``, aliased to the name it used), so a relation
fetched later still reads the views it was built on.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field

from .query_views import CATALOG, RUN_COLUMNS

SCOPED_VIEWS = ("steps", "episodes", "maps", "map_changes", "episode_teachers", "cells", "zone_cells")
RUNS = "runs"   # the table of every run folder (query.connect)
# Per view: the run columns its rows carry (conditions on them prune runs).
VIEW_RUN_COLUMNS = {view: {c.name for c in RUN_COLUMNS} for view in SCOPED_VIEWS} | {
    "cells": {"run_id"}, "zone_cells": {"run_id"}}
# Per view: columns whose conditions may be applied inside the view's scans (whole episodes only for
# steps: the next_state window must see every row of an episode it keeps).
INNER_NAMES = {"steps": {"episode"}, "maps": {"episode", "map", "teacher", "cell", "action"}}
EPISODE_BOUND = {"COMPARE_EQUAL", "COMPARE_LESSTHAN", "COMPARE_LESSTHANOREQUALTO"}
_MIRROR = {"COMPARE_GREATERTHAN": "COMPARE_LESSTHAN", "COMPARE_GREATERTHANOREQUALTO": "COMPARE_LESSTHANOREQUALTO",
           "COMPARE_EQUAL": "COMPARE_EQUAL"}
_VIEW_IDS = itertools.count(1)
VIEW_PREFIX = "_tirl_"   # the name of a statement's own views: _tirl_<n>_<view>


ALL = frozenset({"*"})   # ViewUse.run_ids: every run


@dataclass
class ViewUse:
    """What a statement asks of one store view."""

    refs: int = 0
    run_ids: frozenset | None = None                # the runs its references may read (ALL: every run)
    inner: list = field(default_factory=list)       # the one reference's (columns, SQL) on INNER_NAMES
    episode_bound: int | None = None                # the one reference's upper bound on episode


@dataclass
class Scope:
    sql: str                                  # the statement, naming its own views
    views: dict[str, str]                     # store view -> this statement's view name
    uses: dict[str, ViewUse]
    next_state: bool                          # steps must give next_state back (window)
    simple: tuple[str, int | None, int] | None = None   # (view, LIMIT or None, OFFSET): a plain scan of one view
    columns: set[str] | None = None           # every column name the statement can read (None: any)


def parse(con, sql: str) -> dict | None:
    """DuckDB's parse tree of one SELECT statement (None for anything else)."""
    import duckdb
    try:
        tree = json.loads(con.execute("select json_serialize_sql(?)", [sql]).fetchall()[0][0])
    except (duckdb.Error, TypeError, ValueError):
        return None
    if tree.get("error") or len(tree.get("statements") or []) != 1:
        return None
    return tree


def _nodes(obj):
    """Every dict inside a parse tree."""
    if isinstance(obj, dict):
        yield obj
        for value in obj.values():
            yield from _nodes(value)
    elif isinstance(obj, list):
        for value in obj:
            yield from _nodes(value)


def _cte_names(tree: dict) -> set[str]:
    return {entry["key"].lower() for node in _nodes(tree) if isinstance(node.get("cte_map"), dict)
            for entry in node["cte_map"].get("map", [])}


def _store_ref(ref: dict, shadowed: set[str]) -> str | None:
    """The store view a FROM entry names, if it is one (unqualified or main, not a CTE's name)."""
    if ref.get("type") != "BASE_TABLE" or ref.get("catalog_name") or ref.get("schema_name", "") not in ("", "main"):
        return None
    name = ref.get("table_name", "").lower()
    return name if name in SCOPED_VIEWS and name not in shadowed else None


def _from_entries(ref: dict | None, padded: bool = False):
    """(entry, null-padded) for every relation of a FROM clause (joins walked, subqueries not)."""
    if not ref:
        return
    if ref.get("type") != "JOIN":
        yield ref, padded
        return
    kind, how = ref.get("join_type"), ref.get("ref_type")
    left_padded = padded or kind in ("RIGHT", "OUTER") or how == "POSITIONAL"
    right_padded = padded or kind in ("LEFT", "OUTER", "SEMI", "ANTI", "MARK", "SINGLE") or how == "POSITIONAL"
    yield from _from_entries(ref.get("left"), left_padded)
    yield from _from_entries(ref.get("right"), right_padded)


def _entry_name(ref: dict) -> str:
    return (ref.get("alias") or ref.get("table_name") or "").lower()


def _conjuncts(expr: dict | None) -> list[dict]:
    if not expr:
        return []
    if expr.get("type") == "CONJUNCTION_AND":
        return [c for child in expr.get("children", []) for c in _conjuncts(child)]
    return [expr]


_REFUSED = {"SUBQUERY", "WINDOW", "PARAMETER", "STAR", "LAMBDA", "POSITIONAL_REFERENCE"}


def _plain(expr: dict, volatile) -> bool:
    """No subquery, window, parameter or volatile function inside: a condition on one row."""
    for node in _nodes(expr):
        if node.get("class") in _REFUSED or node.get("type") in _REFUSED:
            return False
        if node.get("class") == "FUNCTION" and node.get("function_name", "").lower() in volatile:
            return False
    return True


def _columns(expr: dict) -> list[list[str]]:
    return [[n.lower() for n in node["column_names"]] for node in _nodes(expr) if node.get("class") == "COLUMN_REF"]


def _unqualified(expr: dict) -> dict:
    """A copy of ``expr`` with every column named without its table (to run on the catalog)."""
    copy = json.loads(json.dumps(expr))
    for node in _nodes(copy):
        if node.get("class") == "COLUMN_REF":
            node["column_names"] = node["column_names"][-1:]
    return copy


def _integer(expr: dict) -> int | None:
    lit = expr.get("literal") if expr.get("class") == "CONSTANT" else None
    if isinstance(lit, dict) and lit.get("kind") == "INTEGER":
        try:
            return int(lit["text"])
        except (TypeError, ValueError):
            return None
    return None


def _episode_bound(expr: dict) -> int | None:
    """An upper bound on ``episode`` that ``expr`` implies (=, <, <=, BETWEEN, IN of integers)."""
    kind = expr.get("type")
    if expr.get("class") == "COMPARISON":
        left, right = expr.get("left", {}), expr.get("right", {})
        if left.get("class") == "COLUMN_REF" and kind in EPISODE_BOUND:
            value, strict = _integer(right), kind == "COMPARE_LESSTHAN"
        elif right.get("class") == "COLUMN_REF" and _MIRROR.get(kind) in EPISODE_BOUND:
            value, strict = _integer(left), _MIRROR[kind] == "COMPARE_LESSTHAN"
        else:
            return None
        return None if value is None else value - strict
    if kind == "COMPARE_BETWEEN":
        return _integer(expr.get("upper", {}))
    if kind == "COMPARE_IN":
        values = [_integer(c) for c in expr.get("children", [])[1:]]
        return max(values) if values and None not in values else None
    return None


class _Text:
    """Expressions back to SQL text with DuckDB's own printer (json_deserialize_sql)."""

    def __init__(self, con) -> None:
        self.con = con
        self.template = parse(con, "select 1")

    def __call__(self, expr: dict) -> str:
        tree = json.loads(json.dumps(self.template))
        tree["statements"][0]["node"]["select_list"] = [{**expr, "alias": ""}]
        text = self.con.execute("select json_deserialize_sql(?)", [json.dumps(tree)]).fetchall()[0][0]
        return text.removeprefix("SELECT ").strip()


_FUNCTIONS: dict[str, set[str]] = {}   # DuckDB's own function lists, asked once per process
_KINDS = {"aggregate": "function_type = 'aggregate'", "volatile": "stability = 'VOLATILE'"}


class _Named:
    """DuckDB's functions of one kind, asked the first time a name is looked up (listing them costs
    ~40 ms, and most statements a scope reads call no function where it looks)."""

    def __init__(self, con, kind: str) -> None:
        self.con, self.kind = con, kind

    def __contains__(self, name: str) -> bool:
        return name in _functions(self.con, self.kind)


def _functions(con, kind: str) -> set[str]:
    if kind not in _FUNCTIONS:
        rows = con.execute(f"select distinct lower(function_name) from duckdb_functions() where {_KINDS[kind]}").fetchall()
        _FUNCTIONS[kind] = {r[0] for r in rows}
    return _FUNCTIONS[kind]


def _simple(node: dict, shadowed: set[str], aggregates) -> tuple[str, int | None, int] | None:
    """(view, LIMIT, OFFSET) when the statement is a plain scan of one store view: SELECT expressions
    FROM view [WHERE ...] [LIMIT n [OFFSET m]], no aggregate, window, subquery, order or DISTINCT. Any
    n rows of such a scan are a right answer, so it may be answered a slice of runs at a time."""
    if node.get("type") != "SELECT_NODE" or (node.get("cte_map") or {}).get("map"):
        return None
    if node.get("group_expressions") or node.get("having") or node.get("qualify") or node.get("sample"):
        return None
    if node.get("aggregate_handling") != "STANDARD_HANDLING":
        return None
    view = _store_ref(node.get("from_table") or {}, shadowed)
    if view is None or (node["from_table"].get("sample")):
        return None
    limit, offset = None, 0
    for mod in node.get("modifiers", []):
        if mod.get("type") != "LIMIT_MODIFIER":
            return None
        limit = _integer(mod["limit"]) if mod.get("limit") else None
        offset = _integer(mod["offset"]) if mod.get("offset") else 0
        if (mod.get("limit") and limit is None) or offset is None or (limit is not None and limit < 0) or offset < 0:
            return None
    for part in (node.get("select_list"), node.get("where_clause")):
        for sub in _nodes(part):
            if sub.get("class") in ("SUBQUERY", "WINDOW") or (
                    sub.get("class") == "FUNCTION" and sub.get("function_name", "").lower() in aggregates):
                return None
    return view, limit, offset


def _needs_next_state(tree: dict, count_only: bool) -> bool:
    """Does the statement read steps' next_state: by name, through a * (unless only its row count is
    wanted and no DISTINCT, set operation or GROUP BY ALL could see it) or a NATURAL join."""
    nodes = list(_nodes(tree))
    if any(n.get("class") == "COLUMN_REF" and n["column_names"][-1].lower() == "next_state" for n in nodes):
        return True
    if any(n.get("ref_type") == "NATURAL" or "next_state" in [c.lower() for c in n.get("using_columns") or []]
           for n in nodes if n.get("type") == "JOIN"):
        return True
    if not any(n.get("class") == "STAR" for n in nodes):
        return False
    if not count_only:
        return True
    return any(n.get("type") == "DISTINCT_MODIFIER" or n.get("aggregate_handling") == "FORCE_AGGREGATES"
               or (n.get("type") == "SET_OPERATION_NODE" and not n.get("setop_all")) for n in nodes)


def _runs_ref(ref: dict, shadowed: set[str]) -> bool:
    """A FROM entry naming the ``runs`` table (its conditions restrict the runs joined to it)."""
    return (ref.get("type") == "BASE_TABLE" and not ref.get("catalog_name") and ref.get("schema_name", "") in ("", "main")
            and ref.get("table_name", "").lower() == RUNS and RUNS not in shadowed)


def _same_run(cond: dict) -> tuple[str, str] | None:
    """The two tables of ``a.run_id = b.run_id``."""
    if cond.get("type") != "COMPARE_EQUAL":
        return None
    sides = [cond.get("left", {}), cond.get("right", {})]
    if all(s.get("class") == "COLUMN_REF" and len(s["column_names"]) >= 2 and s["column_names"][-1].lower() == "run_id"
           for s in sides):
        return sides[0]["column_names"][-2].lower(), sides[1]["column_names"][-2].lower()
    return None


def _links(ref: dict | None, where: dict | None, names: dict[str, dict]) -> list[tuple[int, int]]:
    """Pairs of FROM entries (ids) whose rows join on equal run ids: USING (run_id), or
    ``a.run_id = b.run_id`` in an ON or the WHERE clause."""
    pairs = []
    def by_name(cond):
        both = _same_run(cond)
        if both and both[0] in names and both[1] in names:
            pairs.append((id(names[both[0]]), id(names[both[1]])))
    def walk(node):
        if not node or node.get("type") != "JOIN":
            return
        walk(node.get("left"))
        walk(node.get("right"))
        if "run_id" in [c.lower() for c in node.get("using_columns") or []]:
            pairs.extend((id(a), id(b)) for a, _ in _from_entries(node.get("left"))
                         for b, _ in _from_entries(node.get("right")))
        for cond in _conjuncts(node.get("condition")):
            by_name(cond)
    walk(ref)
    for cond in _conjuncts(where):
        by_name(cond)
    return pairs


def _run_set(con, table: str, conds: list[str]) -> frozenset | None:
    """The run ids of ``table`` (the catalog or runs) that satisfy every condition; None: all of them
    (no condition, or DuckDB refuses one: the statement's own run reports that)."""
    import duckdb
    if not conds:
        return None
    try:
        rows = con.execute(f"select run_id from {table} where " + " and ".join(f"({c})" for c in conds)).fetchall()
    except duckdb.Error:
        return None
    return frozenset(r[0] for r in rows)


def _referenced(tree: dict) -> set[str] | None:
    """The column names a statement can read: every name it writes (any table), or None when a *,
    COLUMNS(...), a positional reference (``#1``), a NATURAL join, a PIVOT or a table used as a value
    (``select s from steps s``) can read columns it does not name."""
    nodes = list(_nodes(tree))
    if any(n.get("class") in ("STAR", "POSITIONAL_REFERENCE") or n.get("type") in ("PIVOT", "UNPIVOT")
           or n.get("ref_type") == "NATURAL" for n in nodes):
        return None
    tables = {(n.get("alias") or n.get("table_name") or "").lower() for n in nodes if "table_name" in n or
              n.get("type") in ("SUBQUERY", "TABLE_FUNCTION")}
    names = set()
    for n in nodes:
        if n.get("class") == "COLUMN_REF":
            parts = [p.lower() for p in n["column_names"]]
            if len(parts) == 1 and parts[0] in tables:
                return None
            names.add(parts[-1])
        names.update(c.lower() for c in n.get("using_columns") or [])
    return names


def scope(con, sql: str, *, count_only: bool = False) -> Scope | None:
    """The scope of one statement, or None when it is no SELECT or names no store view."""
    tree = parse(con, sql)
    if tree is None:
        return None
    shadowed = _cte_names(tree)
    refs = [n for n in _nodes(tree) if _store_ref(n, shadowed)]
    if not refs:
        return None
    volatile, text = _Named(con, "volatile"), _Text(con)
    uses: dict[str, ViewUse] = {}
    for ref in refs:
        uses.setdefault(_store_ref(ref, shadowed), ViewUse()).refs += 1
    sets: dict[int, frozenset | None] = {}      # per store reference: the run ids it may read (None: all)
    settled: list[dict] = []                    # run conditions its view's runs all satisfy
    for node in _nodes(tree):
        if node.get("type") != "SELECT_NODE":
            continue
        entries = list(_from_entries(node.get("from_table")))
        names = {_entry_name(e): e for e, _ in entries}
        alone = len(entries) == 1
        own: dict[int, frozenset | None] = {}
        padded_ids = {id(e) for e, padded in entries if padded}
        for entry, padded in entries:
            view = _store_ref(entry, shadowed)
            if view is None and not _runs_ref(entry, shadowed):
                continue
            mine, allowed = _entry_name(entry), VIEW_RUN_COLUMNS.get(view) if view else None
            run_conds, inner, bound, mine_conds = [], [], None, []
            for cond in _conjuncts(node.get("where_clause")):
                cols = _columns(cond)
                if padded or not cols or not _plain(cond, volatile):
                    continue
                if not all((len(c) == 1 and alone) or (len(c) >= 2 and c[-2] == mine) for c in cols):
                    continue
                bare = {c[-1] for c in cols}
                if allowed is None or bare <= allowed:
                    run_conds.append(text(_unqualified(cond)))
                    mine_conds.append(cond)
                elif bare <= INNER_NAMES.get(view, set()):
                    inner.append((frozenset(bare), text(_unqualified(cond))))
                    if bare == {"episode"}:
                        found = _episode_bound(cond)
                        bound = found if bound is None or (found is not None and found < bound) else bound
            own[id(entry)] = _run_set(con, CATALOG if view else RUNS, run_conds)
            if view and uses[view].refs == 1:
                uses[view].inner, uses[view].episode_bound = inner, bound
                if own[id(entry)] is not None:   # true on every row of the view it reads: not asked again
                    settled.extend(mine_conds)
        # Rows that must match a row of another entry on run_id can only be of that entry's runs
        # (not when the other is null-padded: then a row may match nothing and still be a result).
        links = [(a, b) for a, b in _links(node.get("from_table"), node.get("where_clause"), names)
                 if a in own and b in own]
        changed = True
        while changed:
            changed = False
            for a, b in links + [(b, a) for a, b in links]:
                if b in padded_ids or own[b] is None:
                    continue
                narrowed = own[b] if own[a] is None else own[a] & own[b]
                if narrowed != own[a]:
                    own[a], changed = narrowed, True
        for entry, _ in entries:
            if _store_ref(entry, shadowed):
                sets[id(entry)] = own.get(id(entry))
    for ref in refs:
        use, found = uses[_store_ref(ref, shadowed)], sets.get(id(ref))
        if found is None or use.run_ids is ALL:
            use.run_ids = ALL
        else:
            use.run_ids = found if use.run_ids is None else use.run_ids | found
    node = tree["statements"][0]["node"]
    simple = _simple(node, shadowed, _Named(con, "aggregate")) if len(refs) == 1 else None
    n = next(_VIEW_IDS)
    views = {view: f"{VIEW_PREFIX}{n}_{view}" for view in uses}
    for ref in refs:
        view = _store_ref(ref, shadowed)
        ref["alias"] = ref.get("alias") or ref["table_name"]
        ref["table_name"], ref["schema_name"] = views[view], ""
        ref["qualified_name"] = {"path": [views[view]]}
    next_state = "steps" in uses and _needs_next_state(tree, count_only)
    # A settled condition would be asked per row of a view whose every run satisfies it (three per-file
    # lookups per step row of the whole store cost more than the scan): true instead. The columns it
    # named are then read by nothing (typed nulls in the view).
    true = parse(con, "select true")["statements"][0]["node"]["select_list"][0]
    for cond in settled:
        cond.clear()
        cond.update(json.loads(json.dumps(true)))
    columns = _referenced(tree)
    rewritten = con.execute("select json_deserialize_sql(?)", [json.dumps(tree)]).fetchall()[0][0]
    return Scope(rewritten, views, uses, next_state, simple, columns)


def without_limit(con, sql: str) -> str:
    """``sql`` (one SELECT) without its LIMIT and OFFSET."""
    tree = parse(con, sql)
    node = tree["statements"][0]["node"]
    node["modifiers"] = [m for m in node.get("modifiers", []) if m.get("type") != "LIMIT_MODIFIER"]
    return con.execute("select json_deserialize_sql(?)", [json.dumps(tree)]).fetchall()[0][0]
