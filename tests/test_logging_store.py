"""Store readers: run listing and filters, cross-run scans, only complete runs as results, bad input."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import polars as pl
import pytest

import tirl_logging
from tirl_logging import StoreError


def test_runs_lists_every_folder_with_its_status(small_store):
    runs = tirl_logging.open_store(small_store.root).runs()
    status = dict(zip(runs["run_id"], runs["status"]))
    assert {rid: status[rid] for rid in small_store.complete} == {rid: "complete" for rid in small_store.complete}
    assert status[small_store.failed_id] == "failed"
    assert status[small_store.running_id] == "running"
    failed = runs.filter(pl.col("run_id") == small_store.failed_id).row(0, named=True)
    assert "stopped on purpose" in failed["error"] and failed["outcome"] == "failed"
    for column in ("run_id", "experiment", "status", "seed", "sparsity", "n_teachers", "teacher_setup",
                   "reading_td_gate", "reading_no_feedback", "reading_trust", "episodes", "total_steps",
                   "converged", "wall_time_s", "path", "maze.size", "agent.tau", "teachers.0.sparsity"):
        assert column in runs.columns, column


def test_runs_filters_by_key_and_any_config_value(small_store):
    store = tirl_logging.open_store(small_store.root)
    exp2 = store.runs(experiment="exp2", status="complete")
    assert sorted(exp2["run_id"]) == sorted(small_store.by_preset["exp2"])
    assert store.runs(experiment="exp2", sparsity=0.3).height == 1
    assert store.runs(**{"teachers.0.zones.0.edge": 4}).height > 0
    assert store.runs(teachers__0__name="teacher A").height == 2
    assert store.runs(experiment=["exp1", "exp3"], status="complete").height == 4
    assert store.runs(sparsity=None, status="complete")["experiment"].to_list() == ["none"]
    with pytest.raises(StoreError, match="unknown column 'nope'"):
        store.runs(nope=1)


def test_cross_run_scans_handle_different_teacher_counts(small_store):
    store = tirl_logging.open_store(small_store.root)
    episodes = store.episodes().collect()
    assert set(episodes["run_id"]) == set(small_store.complete)  # failed / running runs are not results
    assert "instructions_t1" in episodes.columns
    one_teacher = episodes.filter(pl.col("n_teachers") == 1)
    assert one_teacher["instructions_t1"].null_count() == one_teacher.height
    assert episodes.filter(pl.col("n_teachers") == 0)["instructions_t0"].null_count() > 0
    # explicit order: by run, then episode, whatever the engine streamed
    assert episodes.select("run_id", "episode").equals(episodes.select("run_id", "episode").sort("run_id", "episode"))
    steps = store.steps(sort=True).select("run_id", "global_step", "trust_t1").collect()
    assert steps.select("run_id", "global_step").equals(steps.select("run_id", "global_step").sort("run_id", "global_step"))
    assert steps["trust_t1"].dtype == pl.Float32
    assert steps.height == sum(m.info["total_steps"] for m in small_store.memory.values())
    maps = store.maps().select("run_id", "map").collect()
    assert set(maps["map"]) == {"trust", "h", "v", "policy"}


def test_results_refuse_failed_running_and_unknown_runs(small_store):
    store = tirl_logging.open_store(small_store.root)
    with pytest.raises(StoreError, match="is failed, not a complete result"):
        store.episodes(small_store.failed_id)
    with pytest.raises(StoreError, match="is running, not a complete result"):
        store.steps([small_store.running_id])
    with pytest.raises(StoreError, match="no run 'exp3-nope'"):
        store.trust_map("exp3-nope", 0, 0)
    with pytest.raises(StoreError, match="has no teacher 3"):
        store.trust_map(small_store.by_preset["exp3"][0], 0, 3)
    with pytest.raises(StoreError, match="has no teacher 'x'"):
        store.h_table(small_store.by_preset["exp3"][0], 0, "x")
    with pytest.raises(StoreError, match="no trust map at episode 9999"):
        store.trust_map(small_store.by_preset["exp3"][0], 9999, 0)
    assert store.manifest(small_store.failed_id)["status"] == "failed"
    assert store.recording_path(small_store.by_preset["exp1"][0]).name == "recording.rrd"


@pytest.mark.parametrize("bad", ["../exp3", "/etc/passwd", "exp3/../../x", "..", ".tmp-x", "a/b", "", "x" * 300])
def test_run_ids_cannot_name_paths_outside_the_store(small_store, bad):
    store = tirl_logging.open_store(small_store.root)
    for call in (store.run_dir, store.manifest, store.recording_path, store.maze, store.steps):
        with pytest.raises(StoreError):
            call(bad)


def test_a_symlink_out_of_the_store_is_not_part_of_it(small_store, tmp_path):
    root = tmp_path / "runs"
    (root / "exp3").mkdir(parents=True)
    rid = small_store.by_preset["exp3"][0]
    os.symlink(small_store.root / "exp3" / rid, root / "exp3" / rid)
    store = tirl_logging.open_store(root)
    runs = store.runs()  # listed as refused (one rule with the writer), never read through
    assert runs["status"].to_list() == ["corrupt"] and "is a symlink" in runs["error"][0]
    with pytest.raises(StoreError, match="corrupt, not a complete result"):
        store.steps(rid)
    assert store.episodes().collect().height == 0


def test_bad_store_roots_are_one_line_errors(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        tirl_logging.open_store(tmp_path / "missing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="is not a folder"):
        tirl_logging.open_store(tmp_path / "file")


def test_an_empty_store_answers_with_empty_frames(tmp_path):
    store = tirl_logging.open_store(tmp_path)
    assert store.runs().height == 0 and "status" in store.runs().columns
    assert store.episodes().collect().height == 0
    assert "global_step" in store.steps().collect_schema().names()


@pytest.fixture
def copied_run(small_store, tmp_path):
    rid = small_store.by_preset["exp3"][0]
    root = tmp_path / "runs"
    shutil.copytree(small_store.root / "exp3" / rid, root / "exp3" / rid)
    return root, rid


@pytest.mark.parametrize("table", ["steps", "episodes", "maps"])
def test_corrupt_parquet_is_a_store_error(copied_run, table):
    root, rid = copied_run
    path = root / "exp3" / rid / f"{table}.parquet"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    store = tirl_logging.open_store(root)
    with pytest.raises(StoreError, match="corrupt Parquet file") as err:
        getattr(store, table)(rid)
    assert "\n" not in str(err.value)
    if table == "maps":
        with pytest.raises(StoreError, match="corrupt Parquet file"):
            store.trust_map(rid, 0, 0)


def test_garbage_in_place_of_parquet_and_missing_tables(copied_run):
    root, rid = copied_run
    (root / "exp3" / rid / "steps.parquet").unlink()
    store = tirl_logging.open_store(root)
    with pytest.raises(StoreError, match="has no steps.parquet"):
        store.steps(rid)
    assert store.steps().collect().height == 0  # "all complete runs" skips a run without the table
    (root / "exp3" / rid / "episodes.parquet").write_text("not parquet at all")
    store = tirl_logging.open_store(root)
    # rewritten in place in a catalogued folder: its stamp changed, the next read refuses the run
    with pytest.raises(StoreError, match="corrupt Parquet file"):
        store.episodes(rid)
    runs = store.runs()  # a damaged table makes the run corrupt, with the reason
    assert runs["status"].to_list() == ["corrupt"] and "corrupt Parquet file" in runs["error"][0]
    with pytest.raises(StoreError, match="corrupt Parquet file"):
        store.episodes(rid)
    assert store.episodes().collect().height == 0


def test_corrupt_manifest_and_maze_are_listed_or_refused(copied_run):
    root, rid = copied_run
    (root / "exp3" / rid / "maze.json").write_text("{ not json")
    store = tirl_logging.open_store(root)
    with pytest.raises(StoreError, match="unreadable JSON"):
        store.maze(rid)
    (root / "exp3" / rid / "run.json").write_text("[1, 2")
    runs = store.runs()
    assert runs["status"].to_list() == ["corrupt"] and "unreadable JSON" in runs["error"][0]
    assert store.episodes().collect().height == 0


def test_manifest_is_complete_and_describes_the_files(small_store):
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp4"][0]
    m = store.manifest(rid)
    mem = small_store.memory[rid]
    assert m["status"] == "complete" and m["outcome"] == mem.status
    assert m["total_steps"] == mem.info["total_steps"] and m["episodes"] == mem.info["episodes"]
    assert m["config"]["teachers"][1]["name"] == "teacher B"
    assert set(m["versions"]) >= {"numpy", "numba", "pyarrow", "polars", "rerun-sdk"}
    assert "commit" in m["git"] and m["pid"] == os.getpid()
    files = m["writers"]["parquet"]["files"]
    for name, size in files.items():
        assert (store.run_dir(rid) / name).stat().st_size == size
    assert m["writers"]["rerun"]["bytes"] == store.recording_path(rid).stat().st_size
    assert not any(p.name.endswith((".part", ".tmp")) for p in store.run_dir(rid).iterdir())
    json.dumps(m)


def test_map_readers_return_float32_arrays_of_the_right_shape(small_store):
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp4"][1]
    assert store.trust_map(rid, 0, 1).shape == (12, 12)
    assert store.h_table(rid, 0, 0).shape == (12, 12, 4)
    assert store.v_map(rid, 0).dtype == np.float32
    assert np.allclose(store.policy(rid, 0).sum(axis=2), 1.0, atol=4 * 2 ** -11)  # float16 on disk


def test_damage_inside_a_map_file_is_a_store_error_in_the_map_readers(copied_run):
    root, rid = copied_run
    path = root / "exp3" / rid / "maps.parquet"
    import pyarrow.parquet as pq
    chunk = pq.read_metadata(path).row_group(0).column(pq.read_schema(path).names.index("value"))
    start = chunk.data_page_offset
    data = bytearray(path.read_bytes())
    data[start:start + chunk.total_compressed_size] = b"\x00" * chunk.total_compressed_size  # the map values
    path.write_bytes(bytes(data))
    store = tirl_logging.open_store(root)
    with pytest.raises(StoreError, match="cannot read maps") as err:
        store.trust_maps(rid, 0)
    assert "\n" not in str(err.value)


def test_a_listed_once_block_lists_once_and_a_nested_one_keeps_its_listing(small_store, tmp_path):
    """The report reads the store inside one ``listed_once`` block (its lookups per run would list
    every folder again) and calls helpers that open blocks of their own: the outer listing holds
    until the outer block ends, and the store is listed afresh after it."""
    root = tmp_path / "runs"
    for rid in small_store.by_preset["exp3"]:
        shutil.copytree(small_store.root / "exp3" / rid, root / "exp3" / rid)
    store = tirl_logging.open_store(root)
    gone = small_store.by_preset["exp3"][0]
    with store.listed_once():
        before = store.runs().height
        with store.listed_once():
            shutil.rmtree(root / "exp3" / gone)
        assert store.runs().height == before          # the inner block's end did not drop the listing
        assert store.maze(small_store.by_preset["exp3"][1])["teachers"]
    assert store.runs().height == before - 1
