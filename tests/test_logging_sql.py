"""The store as a Parquet dataset for everyone's tools: DuckDB, pandas, polars and pyarrow.dataset
read every table of a real store (runs of every preset); `tirl query` answers docs/queries.sql, and
the SQL and polars answers (docs/queries.py) agree; per-cell map questions; old stores."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import polars as pl
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

import tirl_logging
from tirl.cli import main
from tirl_logging import query as Q
from tirl_logging import schema as S
from tirl_logging.labels import LABEL_COLUMNS

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("tirl_queries", ROOT / "docs" / "queries.py")
queries = importlib.util.module_from_spec(spec)
spec.loader.exec_module(queries)
SQL = ROOT / "docs" / "queries.sql"

DUCKDB_TYPES = {pl.String: "VARCHAR", pl.Int8: "TINYINT", pl.Int16: "SMALLINT", pl.Int32: "INTEGER",
                pl.Int64: "BIGINT", pl.UInt8: "UTINYINT", pl.Float32: "FLOAT", pl.Float64: "DOUBLE",
                pl.Boolean: "BOOLEAN"}
PANDAS_KINDS = {pl.String: "O", pl.Int8: "i", pl.Int16: "i", pl.Int32: "i", pl.Int64: "i", pl.UInt8: "u",
                pl.Float32: "f", pl.Float64: "f", pl.Boolean: "b"}


def _files(small_store, table: str) -> list[Path]:
    return sorted((small_store.root / small_store.complete[rid].experiment / rid / f"{table}.parquet")
                  for rid in small_store.complete)


def _file_columns(small_store, table: str) -> dict[str, pl.DataType]:
    """Every stored column of the table over the store (max teachers), with its on-disk dtype."""
    n_k = max(cfg.teachers.__len__() for cfg in small_store.complete.values())
    return {c.name: (pl.Float16 if c.half else c.dtype) for c in S.TABLES[table].stored(n_k)}


def _rows(small_store, table: str) -> int:
    return sum(pq.read_metadata(f).num_rows for f in _files(small_store, table))


@pytest.mark.parametrize("table", ["steps", "episodes", "maps"])
def test_duckdb_reads_every_table_across_runs_with_the_right_types(small_store, table):
    glob = f"{small_store.root}/*/*/{table}.parquet"
    con = duckdb.connect()
    rel = con.sql(f"select * from read_parquet('{glob}', union_by_name = true)")
    types = dict(zip(rel.columns, map(str, rel.types)))
    for name, dtype in _file_columns(small_store, table).items():
        want = "FLOAT" if dtype == pl.Float16 else DUCKDB_TYPES[dtype]
        assert types[name] == want, (name, types[name], want)
    assert con.execute(f"select count(*) from read_parquet('{glob}', union_by_name = true)").fetchall()[0][0] \
        == _rows(small_store, table)
    if table == "steps":  # the query, which failed on float16 written with BYTE_STREAM_SPLIT
        n, mean = con.execute(f"select count(*), avg(trust_t0) from read_parquet('{glob}', union_by_name = true)").fetchall()[0]
        assert n == _rows(small_store, table) and 0 < mean <= 1


@pytest.mark.parametrize("table", ["steps", "episodes", "maps"])
def test_pandas_polars_and_pyarrow_dataset_read_every_table(small_store, table):
    files = _files(small_store, table)
    columns = _file_columns(small_store, table)
    frames = [pd.read_parquet(f, engine="pyarrow") for f in files]
    for frame in frames:
        for name in frame.columns:
            kind = "f" if columns[name] == pl.Float16 else PANDAS_KINDS[columns[name]]
            assert frame[name].dtype.kind == kind or (kind in "iu" and frame[name].dtype.kind == "f"), name
    assert sum(len(f) for f in frames) == _rows(small_store, table)
    if table == "maps":
        assert all(f["value"].dtype == np.float16 for f in frames)
    for f in files:
        schema = pl.read_parquet_schema(f)
        assert all(schema[name] == columns[name] for name in schema), f
    lazy = pl.concat([pl.scan_parquet(f) for f in files], how="diagonal")
    assert lazy.select(pl.len()).collect().item() == _rows(small_store, table)
    dataset = ds.dataset([str(f) for f in files], format="parquet",
                         schema=pa.unify_schemas([pq.read_schema(f) for f in files]))
    assert dataset.count_rows() == _rows(small_store, table)
    whole = dataset.to_table()
    for name, dtype in columns.items():
        typ = whole.schema.field(name).type
        assert (pa.types.is_float16(typ) if dtype == pl.Float16 else pl.from_arrow(pa.nulls(0, typ)).dtype == dtype), name


def test_store_readers_give_back_every_column_with_its_dtype(small_store):
    store = tirl_logging.open_store(small_store.root)
    for table in ("steps", "episodes", "maps"):
        frame = getattr(store, table)().collect()
        n_k = max(len(cfg.teachers) for cfg in small_store.complete.values())
        assert dict(frame.schema) == dict(S.polars_schema(S.TABLES[table], n_k)), table
        keys = frame.select([c.name for c in S.KEY_COLUMNS]).unique()
        assert keys.height == len(small_store.complete)  # given back from the manifests, one row per run
        for row in keys.iter_rows(named=True):
            assert row == S.key_values(small_store.complete[row["run_id"]], row["run_id"])


def test_the_views_give_the_readers_answers(small_store):
    store = tirl_logging.open_store(small_store.root)
    con = Q.connect(store)
    assert set(con.sql("select run_id from runs").pl()["run_id"]) >= set(small_store.complete)
    for view, frame in (("steps", store.steps()), ("episodes", store.episodes())):
        got = con.sql(f"select * from {view}").pl().sort(["run_id"] + (["global_step"] if view == "steps" else ["episode"]))
        want = frame.collect()
        got = got.drop([c.name for c in LABEL_COLUMNS])  # the views' run labels (tested on their own)
        assert got.columns == want.columns
        for name in want.columns:
            a, b = got[name], want[name]
            assert a.cast(b.dtype).equals(b), (view, name)
    trust = con.sql("select * from maps where map = 'trust'").pl()
    for rid in small_store.by_preset["exp3"]:
        episodes, frames = store.trust_maps(rid, 0)
        mine = trust.filter(pl.col("run_id") == rid).sort("episode", "cell")
        assert mine["episode"].unique().sort().to_list() == episodes.tolist()
        assert np.array_equal(mine["value"].to_numpy().reshape(frames.shape), frames)
        assert mine["row"].to_list() == (mine["cell"] // mine["size"]).to_list()


def test_the_per_cell_trust_query_in_sql_and_polars(small_store):
    """Trust of a cell at an episode, asked without project code: SQL on the views, polars on the raw
    file; both equal the engine's value (float16) and the store's map reader."""
    store = tirl_logging.open_store(small_store.root)
    con = Q.connect(store)
    for rid in small_store.by_preset["exp4"]:
        mem = small_store.memory[rid]
        n = mem.meta.env.maze.size
        for episode, cell, k in ((0, 0, 0), (len(mem.episodes) // 2, n * n // 2 + 3, 1), (len(mem.episodes) - 1, n + 5, 0)):
            want = np.float16(mem.episodes[episode].trust[k][cell])
            sql = con.sql(f"select value from maps where run_id = '{rid}' and map = 'trust' and teacher = {k} "
                          f"and episode = {episode} and cell = {cell}").fetchall()
            assert sql == [(float(want),)]
            latest = con.execute(f"select arg_max(value, episode) from map_changes where run_id = '{rid}' "
                                 f"and map = 'trust' and teacher = {k} and cell = {cell} and episode <= {episode}").fetchall()[0][0]
            assert latest == float(want)
            raw = (pl.scan_parquet(store.run_dir(rid) / "maps.parquet")
                   .filter((pl.col("map") == "trust") & (pl.col("teacher") == k) & (pl.col("cell") == cell)
                           & (pl.col("episode") <= episode))
                   .sort("episode").select(pl.col("value").last()).collect().item())
            assert raw == want
            assert store.trust_map(rid, episode, k).reshape(-1)[cell] == np.float32(want)
        # H keeps its per-action structure: one row per action
        h = con.sql(f"select action, value from maps where run_id = '{rid}' and map = 'h' and teacher = 0 "
                    f"and episode = 1 and cell = {n + 1} order by action").fetchall()
        assert [a for a, _ in h] == [0, 1, 2, 3]
        assert [v for _, v in h] == store.h_table(rid, 1, 0)[1, 1].tolist()


def _same(a: pl.DataFrame, b: pl.DataFrame, name: str) -> None:
    assert a.columns == b.columns, name
    assert a.height == b.height, name
    for col in a.columns:
        x, y = a[col], b[col]
        if x.dtype.is_numeric() or y.dtype.is_numeric():
            xs = x.cast(pl.Float64).fill_nan(None).to_numpy().astype(float)
            ys = y.cast(pl.Float64).fill_nan(None).to_numpy().astype(float)
            assert np.array_equal(np.isnan(xs), np.isnan(ys)), (name, col)
            assert np.allclose(xs[~np.isnan(xs)], ys[~np.isnan(ys)], rtol=1e-6, atol=1e-7), (name, col)
        else:
            assert x.cast(pl.String).to_list() == y.cast(pl.String).to_list(), (name, col)


def test_the_sql_questions_agree_with_the_polars_questions(small_store):
    store = tirl_logging.open_store(small_store.root)
    con = Q.connect(store)
    answers = dict(Q.run_sql(con, SQL.read_text()))
    names = [title.split(":")[0] for title in answers]
    assert names == [q.__name__ for q in queries.QUESTIONS]  # the same eight questions, in the same order
    for question, (title, frame) in zip(queries.QUESTIONS, answers.items()):
        want = question(store)
        assert want.height > 0 and frame.height > 0, question.__name__
        _same(frame, want, question.__name__)


def test_tirl_query_answers_the_sql_file_and_writes_every_format(small_store, tmp_path):
    tirl = Path(sys.executable).with_name("tirl")
    out = subprocess.run([str(tirl), "query", str(SQL), "--out", str(small_store.root)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    for q in queries.QUESTIONS:
        assert f"## {q.__name__}" in out.stdout
    sql = "select experiment, count(*) as runs from runs where status = 'complete' group by 1 order by 1"
    csv = subprocess.run([str(tirl), "query", sql, "--out", str(small_store.root), "--format", "csv"],
                         capture_output=True, text=True, timeout=120)
    assert csv.returncode == 0 and csv.stdout.splitlines()[0] == "experiment,runs"
    counts = {line.split(",")[0]: int(line.split(",")[1]) for line in csv.stdout.splitlines()[1:]}
    assert counts == {p: len(ids) for p, ids in small_store.by_preset.items()}
    js = subprocess.run([str(tirl), "query", sql, "--out", str(small_store.root), "--format", "json"],
                        capture_output=True, text=True, timeout=120)
    assert {r["experiment"]: r["runs"] for r in json.loads(js.stdout)} == counts
    target = tmp_path / "result.parquet"
    assert main(["query", sql, "--out", str(small_store.root), "--format", "parquet", "--to", str(target)]) == 0
    assert dict(pl.read_parquet(target).iter_rows()) == counts
    assert not list(tmp_path.glob(".*tmp*"))  # written, then renamed


def test_tirl_query_shows_the_rows_asked_for_and_says_when_there_are_more(small_store, capsys):
    sql = "select run_id, episode, step from steps order by run_id, global_step"
    assert main(["query", sql, "--out", str(small_store.root), "--rows", "5"]) == 0
    out = capsys.readouterr().out
    shown = [line for line in out.splitlines() if line.startswith("│ exp")]
    assert [line.split("┆")[2].strip(" │") for line in shown] == ["0", "1", "2", "3", "4"]   # the first five
    assert "(the first 5 rows; the result has more" in out
    assert main(["query", "select count(*) as n from runs", "--out", str(small_store.root), "--rows", "5"]) == 0
    assert "the result has more" not in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["query", "select * from nowhere"], "SQL: Catalog Error"),
    (["query", "select 1", "--format", "parquet"], "--format parquet writes a file"),
    (["query", "select 1; select 2", "--to", "x.csv"], "--to FILE takes one result"),
    (["query", "missing.sql"], "cannot read missing.sql"),
])
def test_tirl_query_errors_are_one_line(small_store, capsys, argv, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv + ["--out", str(small_store.root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tirl: error:") and message in err[0], err


def test_split_statements_honours_quotes_and_comments():
    text = "-- header\n\n-- q1: first; not a split\nselect ';' as a; -- trailing\n/* ; */ select 2;\n-- only a comment\n"
    assert Q.split_statements(text) == [("q1: first; not a split", "select ';' as a"),
                                        ("trailing", "/* ; */ select 2")]


# ----------------------------------------------------------------------------- old stores

def _write_version_1_run(folder: Path, like: Path) -> None:
    """A run folder as schema version 1 wrote it: float16 BYTE_STREAM_SPLIT steps, float32 map blobs."""
    folder.mkdir(parents=True)
    manifest = json.loads((like / "run.json").read_text())
    manifest.update(schema_version=1, run_id=folder.name)
    manifest["key"]["run_id"] = folder.name
    (folder / "run.json").write_text(json.dumps(manifest))
    shutil.copy(like / "maze.json", folder / "maze.json")
    steps = pa.table({"run_id": [folder.name] * 4, "td_agent": pa.array(np.ones(4, np.float16))})
    pq.write_table(steps, folder / "steps.parquet", use_dictionary=False,
                   column_encoding={"run_id": "PLAIN", "td_agent": "BYTE_STREAM_SPLIT"})
    pq.write_table(pa.table({"run_id": [folder.name], "values": [np.ones(4, np.float32).tobytes()]}),
                   folder / "maps.parquet")
    shutil.copy(like / "episodes.parquet", folder / "episodes.parquet")


def test_a_version_1_run_is_listed_incompatible_with_a_hint_and_never_read(small_store, tmp_path, capsys):
    root = tmp_path / "runs"
    rid = small_store.by_preset["exp3"][0]
    shutil.copytree(small_store.root / "exp3" / rid, root / "exp3" / rid)
    old_id = "exp3-sp0.6-s9-0000000000"
    _write_version_1_run(root / "exp3" / old_id, root / "exp3" / rid)
    with pytest.raises(duckdb.Error, match="BYTE_STREAM_SPLIT"):  # what a raw glob would meet
        duckdb.sql(f"select avg(td_agent) from '{root}/exp3/{old_id}/steps.parquet'").fetchall()
    store = tirl_logging.open_store(root)
    runs = store.runs()
    old = runs.filter(pl.col("run_id") == old_id).row(0, named=True)
    assert old["status"] == "incompatible", old["error"]
    assert "schema version 1" in old["error"] and "re-run" in old["error"]
    with pytest.raises(tirl_logging.StoreError, match="schema version 1.*BYTE_STREAM_SPLIT.*re-run"):
        store.steps(old_id)
    assert set(store.steps().collect()["run_id"]) == {rid}
    con = Q.connect(store)  # the views hold only readable runs: no DuckDB error
    assert con.sql("select distinct run_id from steps").fetchall() == [(rid,)]
    assert con.execute("select count(*) from maps where run_id = ?", [old_id]).fetchall()[0][0] == 0
    assert not store.is_complete(old_id, "exp3")  # a resumed sweep redoes it
    assert main(["runs", "--out", str(root)]) == 0
    assert "incompatible" in capsys.readouterr().out


# ----------------------------------------------------------------------------- scale: scopes, labels, limits

def _sorted(frame: pl.DataFrame) -> pl.DataFrame:
    return frame.sort(frame.columns, nulls_last=True)


def _everywhere(con, sql: str) -> pl.DataFrame:
    """``sql`` on the connection's views over every run (no scope)."""
    return con.sql(sql).pl()


@pytest.mark.parametrize("sql", [
    "select * from steps where run_id = '{exp3}'",
    "select * from steps where run_id = '{exp3}' and episode between 2 and 4",          # below the window
    "select run_id, global_step, next_state from steps where experiment = 'exp2' and sparsity = 0.3",
    "select * from episodes where seed = 1 and experiment in ('exp1', 'exp4')",
    "select * from episodes where (experiment = 'exp1' or seed = 1) and variant = 'paper'",
    "select e.run_id, e.episode, e.length from episodes e join runs r using (run_id) where r.\"agent.tau\" = 2.5 "
    "and r.experiment = 'exp3'",
    "select s.run_id, s.episode, s.state, s.next_state from steps s, runs r where s.run_id = r.run_id "
    "and r.seed = 0 and s.episode = 1",
    "select r.run_id, count(s.run_id) as n from runs r left join steps s on s.run_id = r.run_id "
    "and s.episode = 0 where r.experiment = 'exp4' group by 1",
    "select s.run_id, count(*) as n from steps s left join runs r on r.run_id = s.run_id and r.seed = 0 "
    "where r.run_id is null group by 1",                                                 # null-padded: not pruned
    "select * from maps where run_id = '{exp4}' and map = 'trust' and teacher = 1 and episode = 3",
    "select episode, cell, action, value from maps where run_id = '{exp4}' and map = 'h' and episode <= 2 "
    "and cell < 30",
    "select * from map_changes where experiment = 'exp4' and cell = 5",
    "select * from episode_teachers where experiment = 'exp4' and teacher = 1",
    "select * from cells where run_id = '{exp3}' and on_optimal_path",
    "select z.* from zone_cells z join runs r using (run_id) where r.experiment = 'exp2'",
    "with steps as (select 1 as run_id) select * from steps",                            # a CTE is not the view
])
def test_a_scoped_statement_answers_as_the_views_over_every_run(small_store, sql):
    """Pushdown correctness: the statement on views narrowed to the runs its filters touch (and its
    episode and map conditions applied in the scans) gives exactly the rows of the views over
    every run."""
    con = Q.connect(small_store.root)
    sql = sql.format(exp3=small_store.by_preset["exp3"][0], exp4=small_store.by_preset["exp4"][0])
    (_, got), = Q.run_sql(con, sql)
    want = _everywhere(con, sql)
    assert got.height == want.height and got.height > 0, sql
    assert _sorted(got).equals(_sorted(want)), sql


def test_the_scope_reads_only_the_runs_a_statement_names(small_store):
    from tirl_logging import query_scope as QS
    con = Q.connect(small_store.root)
    exp3 = set(small_store.by_preset["exp3"])
    def runs(sql, view="steps"):
        use = QS.scope(con, sql).uses[view]   # (the runs table also lists runs that are no result)
        return "all" if use.run_ids is QS.ALL else set(use.run_ids) & set(small_store.complete)
    assert runs("select * from steps where experiment = 'exp3'") == exp3
    assert runs("select * from steps s join runs r using (run_id) where r.experiment = 'exp3'") == exp3
    seed0 = {r for r, cfg in small_store.complete.items() if cfg.seed == 0}
    assert runs("select * from steps where experiment = 'exp3' or seed = 0") == exp3 | seed0   # DuckDB's own OR
    assert runs("select * from steps where experiment = 'exp3' or trust_t0 < 0.5") == "all"  # a step column in it
    assert runs("select * from runs r left join steps s using (run_id) where r.experiment = 'exp3'") == exp3
    assert runs("select * from steps s left join runs r using (run_id) where r.experiment = 'exp3'") == "all"
    assert runs("select * from steps where sparsity = 0.3") == set(
        r for r, cfg in small_store.complete.items() if cfg.teachers and cfg.teachers[0].sparsity == 0.3)
    assert runs("select * from steps where run_id = 'nowhere'") == set()
    assert runs("select * from maps where variant = 'paper' and n_teachers = 2", "maps") == set(
        small_store.by_preset["exp4"])
    # a view without rows keeps its columns and types
    for view in QS.SCOPED_VIEWS:
        (_, empty), = Q.run_sql(con, f"select * from {view} where run_id = 'nowhere'")
        (_, some), = Q.run_sql(con, f"select * from {view} where run_id = '{small_store.by_preset['exp4'][0]}' "
                                    "limit 1")
        assert empty.height == 0 and some.height == 1 and empty.schema == some.schema, view


@pytest.mark.parametrize("view", ["steps", "episodes", "maps", "map_changes", "episode_teachers", "cells",
                                  "zone_cells"])
def test_a_limit_gives_rows_of_the_whole_view(small_store, view):
    """LIMIT reaches the scan (maps: answered a slice of runs and episodes at a time), and what it
    gives are rows of the view over every run."""
    con = Q.connect(small_store.root)
    (_, got), = Q.run_sql(con, f"select * from {view} limit 25")
    (_, offset), = Q.run_sql(con, f"select * from {view} limit 5 offset 3")
    whole = _everywhere(con, f"select * from {view}")
    assert got.height == 25 and offset.height == 5
    for part in (got, offset):
        assert part.join(whole, on=part.columns, how="anti", nulls_equal=True).height == 0, view
    (_, filtered), = Q.run_sql(con, f"select * from {view} where run_id = '{small_store.by_preset['exp4'][1]}' "
                                    "limit 7")
    assert filtered.height == 7 and filtered["run_id"].unique().to_list() == [small_store.by_preset["exp4"][1]]


def test_the_views_carry_the_run_labels_researchers_group_by(small_store, tmp_path):
    """variant (records.variant_of), teacher_setup, error_model, maze_size in every view; a person's
    measured sparsities for the run they taught, null for simulated teachers."""
    from tirl.teach_cli import store_session
    from tirl_core.engine.teach_session import TeachSession, teaching_config
    from tirl_core.spec.signal_log import FEEDBACK, INSTRUCTION
    root = tmp_path / "runs"
    for rid in (small_store.by_preset["exp2"][0], small_store.by_preset["none"][0]):
        exp = small_store.complete[rid].experiment
        shutil.copytree(small_store.root / exp / rid, root / exp / rid)
    live = TeachSession(teaching_config("exp1", ["maze.size=8"]), seed=3)
    for r in range(30):
        ev = [{"kind": INSTRUCTION, "value": 1, "shown": live.last_step, "t": 0}] if r % 3 == 0 else []
        if r % 5 == 1:
            ev.append({"kind": FEEDBACK, "value": 1, "shown": live.last_step, "t": 0})
        live.advance(ev, 2)
    live.stop()
    store_session(root, live)
    teaching = tirl_logging.open_store(root).manifest(live.run_id)["teaching"]
    con = Q.connect(root)
    labels = ["variant", "teacher_setup", "error_model", "maze_size", "measured_sparsity",
              "measured_instruction_sparsity", "measured_feedback_sparsity"]
    for view in ("runs", "steps", "episodes", "maps", "map_changes", "episode_teachers"):
        (_, frame), = Q.run_sql(con, f"select distinct run_id, {', '.join(labels)} from {view}")
        rows = {r["run_id"]: r for r in frame.iter_rows(named=True)}
        assert rows[small_store.by_preset["exp2"][0]]["variant"] == "paper", view
        assert rows[small_store.by_preset["exp2"][0]]["measured_sparsity"] is None, view
        assert rows[small_store.by_preset["exp2"][0]]["maze_size"] == 12, view
        person = rows[live.run_id]
        assert person["teacher_setup"] == "human" and person["maze_size"] == 8, view
        assert person["measured_sparsity"] == teaching["sparsity"] > 0, view
        assert person["measured_instruction_sparsity"] == teaching["instruction_sparsity"], view
        assert person["measured_feedback_sparsity"] == teaching["feedback_sparsity"], view
        if view not in ("maps", "map_changes", "episode_teachers"):   # the baseline has no maps of a teacher
            assert rows[small_store.by_preset["none"][0]]["variant"] == "no-teacher", view


def test_a_result_that_does_not_fit_is_one_line_naming_the_limit(small_store, tmp_path, monkeypatch, capsys):
    con = Q.connect(small_store.root, memory_limit="16MB")
    with pytest.raises(tirl_logging.StoreError) as err:
        Q.run_sql(con, "select * from steps order by trust_t0, global_step")
    text = str(err.value)
    assert "\n" not in text and "memory_limit" in text and "set memory_limit" in text, text
    assert con.execute("select current_setting('temp_directory'), current_setting('threads')").fetchall() == \
        [("", Q.QUERY_THREADS)]
    monkeypatch.chdir(tmp_path)   # tirl query: the same caps, nothing spilled into the working folder
    # --rows -1: every row (a table of the first rows only is a top-N that fits)
    assert main(["query", "set memory_limit = '16MB'; select * from steps order by trust_t0, global_step",
                 "--out", str(small_store.root), "--rows", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(r"memory_limit \(1[56]\.\d MiB", err[0]) and err[0].startswith("tirl: error:"), err
    assert not list(tmp_path.iterdir())


def test_counts_are_the_manifests_counts(small_store):
    """count(*) (the view gives a run column nothing reads as a null, so DuckDB counts the rows from
    the files' footers) is each manifest's step and episode count: the whole store, per run, per
    experiment, and of one run named by its key."""
    store = tirl_logging.open_store(small_store.root)
    runs = store.runs(status="complete")
    steps = dict(zip(runs["run_id"], runs["total_steps"]))
    episodes = dict(zip(runs["run_id"], runs["episodes"]))
    con = Q.connect(small_store.root)
    one = lambda sql: Q.run_sql(con, sql)[-1][1].row(0)[0]  # noqa: E731
    assert one("select count(*) from steps") == sum(steps.values())
    assert one("select count(*) from episodes") == sum(episodes.values())
    assert one("select count(*) from episode_teachers") == sum(   # a run without teachers has no such row
        episodes[r] * len(cfg.teachers) for r, cfg in small_store.complete.items())
    (_, per_run), = Q.run_sql(con, "select run_id, count(*) as n from steps group by run_id")
    assert dict(per_run.iter_rows()) == steps
    (_, per_exp), = Q.run_sql(con, "select experiment, count(*) as n from steps group by all")
    assert dict(per_exp.iter_rows()) == {p: sum(steps[r] for r in ids) for p, ids in small_store.by_preset.items()}
    for rid in small_store.by_preset["exp4"] + small_store.by_preset["none"]:
        assert one(f"select count(*) from steps where run_id = '{rid}'") == steps[rid]
    assert one("select count(*) from (select distinct run_id, global_step from steps)") == sum(steps.values())


def test_tirl_query_builds_the_store_views_only_when_a_statement_needs_them(small_store):
    """connect(views=False), as tirl query connects: a SELECT reads views of its own, a statement
    that is no SELECT (describe, create table as) finds the store views built for it."""
    con = Q.connect(small_store.root, views=False)
    names = lambda: {v for (v,) in con.execute("select view_name from duckdb_views() where not internal").fetchall()}  # noqa: E731
    (_, n), = Q.run_sql(con, "select count(*) as n from episodes")
    (_, rows), = Q.run_sql(con, "select * from steps limit 3")
    (_, runs), = Q.run_sql(con, "select count(*) as n from runs where episodes > 0")   # names a column 'episodes'
    assert n["n"].item() > 0 and rows.height == 3 and runs["n"].item() > 0
    assert not names() & set(Q.VIEWS)
    (_, described), = Q.run_sql(con, "describe steps")    # (DuckDB reads it as a SELECT: views of its own)
    assert "next_state" in described["column_name"].to_list()
    assert not names() & set(Q.VIEWS)
    Q.run_sql(con, "create temp table n as select count(*) as n from steps")
    assert names() >= set(Q.VIEWS) - {"runs"}
    eager = Q.connect(small_store.root)
    assert con.sql("select n from n").fetchall() == eager.sql("select count(*) from steps").fetchall()


def test_a_rolled_back_transaction_leaves_the_tables_made_on_demand(small_store):
    """The runs table and the store views that connect(views=False) makes when a statement first
    needs them are made again when a person's transaction rolled them back (it said "Table with
    name runs does not exist")."""
    con = Q.connect(small_store.root, views=False)
    eager = Q.connect(small_store.root)
    want_runs = eager.sql("select count(*) from runs").fetchall()
    want_steps = eager.sql("select count(*) from steps").fetchall()
    results = Q.run_sql(con, "begin; select count(*) as n from runs; "
                             "create temp table t as select count(*) as n from steps; rollback; "
                             "select count(*) as n from runs; create temp table t as select count(*) as n from steps")
    assert results[1][1].rows() == results[4][1].rows() == want_runs
    assert con.sql("select n from t").fetchall() == want_steps


def test_positional_columns_and_metadata_statements_see_the_store_as_it_is(small_store):
    """A column named by position (``#1``: run_id) is read, not left a typed null as a column the
    statement never names; ``show tables`` on a connection that builds views on demand lists them."""
    con = Q.connect(small_store.root, views=False)
    (_, first), = Q.run_sql(con, "select #1 as first from steps limit 5")
    assert set(first["first"].to_list()) <= set(small_store.complete) and first["first"].null_count() == 0
    (_, shown), = Q.run_sql(con, "show tables")
    assert set(Q.VIEWS) <= set(shown["name"].to_list())
