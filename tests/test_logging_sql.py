"""The store as a Parquet dataset for everyone's tools: DuckDB, pandas, polars and pyarrow.dataset
read every table of a real store (runs of every preset); `tirl query` answers docs/queries.sql, and
the SQL and polars answers (docs/queries.py) agree; per-cell map questions; old stores."""

from __future__ import annotations

import importlib.util
import json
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
        n = mem.meta.maze.size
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
