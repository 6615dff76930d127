"""Gymnasium and Minigrid runs recorded to Rerun with their state layout (spec.state_layout): the
layout stored in maze.json and read back, the recording read back with Rerun's own reader and
accepted by `rerun rrd verify`, a trust map per episode drawn on the layout's cells, FrozenLake's
holes drawn, Taxi's and Minigrid's shared cells aggregated."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc
from test_logging_rerun import RERUN, read_recording

import tirl_logging
from tirl_core.engine.runner import MemorySink, MultiSink, run
from tirl_core.env.gym_tasks import for_env
from tirl_core.spec.config import load_config
from tirl_core.spec.records import rgb
from tirl_core.spec.state_layout import CELL_KINDS, KIND_CODES, from_document, to_document

RUNS = {
    "frozen": ("exp3", "gym:FrozenLake-v1", {"map_name": "8x8", "is_slippery": False}, ["train.episodes=12"]),
    "cliff": ("exp2", "gym:CliffWalking-v1", None, ["train.episodes=6", "teachers.0.schedule.1.start_episode=3",
                                                      "env.reward_scale=0.01", "agent.alpha_actor=0.3"]),
    "taxi": ("exp1", "gym:Taxi-v4", None, ["train.episodes=3", "env.reward_scale=0.05"]),
    "minigrid": ("exp1", "minigrid:MiniGrid-Empty-5x5-v0", None, ["train.episodes=5"]),
}


@pytest.fixture(scope="module")
def gym_recordings(tmp_path_factory) -> tuple[Path, dict[str, str], dict[str, MemorySink]]:
    """One run per env with the default sinks (Parquet and Rerun)."""
    root = tmp_path_factory.mktemp("gymrrd") / "runs"
    ids, memory = {}, {}
    for name, (preset, env_id, kwargs, sets) in RUNS.items():
        cfg = for_env(load_config(preset, sets=[f'env.id="{env_id}"', *sets], sparsity=0.6), kwargs=kwargs)
        mem = MemorySink()
        ids[name] = run(cfg, MultiSink(mem, tirl_logging.make_run_sink(root))).run_id
        memory[name] = mem
    return root, ids, memory


def _image(path: Path, entity: str, field: str = "Image:buffer") -> list:
    """The rows of one image entity, in order (static or on the episode timeline)."""
    out = []
    for chunk in rc.RrdReader(path).stream().to_chunks():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            if field in batch.schema.names:
                out += [np.asarray(v, dtype=np.uint8) for v in batch.column(field).to_pylist() if v is not None]
    return out


@pytest.mark.parametrize("name", sorted(RUNS))
def test_every_env_run_writes_a_recording_with_a_trust_map_per_episode(gym_recordings, name):
    root, ids, memory = gym_recordings
    store = tirl_logging.open_store(root)
    rid, mem = ids[name], memory[name]
    path = store.recording_path(rid)
    assert path is not None and path.is_file(), "default sinks write recording.rrd for every env"
    rec = read_recording(path)
    n_eps, n_k = len(mem.episodes), mem.meta.n_teachers
    assert rec["recordings"] == [("tirl", rid)] and n_k >= 1
    for k in range(n_k):
        assert rec["rows"][f"/maze/trust/t{k}"] == n_eps and rec["rows"][f"/h/t{k}/values"] == n_eps
    assert rec["rows"]["/maze/value"] == n_eps
    total, budget = mem.info["total_steps"], 16_384   # RerunSink's default agent_budget
    assert rec["rows"]["/maze/agent"] == total if total <= budget else 0 < rec["rows"]["/maze/agent"] <= budget
    assert {"/maze/walls", "/maze/wall_lines", "/maze/optimal_path", "/maze/start_goal"} <= rec["static"]
    layout = mem.meta.env.layout
    assert layout.describe() in rec["text"]["/config"]


def test_layout_is_stored_in_the_run_and_read_back(gym_recordings):
    root, ids, memory = gym_recordings
    store = tirl_logging.open_store(root)
    for name, rid in ids.items():
        written, read = memory[name].meta.env.layout, store.maze(rid)["layout"]
        assert to_document(read) == to_document(written), name
        assert read.n_states == memory[name].meta.env.n_states
    frozen = store.maze(ids["frozen"])["layout"]
    assert frozen.kind == "grid" and frozen.shape == (8, 8) and (frozen.kinds == KIND_CODES["hole"]).sum() == 10
    taxi = store.maze(ids["taxi"])["layout"]
    assert taxi.kind == "factored" and taxi.shape == (5, 5) and [d for d, _ in taxi.dims] == ["passenger", "destination"]
    assert sorted(label for _, label in taxi.marks) == ["B", "G", "R", "Y"] and taxi.east.any()
    cliff = store.maze(ids["cliff"])["layout"]
    assert (cliff.kinds == KIND_CODES["cliff"]).sum() == 10
    grid = store.maze(ids["minigrid"])["layout"]
    assert grid.kind == "factored" and grid.shape == (5, 5) and "direction" in [d for d, _ in grid.dims]


def test_frozen_lake_recording_draws_the_holes_and_its_trust_maps_on_the_grid(gym_recordings):
    root, ids, memory = gym_recordings
    store = tirl_logging.open_store(root)
    path, layout = store.recording_path(ids["frozen"]), store.maze(ids["frozen"])["layout"]
    walls = _image(path, "/maze/walls")
    assert len(walls) == 1
    img = walls[0].reshape(8, 8, 4)
    holes = layout.kinds == KIND_CODES["hole"]
    assert (img[holes][:, :3] == rgb(CELL_KINDS["hole"][1])).all() and (img[holes][:, 3] == 255).all()
    assert (img[~holes][:, 3] == 0).all(), "free cells leave the trust map beneath visible"
    trust = _image(path, "/maze/trust/t0")
    assert len(trust) == len(memory["frozen"].episodes)
    assert all(t.size == 8 * 8 * 3 for t in trust)


def test_taxi_draws_its_taxi_cells_with_the_thin_walls(gym_recordings):
    root, ids, _ = gym_recordings
    path = tirl_logging.open_store(root).recording_path(ids["taxi"])
    trust = _image(path, "/maze/trust/t0")
    assert trust and all(t.size == 5 * 5 * 3 for t in trust), "500 states drawn on the 5x5 taxi grid"
    rec = read_recording(path)
    assert "/maze/marks" in rec["static"] and "mean over its states" in rec["text"]["/config"]
    h = _image(path, "/h/t0/values", "DepthImage:buffer")
    # 6 actions: tiles 2 rows x 3 columns of 5x5 float16 cells
    assert h and all(v.size == (2 * 5) * (3 * 5) * 2 for v in h)


def test_rerun_rrd_verify_accepts_every_env_recording(gym_recordings):
    root, ids, _ = gym_recordings
    store = tirl_logging.open_store(root)
    paths = [str(store.recording_path(rid)) for rid in ids.values()]
    env = dict(os.environ, CI="1")
    result = subprocess.run([str(RERUN), "rrd", "verify", *paths], capture_output=True, text=True, env=env,
                            timeout=180)
    assert result.returncode == 0, result.stderr[-2000:]


def test_a_malformed_layout_is_refused_with_its_place():
    with pytest.raises(ValueError, match="maze.json: layout: not a state layout"):
        from_document({"kind": "grid", "rows": 2, "cols": 2, "kinds": ["..", "."], "n_states": 4},
                      "maze.json: layout")


def _edited_store(root: Path, rid: str, tmp_path: Path, edit) -> tirl_logging.Store:
    """A copy of the store with run ``rid``'s maze.json edited by ``edit(doc)``."""
    import json
    import shutil
    copy = tmp_path / "runs"
    shutil.copytree(root, copy)
    path = next(copy.glob(f"*/{rid}/maze.json"))
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    return tirl_logging.open_store(copy)


def test_a_store_written_before_layouts_reads_its_grid_as_the_layout(gym_recordings, tmp_path):
    root, ids, _ = gym_recordings
    store = _edited_store(root, ids["frozen"], tmp_path, lambda doc: doc.pop("layout"))
    layout = store.maze(ids["frozen"])["layout"]
    assert layout.kind == "grid" and layout.shape == (8, 8) and layout.one_state_per_cell


def test_a_layout_that_does_not_fit_the_runs_grid_makes_the_run_corrupt(gym_recordings, tmp_path):
    root, ids, _ = gym_recordings

    def shrink(doc):
        doc["layout"].update(n_states=3, cell=[0, 1, 2])
    store = _edited_store(root, ids["frozen"], tmp_path, shrink)
    with pytest.raises(tirl_logging.StoreError, match="layout: 3 states"):
        store.maze(ids["frozen"])
