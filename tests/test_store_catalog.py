"""The store's catalog (tirl_logging.catalog): a listing from it equals a listing from the folders,
and a catalog that lies, is damaged or is planted elsewhere never changes what a reader sees."""

from __future__ import annotations

import os
import shutil

import polars as pl
import pytest
from polars.testing import assert_frame_equal

import tirl_logging
from tirl.cli import main
from tirl_logging import catalog as C
from tirl_logging.store import RUN_COLUMNS, Store


@pytest.fixture
def copied(small_store, tmp_path):
    """A copy of the session store without its catalog (every folder new to the copy)."""
    root = tmp_path / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    shutil.rmtree(root / C.CATALOG_DIR, ignore_errors=True)
    return root


def _uncatalogued(root):
    """runs() of ``root`` read from the folders alone (the catalog moved aside)."""
    aside = root.parent / "catalog-aside"
    os.replace(root / C.CATALOG_DIR, aside)
    try:
        os.mkdir(root / C.CATALOG_DIR)   # an empty catalog folder: nothing catalogued
        table = Store(root).runs()
    finally:
        shutil.rmtree(root / C.CATALOG_DIR)
        os.replace(aside, root / C.CATALOG_DIR)
    return table


def test_a_listing_from_the_catalog_equals_the_listing_from_the_folders(copied):
    first = Store(copied).runs()                       # checks every folder, catalogues the settled ones
    settled = first.filter(pl.col("status").is_in(["complete", "failed"])).height
    assert settled >= 10 and C.load(copied, RUN_COLUMNS).rows.height == settled
    assert first.filter(pl.col("status") == "running").height == 1   # never catalogued: its writer may die
    second = Store(copied).runs()
    assert_frame_equal(second, first)
    assert_frame_equal(second, _uncatalogued(copied))
    assert second.columns[:len(RUN_COLUMNS)] == list(RUN_COLUMNS) and "agent.tau" in second.columns
    # the readers find catalogued runs as before: one run's tables, every complete run's episodes
    rid = first.filter(pl.col("status") == "complete")["run_id"][0]
    store = Store(copied)
    assert store.episodes(rid).collect().height == first.filter(pl.col("run_id") == rid)["episodes"][0]
    assert store.manifest(rid)["run_id"] == rid and store.is_complete(rid, store.manifest(rid)["experiment"])


def test_settled_folders_are_taken_from_their_rows_without_reading_them(copied, monkeypatch):
    Store(copied).runs()
    calls = []
    original = Store._entry_of
    monkeypatch.setattr(Store, "_entry_of", lambda self, folder: calls.append(folder.name) or original(self, folder))
    table = Store(copied).runs()
    checked = table.filter(pl.col("path").is_in([str(p) for p in (copied.glob("*/*"))]) &
                           pl.col("run_id").is_in(calls))
    assert set(checked["status"].to_list()) <= {"running", "stale"}, "only unsettled folders are read again"


def test_a_catalog_that_lies_is_caught_and_the_runs_checked_again(copied):
    table = Store(copied).runs()
    complete = table.filter(pl.col("status") == "complete")
    gone, damaged, moved = complete["path"][0], complete["path"][1], complete["path"][2]
    shutil.rmtree(gone)                                           # a row for a deleted run
    with open(os.path.join(damaged, "episodes.parquet"), "r+b") as f:   # a table rewritten in place
        f.write(b"not parquet at all")
    new_home = copied / "by-hand"                                 # a run folder copied in by hand
    shutil.copytree(moved, new_home / os.path.basename(moved))
    (copied / C.CATALOG_DIR / "delta-0-0-1.parquet").write_bytes(b"PAR1 truncated")   # a damaged delta
    after = Store(copied).runs()
    assert gone not in after["path"].to_list()
    assert after.filter(pl.col("experiment") == "by-hand").height == 1
    # A file rewritten in place (no rename: its folder is the catalogued one) is found by the reader
    # that uses the run: one line, the run checked again, and every later listing shows it corrupt.
    rid = after.filter(pl.col("path") == damaged)["run_id"][0]
    assert rid not in Store(copied).episodes().collect()["run_id"].unique().to_list()
    with pytest.raises(tirl_logging.StoreError) as err:
        Store(copied).episodes(rid)
    assert "\n" not in str(err.value) and "Parquet" in str(err.value)
    after = Store(copied).runs()
    row = after.filter(pl.col("path") == damaged)
    assert row["status"][0] == "corrupt" and "\n" not in row["error"][0] and "Parquet" in row["error"][0]
    assert_frame_equal(after, _uncatalogued(copied))
    assert C.compact(copied, RUN_COLUMNS, {f"{p.parent.name}/{p.name}" for p in copied.glob("*/*")})
    assert not (copied / C.CATALOG_DIR / "delta-0-0-1.parquet").exists(), "a damaged delta is removed"
    folders = set(C.load(copied, RUN_COLUMNS).rows[C.FOLDER].to_list())
    assert not any(gone.endswith(f) for f in folders), "a deleted run's row is dropped"


def _forge(root, rows_of):
    """The compacted catalog index rewritten by ``rows_of`` (keeping every stamp true)."""
    index = root / C.CATALOG_DIR / C.INDEX
    rows_of(pl.read_parquet(index)).write_parquet(index)


def test_a_forged_row_naming_another_run_is_never_taken(copied):
    table = Store(copied).runs()
    C.compact(copied, RUN_COLUMNS)
    complete = table.filter(pl.col("status") == "complete")
    rid, other = complete["run_id"][0], complete["run_id"][1]
    # the row of rid's folder claims, with the folder's true stamp, that it holds the run `other`
    _forge(copied, lambda rows: rows.with_columns(
        pl.when(pl.col("run_id") == rid).then(pl.lit(other)).otherwise(pl.col("run_id")).alias("run_id")))
    store = Store(copied)
    # the listing takes a row only for the run its folder's name stands for: rid's folder is read again
    listed = store.runs()
    assert listed.filter(pl.col("run_id") == other).height == 1 and listed.filter(pl.col("run_id") == rid).height == 1
    # a reader asking for rid by id first finds it (the forged row hid it before), then `other`
    assert store.episodes(rid).collect().height == complete.filter(pl.col("run_id") == rid)["episodes"][0]
    assert store.episodes(other).collect()["run_id"].unique().to_list() == [other]
    assert_frame_equal(Store(copied).runs(), _uncatalogued(copied))


def test_a_forged_row_of_its_own_run_is_caught_when_a_reader_uses_it(copied):
    """A row that names its folder's run and its true stamp but another status (a failed run said
    complete) is listed as the row says, and proven against the folder's run.json when first read."""
    table = Store(copied).runs()
    C.compact(copied, RUN_COLUMNS)
    failed = table.filter(pl.col("status") == "failed")["run_id"][0]
    _forge(copied, lambda rows: rows.with_columns(
        pl.when(pl.col("run_id") == failed).then(pl.lit("complete")).otherwise(pl.col("status")).alias("status")))
    store = Store(copied)
    assert store.runs().filter(pl.col("run_id") == failed)["status"].to_list() == ["complete"]
    with pytest.raises(tirl_logging.StoreError) as err:
        store.episodes(failed).collect()
    assert "\n" not in str(err.value) and failed in str(err.value)
    assert Store(copied).runs().filter(pl.col("run_id") == failed)["status"].to_list() == ["failed"]


def test_a_symlinked_catalog_is_never_followed_nor_written(copied, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.symlink(elsewhere, copied / C.CATALOG_DIR)
    first = Store(copied).runs()
    assert not list(elsewhere.iterdir()), "nothing written through the symlink"
    assert first.filter(pl.col("status") == "complete").height >= 8
    os.unlink(copied / C.CATALOG_DIR)
    assert_frame_equal(first, Store(copied).runs())


def test_a_finished_run_is_catalogued_by_its_writer_and_reindex_rebuilds(tmp_path, capsys):
    root = tmp_path / "runs"
    assert main(["run", "--preset", "exp3", "--sparsity", "0.6", "--seed", "3", "--set", "maze.size=6",
                 "--set", "teachers.0.zones.0.edge=2", "--out", str(root), "--no-rerun"]) == 0
    rows = C.load(root, RUN_COLUMNS).rows
    assert rows.height == 1 and rows["status"][0] == "complete"
    folder = next(root.glob("exp3/*"))
    assert rows[C.FOLDER][0] == f"exp3/{folder.name}"
    assert Store(root).is_complete(rows["run_id"][0], "exp3")
    capsys.readouterr()
    shutil.rmtree(root / C.CATALOG_DIR)
    assert main(["store", "reindex", "--out", str(root)]) == 0
    assert capsys.readouterr().out.startswith("catalogued 1 of 1 run folders")
    assert (root / C.CATALOG_DIR / C.INDEX).is_file() and C.deltas(root) == 0


def test_the_sql_reader_proves_the_runs_a_statement_reads(copied):
    from tirl_logging import query
    complete = Store(copied).runs().filter(pl.col("status") == "complete")
    rid, other, damaged = complete["run_id"][0], complete["run_id"][1], complete["path"][0]
    episodes = complete.filter(pl.col("run_id") == other)["episodes"][0]
    con = query.connect(copied, views=False)
    # rewritten in place after the listing (its folder is the catalogued one): found before DuckDB reads it
    with open(os.path.join(damaged, "episodes.parquet"), "r+b") as f:
        f.write(b"not parquet at all")
    with pytest.raises(tirl_logging.StoreError) as err:
        query.run_sql(con, f"select count(*) as n from episodes where run_id = '{rid}'")
    assert "\n" not in str(err.value) and rid in str(err.value) and "corrupt" in str(err.value)
    [(_, answer)] = query.run_sql(con, f"select count(*) as n from episodes where run_id = '{other}'")
    assert answer["n"][0] == episodes   # the runs a statement reads are proven, the others untouched
    runs = query.run_sql(query.connect(copied, views=False), "select run_id, status from runs")[0][1]
    assert runs.filter(pl.col("run_id") == rid)["status"].to_list() == ["corrupt"]   # catalogued so


def test_the_sql_reader_refuses_a_run_written_again_after_it_listed_it(copied):
    """A run whose folder changed after ``connect`` is checked again: the same result (its run.json
    rewritten with the same bytes) is read; another complete result than the one the views were made
    for (here: the connection listed it with one episode more) stops the statement with one line."""
    from tirl_logging import query
    from tirl_logging.query_views import CATALOG
    complete = Store(copied).runs().filter(pl.col("status") == "complete")
    (same, same_dir, n_same), (other, other_dir, _) = complete.select("run_id", "path", "episodes").rows()[:2]
    con = query.connect(copied, views=False)
    con.execute(f"update {CATALOG} set episodes = episodes + 1 where run_id = ?", [other])
    for folder in (same_dir, other_dir):   # new stamps (file versions), the same bytes
        manifest = os.path.join(folder, "run.json")
        data = open(manifest, "rb").read()
        os.remove(manifest)
        with open(manifest, "wb") as f:
            f.write(data)
    [(_, answer)] = query.run_sql(con, f"select count(*) as n from episodes where run_id = '{same}'")
    assert answer["n"][0] == n_same
    with pytest.raises(tirl_logging.StoreError) as err:
        query.run_sql(con, f"select count(*) as n from episodes where run_id = '{other}'")
    assert "\n" not in str(err.value) and other in str(err.value) and "connect again" in str(err.value)
    [(_, answer)] = query.run_sql(query.connect(copied, views=False),
                                  f"select count(*) as n from episodes where run_id = '{other}'")
    assert answer["n"][0] == complete.filter(pl.col("run_id") == other)["episodes"][0]


def test_a_folder_replaced_by_another_runs_copy_is_found_by_the_listing(copied):
    first = Store(copied).runs()
    complete = first.filter((pl.col("status") == "complete") & (pl.col("experiment") == "exp3"))
    a, b = complete["path"][0], complete["path"][1]
    shutil.rmtree(a)
    shutil.copytree(b, a)   # another run's files under a's name (its inode may be a's again)
    row = Store(copied).runs().filter(pl.col("path") == a)
    assert row["status"][0] == "corrupt" and "is not its folder's run id" in row["error"][0]
    assert_frame_equal(Store(copied).runs(), _uncatalogued(copied))


def test_a_run_changed_in_place_is_listed_as_it_is_and_redone_by_a_resume(copied):
    """Rewritten in place (no rename: no folder's mtime changes), a torn run.json, a run.json marked
    failed by hand and a truncated steps table are each seen by the next listing and by a resume."""
    import json
    first = Store(copied).runs()
    complete = first.filter((pl.col("status") == "complete") & (pl.col("experiment") == "exp2"))
    torn, failed, truncated = (copied / "exp2" / rid for rid in complete["run_id"][:3])
    exp_mtime = os.stat(copied / "exp2").st_mtime_ns
    (torn / "run.json").write_text('{"status": "compl')
    manifest = json.loads((failed / "run.json").read_text())
    (failed / "run.json").write_text(json.dumps({**manifest, "status": "failed", "error": "marked by hand"}))
    with open(truncated / "steps.parquet", "r+b") as f:
        f.truncate(100)
    assert os.stat(copied / "exp2").st_mtime_ns == exp_mtime        # in place: the experiment folder unchanged
    store = Store(copied)
    assert not any(store.is_complete(f.name, "exp2") for f in (torn, failed, truncated))
    kept = first.filter((pl.col("status") == "complete") & (pl.col("experiment") == "exp1"))["run_id"][0]
    assert store.is_complete(kept, "exp1")
    rows = {r["path"]: r for r in Store(copied).runs().iter_rows(named=True)}
    assert rows[str(failed)]["status"] == "failed"
    assert rows[str(torn)]["status"] == "corrupt" and rows[str(truncated)]["status"] == "corrupt"
    assert_frame_equal(Store(copied).runs(), _uncatalogued(copied))


def test_a_hidden_attempt_is_taken_from_its_row_but_never_as_complete(copied, small_store, monkeypatch):
    """A writer's hidden working folder (``.tmp-<run_id>-<pid>``) that failed is catalogued and then
    taken from its row like any settled folder (its run id is the one inside its name); a row that
    says such a folder is complete is never taken: the folder is read again and listed as it is."""
    failed = small_store.failed_id
    source = next(copied.glob(f"*/{failed}"))
    attempt = source.with_name(f".tmp-{failed}-4242")
    shutil.copytree(source, attempt)
    first = Store(copied).runs().filter(pl.col("path") == str(attempt))
    assert first["status"].to_list() == ["failed"] and first["run_id"].to_list() == [failed]
    C.compact(copied, RUN_COLUMNS)
    read = []
    original = Store._entry_of
    monkeypatch.setattr(Store, "_entry_of", lambda self, folder: read.append(folder.name) or original(self, folder))
    assert Store(copied).runs().filter(pl.col("path") == str(attempt))["status"].to_list() == ["failed"]
    assert attempt.name not in read, "a settled hidden attempt is taken from its row"
    _forge(copied, lambda rows: rows.with_columns(
        pl.when(pl.col(C.FOLDER) == f"{attempt.parent.name}/{attempt.name}").then(pl.lit("complete"))
        .otherwise(pl.col("status")).alias("status")))
    assert Store(copied).runs().filter(pl.col("path") == str(attempt))["status"].to_list() == ["failed"]
    assert attempt.name in read, "a row saying a hidden folder is complete is not taken"
