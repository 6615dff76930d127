"""The Query view on results larger than a page: it shows the first rows and says how many the whole
result has (counted by DuckDB on the store, or "more than" when counting takes too long), and a plain
scan of maps with a LIMIT is answered a slice at a time (AppTest over the real small store)."""

from __future__ import annotations

import polars as pl
from test_dashboard_views import open_view, table_with, texts

import tirl_logging
from dashboard import sql


def test_a_cut_result_says_how_many_rows_the_whole_has(small_store, monkeypatch):
    steps = tirl_logging.open_store(small_store.root).steps().select(pl.len()).collect().item()
    assert steps > sql.MAX_ROWS
    at = open_view(small_store.root, "query", monkeypatch, query={"sql": "select * from steps"})
    assert len(table_with(at, "next_state")) == sql.MAX_ROWS
    caption = texts(at, "caption")
    assert f"The first {sql.MAX_ROWS:,} rows of {steps:,}" in caption, caption


def test_a_limit_on_maps_is_answered_and_not_cut(small_store, monkeypatch):
    rid = small_store.by_preset["exp4"][0]
    at = open_view(small_store.root, "query", monkeypatch,
                   query={"sql": f"select * from maps where run_id = '{rid}' and map = 'h' limit 20"})
    shown = table_with(at, "value")
    assert len(shown) == 20 and shown["map"].unique().tolist() == ["h"]
    assert "20 row(s)." in texts(at, "caption")


def test_the_caption_of_a_count_that_took_too_long():
    assert sql.shown_rows(12, None, False) == "12 row(s)."
    text = sql.shown_rows(sql.MAX_ROWS, None, True)
    assert f"more than {sql.MAX_ROWS:,}" in text and f"{sql.COUNT_SECONDS} s" in text
    assert f"of 123,456 " in sql.shown_rows(sql.MAX_ROWS, 123_456, True)


def test_count_rows_counts_the_whole_result_and_gives_up_in_time(small_store, monkeypatch):
    root = small_store.root
    n = tirl_logging.open_store(root).episodes().select(pl.len()).collect().item()
    assert sql.count_rows(root, "select * from episodes") == n
    assert sql.count_rows(root, "select 1; select * from episodes where episode < 3") == \
        tirl_logging.open_store(root).episodes().filter(pl.col("episode") < 3).select(pl.len()).collect().item()
    monkeypatch.setattr(sql, "COUNT_SECONDS", 0.2)
    assert sql.count_rows(root, "select count(*) from range(10000000000000)") is None
    rows, cut = sql.query(root, "select count(*) as n from runs")   # the connection answers again
    assert not cut and rows["n"].item() > 0
    views = sql.connect(root).con.execute("select view_name from duckdb_views() where not internal").fetchall()
    assert not [v for (v,) in views if v.startswith("_tirl_")]    # a statement's own views are dropped


def test_a_run_changed_since_the_page_listed_the_store_is_one_line_naming_the_reload(small_store, tmp_path):
    """A run damaged in place after the page listed the store (its snapshot) and before the page's
    SQL connection proves the runs: the statement stops with one line telling to reload the store
    (not the CLI's "connect again") and the row count gives up quietly; once listed again, the
    store answers (the damaged run listed corrupt, out of the views)."""
    import os
    import shutil

    import pytest

    from tirl_logging import query as store_query
    root = tmp_path / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    snapshot = tirl_logging.open_store(root)
    complete = snapshot.runs(status="complete")
    rid, folder = complete.select("run_id", "path").row(0)
    ask = f"select count(*) as n from episodes where run_id = '{rid}'"
    with snapshot.listed_once():   # the page's listing, then the damage
        with open(os.path.join(folder, "episodes.parquet"), "r+b") as f:
            f.write(b"not parquet at all")
        with pytest.raises(sql.QueryError) as err:
            sql.query(root, ask, store=snapshot, signature="before")
        assert sql.count_rows(root, ask, store=snapshot, signature="before") is None
    said = str(err.value)
    assert "\n" not in said and rid in said and sql.RELIST in said and store_query.RELIST_HINT not in said
    assert sql.query(root, ask, signature="after")[0]["n"][0] == 0
