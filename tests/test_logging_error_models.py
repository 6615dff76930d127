"""A teacher's error model in the run store: the manifest's config, the error_model / error_setup key
columns of every table, and the true correctness maps of maze.json read back by Store.maze."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

import tirl_logging
from tirl_core.engine.runner import MemorySink, MultiSink, run
from tirl_logging import layout as L
from tirl_logging.errors import StoreError

from conftest import small_config

DRIFT = ["teachers.0.error={model='drift', start=0.0, end=0.6, episodes=3}", "train.episodes=5"]


@pytest.fixture(scope="module")
def drift_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("error_store")
    mem = MemorySink()
    cfg = small_config("exp4", sparsity=0.6, sets=DRIFT + ["teachers.1.error={model='mistake', eps=0.2}"])
    result = run(cfg, MultiSink(tirl_logging.make_run_sink(root, rerun=False), mem))
    return tirl_logging.open_store(root), result.run_id, mem


def test_key_columns_name_the_error_models(drift_store):
    store, rid, _ = drift_store
    runs = store.runs()
    assert runs["error_model"].to_list() == ["drift+mistake"]
    assert runs["error_setup"].to_list() == ["drift(start=0, end=0.6, episodes=3)+mistake(eps=0.2)"]
    assert runs["teachers.1.error.eps"].to_list() == [0.2]            # the manifest's config, flattened
    for table in (store.steps(rid), store.episodes(rid), store.maps(rid)):
        keys = table.select("error_model", "error_setup").unique().collect()
        assert keys.rows() == [("drift+mistake", "drift(start=0, end=0.6, episodes=3)+mistake(eps=0.2)")]


def test_maze_document_holds_the_correctness_the_engine_used(drift_store):
    store, rid, mem = drift_store
    doc = store.maze(rid)
    t0, t1 = doc["teachers"]
    assert t0["error"]["model"] == "drift" and t0["error"]["config"]["end"] == 0.6
    # drift: one segment per episode until the end level, then constant
    assert [e for e, _ in t0["correctness"]] == [0, 1, 2, 3]
    tt = mem.meta.teachers
    n = doc["size"]
    for episode in range(5):
        want = tt.error_arrays(episode)[2][0].reshape(n, n).astype(np.float32)
        np.testing.assert_array_equal(L.correctness_at(t0["correctness"], episode), want)
    np.testing.assert_allclose(L.correctness_at(t1["correctness"], 4), 0.8, rtol=1e-6)


def test_a_damaged_correctness_map_is_a_store_error(drift_store, tmp_path):
    store, rid, _ = drift_store
    path = store.run_dir(rid) / L.MAZE
    doc = json.loads(path.read_text())
    doc["teachers"][0]["correctness"][0]["values"] = "not base64!"
    copy = tmp_path / "maze.json"
    copy.write_text(json.dumps(doc))
    with pytest.raises(StoreError, match="not an encoded map"):
        L.parse_correctness(doc["teachers"][0]["correctness"], doc["size"], "maze.json")
    doc["teachers"][0]["correctness"][0]["values"] = L.encode_map(np.ones((3, 3)))
    with pytest.raises(StoreError, match="expected 576 for a 12x12 map"):
        L.parse_correctness(doc["teachers"][0]["correctness"], doc["size"], "maze.json")


def test_a_store_without_error_models_reads_as_before(drift_store, tmp_path):
    """maze.json written before the error models: error and correctness read as None, no failure."""
    store, rid, _ = drift_store
    src = store.run_dir(rid)
    dst = tmp_path / src.parent.name / src.name
    shutil.copytree(src, dst)
    doc = json.loads((dst / L.MAZE).read_text())
    for t in doc["teachers"]:
        del t["error"], t["correctness"]
    (dst / L.MAZE).write_text(json.dumps(doc))
    old = tirl_logging.open_store(tmp_path).maze(rid)
    assert [t["correctness"] for t in old["teachers"]] == [None, None]
    assert [t["error"] for t in old["teachers"]] == [None, None]
