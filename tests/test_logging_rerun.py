"""The recording read back with Rerun's own reader, `rerun rrd verify`, and the step budget."""

from __future__ import annotations

import collections
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun.chunk as rc

import tirl_logging
from tirl_core.engine.runner import MemorySink, MultiSink, run, run_id_for
from tirl_logging.parquet_sink import to_float16
from tirl_logging.rerun_sink import h_mosaic, h_mosaic_half, trust_rgb, trust_rgb_frames, zone_boxes
from tirl_logging.rerun_steps import EpisodeSteps, StepSelection, ranges_text

from conftest import small_config

RERUN = Path(sys.executable).with_name("rerun")


def read_recording(path: Path) -> dict:
    reader = rc.RrdReader(path)
    rows, timelines, static, text = collections.Counter(), collections.defaultdict(set), set(), {}
    for chunk in reader.stream().to_chunks():
        if chunk.is_static:
            static.add(chunk.entity_path)
        else:
            rows[chunk.entity_path] += chunk.num_rows
            timelines[chunk.entity_path] |= set(chunk.timeline_names)
        if chunk.entity_path in ("/notes", "/config"):
            batch = chunk.to_record_batch()
            text[chunk.entity_path] = str(batch.column(batch.schema.names.index("TextDocument:text"))[0])
    return {"recordings": [(s.application_id, s.recording_id) for s in reader.recordings()],
            "blueprints": len(reader.blueprints()), "rows": rows, "timelines": timelines, "static": static,
            "text": text}


def test_recording_holds_the_expected_entities_timelines_and_counts(small_store):
    store = tirl_logging.open_store(small_store.root)
    for preset in ("exp2", "exp4", "none"):
        rid = small_store.by_preset[preset][0]
        mem = small_store.memory[rid]
        rec = read_recording(store.recording_path(rid))
        assert rec["recordings"] == [("tirl", rid)] and rec["blueprints"] == 1
        n_eps, n_steps, n_k = len(mem.episodes), mem.info["total_steps"], mem.meta.n_teachers
        rows, tls = rec["rows"], rec["timelines"]
        assert rows["/maze/agent"] == n_steps and tls["/maze/agent"] == {"step"}
        assert rows["/maze/trajectory"] == n_eps and tls["/maze/trajectory"] == {"episode", "step"}
        per_episode = ["/maze/value", "/curves/episode_length/steps", "/curves/episode_length/log10"]
        for k in range(n_k):
            per_episode += [f"/maze/trust/t{k}", f"/h/t{k}/values", f"/curves/instructions/t{k}",
                            f"/curves/feedback/t{k}", f"/curves/trust/t{k}"]
        for entity in per_episode:
            assert rows[entity] == n_eps, entity
            assert tls[entity] == {"episode", "step"}, entity
        statics = {"/config", "/notes", "/maze/walls", "/maze/wall_lines", "/maze/optimal_path", "/maze/start_goal"}
        statics |= {f"/maze/zones/t{k}" for k in range(n_k) if mem.meta.teachers.zone[k].any()}
        assert statics <= rec["static"]
        assert not any(e.startswith("/maze/zones/t") for e in rows)  # zones are static only
        assert rid in rec["text"]["/config"] and "Every step is recorded" in rec["text"]["/notes"]


def test_recording_draws_thin_walls_as_line_strips(small_store):
    """/maze/wall_lines holds the outer border and one strip per joined run of walls between cells,
    at the cell edges the store's maze.json names."""
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp3"][0]
    doc = store.maze(rid)
    assert doc["model"] == "thin" and not doc["walls"].any()
    strips = None
    for chunk in rc.RrdReader(store.recording_path(rid)).stream().to_chunks():
        if chunk.entity_path == "/maze/wall_lines" and chunk.is_static:
            batch = chunk.to_record_batch()
            names = [n for n in batch.schema.names if n.endswith(":strips")]
            if names:
                strips = batch.column(names[0])[0].as_py()
    assert strips is not None, "no wall lines in the recording"
    n = doc["size"]
    assert strips[0] == [[0, 0], [n, 0], [n, n], [0, n], [0, 0]]
    drawn = sorted(tuple(map(int, (a[0], a[1], b[0], b[1]))) for a, b in strips[1:])
    assert drawn == sorted(map(tuple, doc["wall_segments"].tolist()))
    # every drawn segment lies on a wall of the maze: vertical ones on east walls, horizontal on south walls
    for x0, y0, x1, y1 in drawn:
        if x0 == x1:
            assert doc["east"][y0:y1, x0 - 1].all()
        else:
            assert doc["south"][y0 - 1, x0:x1].all()


def test_rerun_rrd_verify_passes(small_store):
    store = tirl_logging.open_store(small_store.root)
    paths = [str(store.recording_path(small_store.by_preset[p][0])) for p in ("exp1", "exp4", "none")]
    env = dict(os.environ, CI="1")  # no analytics prompt or network call
    result = subprocess.run([str(RERUN), "rrd", "verify", *paths], capture_output=True, text=True, env=env,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def _replay_selection(mem, budget: int) -> StepSelection:
    """The documented rule replayed on the true episode lengths."""
    sel = StepSelection(budget)
    for e in mem.episodes:
        kept = min(e.length, max(1, budget // 2))
        sel.add(EpisodeSteps(e.episode, e.steps_total - e.length, np.zeros(kept, np.int32),
                             np.zeros(kept, np.int8), 0, e.length))
    return sel


def test_a_run_over_the_budgets_keeps_documented_selections(tmp_path):
    """Trajectories (step_budget) and per-step agent points (agent_budget) each keep the first
    episodes within half their budget and the last ones in the rest; maps and curves every episode."""
    cfg = small_config("none", seed=21)
    mem = MemorySink()
    budget, agent_budget = 2000, 600
    run(cfg, MultiSink(mem, tirl_logging.make_run_sink(tmp_path, parquet=False, rerun_options={
        "step_budget": budget, "agent_budget": agent_budget})))
    rid = run_id_for(cfg)
    store = tirl_logging.open_store(tmp_path)
    rec = read_recording(store.recording_path(rid))
    assert sum(e.length for e in mem.episodes) > budget
    traj, agent = _replay_selection(mem, budget), _replay_selection(mem, agent_budget)
    for sel in (traj, agent):
        kept = sel.kept_episodes()
        assert kept[0] == 0 and kept[-1] == mem.episodes[-1].episode
    assert rec["rows"]["/maze/agent"] == agent.head_steps + agent.tail_steps <= agent_budget
    assert rec["rows"]["/maze/trajectory"] == len(traj.kept_episodes())
    assert rec["rows"]["/maze/value"] == len(mem.episodes)  # per-episode data: every episode
    notes = rec["text"]["/notes"]
    assert "exceeds the recording budget of 2,000 steps" in notes and "budget of 600 steps" in notes
    assert f"episodes with step data: {ranges_text(traj.kept_episodes())}" in notes
    assert f"episodes with step data: {ranges_text(agent.kept_episodes())}" in notes
    summary = store.manifest(rid)["writers"]["rerun"]
    assert summary["step_episodes"] == ranges_text(traj.kept_episodes())
    assert summary["agent_episodes"] == ranges_text(agent.kept_episodes())
    assert summary["agent_rows"] == rec["rows"]["/maze/agent"]


def test_trust_images_are_the_stored_maps_on_the_dashboard_scale(small_store):
    """Every episode's trust image in the recording is the maps table's trust of that episode coloured
    by ``trust_rgb`` (the dashboard's scale), with the cells the stored steps never reached by then grey."""
    import polars as pl

    from tirl_logging.rerun_sink import trust_rgb
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp3"][0]
    meta = small_store.memory[rid].meta
    n = meta.env.maze.size
    chunks = [c for c in rc.RrdReader(store.recording_path(rid)).stream().to_chunks()
              if c.entity_path == "/maze/trust/t0" and not c.is_static]
    table = pa.Table.from_batches([c.to_record_batch() for c in chunks])
    order = np.argsort(table.column("episode").to_numpy())
    buffers = table.column("Image:buffer").combine_chunks().flatten().flatten().to_numpy()
    images = buffers.reshape(-1, n, n, 3)[order]
    episodes, frames = store.trust_maps(rid, 0)
    assert len(images) == len(episodes) > 1
    steps = store.steps(rid).select("episode", "state", "next_state").collect()
    first = (pl.concat([steps.select("episode", cell="state"), steps.select("episode", cell="next_state")])
             .group_by("cell").agg(pl.col("episode").min()))
    first_episode = np.full(n * n, np.iinfo(np.int64).max)
    first_episode[first["cell"].to_numpy()] = first["episode"].to_numpy()
    visited = (first_episode[None, :] <= np.asarray(episodes)[:, None]).reshape(-1, n, n)
    want = trust_rgb(frames.reshape(-1, n, n), visited, meta.env.maze.walls)
    # float16 storage against the engine's float64: at most one level of a colour channel apart
    assert np.abs(want.astype(int) - images.astype(int)).max() <= 1
    assert (visited.sum(axis=(1, 2))[0] < visited.sum(axis=(1, 2))[-1])   # grey cells give way as it explores


def test_agent_positions_follow_the_steps(small_store):
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp3"][0]
    mem = small_store.memory[rid]
    reader = rc.RrdReader(store.recording_path(rid))
    chunks = [c for c in reader.stream().to_chunks() if c.entity_path == "/maze/agent" and not c.is_static]
    table = pa.Table.from_batches([c.to_record_batch() for c in chunks])
    steps = table.column("step").to_numpy()
    order = np.argsort(steps)
    # one point per row: list<fixed_size_list<float32, 2>> flattened twice
    pos = table.column("Points2D:positions").combine_chunks().flatten().flatten().to_numpy().reshape(-1, 2)[order]
    n = mem.meta.env.maze.size
    state = mem.steps["state"]
    assert np.array_equal(steps[order], mem.steps["global_step"])
    assert np.array_equal(pos[:, 0], state % n + 0.5) and np.array_equal(pos[:, 1], state // n + 0.5)
    classes = table.column("Points2D:class_ids").combine_chunks().flatten().to_numpy()[order]
    assert np.array_equal(classes.astype(np.int64), mem.steps["chooser"].astype(np.int64) + 1)


def test_trajectories_are_the_steps_path_without_the_bumps(small_store):
    """Each episode's line strip is its states then the goal, as cell centres, with no point where
    the agent stayed put (a bump draws nothing): the same line with fewer points."""
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp3"][0]
    mem = small_store.memory[rid]
    n = mem.meta.env.maze.size
    chunks = [c for c in rc.RrdReader(store.recording_path(rid)).stream().to_chunks()
              if c.entity_path == "/maze/trajectory" and not c.is_static]
    table = pa.Table.from_batches([c.to_record_batch() for c in chunks])
    strips = dict(zip(table.column("episode").to_pylist(),
                      (strip[0] for strip in table.column("LineStrips2D:strips").to_pylist())))
    episode, state, next_state = (mem.steps[name] for name in ("episode", "state", "next_state"))
    assert sorted(strips) == sorted(set(episode.tolist()))
    bumps = 0
    for e, strip in strips.items():
        path = np.append(state[episode == e], next_state[episode == e][-1])
        moved = np.append(True, path[1:] != path[:-1])
        bumps += int((~moved).sum())
        want = np.stack([path[moved] % n + 0.5, path[moved] // n + 0.5], axis=1)
        np.testing.assert_array_equal(np.asarray(strip, dtype=np.float64), want)
    assert bumps > 0, "the run never bumped into a wall: nothing was left out"


def test_step_selection_rule():
    sel = StepSelection(100)

    def ep(e, n):
        return EpisodeSteps(e, 0, np.zeros(min(n, 50), np.int32), np.zeros(min(n, 50), np.int8), 0, n)
    assert sel.add(ep(0, 80)) is not None           # episode 0 always, cut to half the budget
    assert sel.add(ep(1, 10)) is None                # the head is full: tail
    for e, n in ((2, 30), (3, 30), (4, 20)):
        sel.add(ep(e, n))
    assert sel.kept_episodes() == [0, 3, 4] and sel.dropped == [1, 2] and sel.cut == [0] == sel.cut_kept()
    assert sel.head_steps + sel.tail_steps <= 100
    small = StepSelection(1000)
    for e in range(10):
        small.add(ep(e, 30))
    assert small.kept_episodes() == list(range(10)) and not small.dropped
    assert ranges_text([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8" and ranges_text([]) == "none"


def test_h_mosaic_puts_each_action_in_its_quadrant():
    n = 3
    h = np.arange(n * n * 4, dtype=np.float32).reshape(1, n * n, 4)
    img = h_mosaic(h, n)[0]
    grid = h[0].reshape(n, n, 4)
    assert np.array_equal(img[:n, :n], grid[..., 0]) and np.array_equal(img[:n, n:], grid[..., 1])
    assert np.array_equal(img[n:, :n], grid[..., 2]) and np.array_equal(img[n:, n:], grid[..., 3])


def test_h_mosaic_in_float16_is_the_float32_mosaic_converted():
    """The recording converts H before tiling it (half the bytes to move): the same bits, NaN as 0."""
    from tirl_core.spec.state_layout import grid_layout
    rng = np.random.default_rng(3)
    layout = grid_layout(np.zeros((5, 7), np.uint8))
    for n_actions in (4, 3, 6):
        h = (rng.standard_normal((4, 35, n_actions)) * 10.0 ** rng.integers(-7, 5, (4, 35, n_actions))).astype(np.float32)
        h[0, :3, 0] = [np.nan, np.inf, -np.inf]
        with np.errstate(over="ignore"):   # nan_to_num's float64 max is inf in float32
            want = to_float16(np.asarray(h_mosaic(h, layout), dtype=np.float32)).view(np.uint16)
        assert np.array_equal(h_mosaic_half(h, layout).view(np.uint16), want)


def test_trust_colours_of_successive_frames_equal_each_frame_coloured_alone():
    """The recording colours only the cells that changed since the frame before and carries the rest."""
    rng = np.random.default_rng(4)
    frames = np.repeat(rng.random((6, 9, 9)), 3, axis=0)
    frames[rng.random(frames.shape) < 0.1] = rng.random() * 1.4 - 0.2
    frames[4, 2, 2], frames[7, 1, 1] = np.nan, 1.0
    visited = np.maximum.accumulate(rng.random(frames.shape) < 0.2, axis=0)
    walls = rng.random((9, 9)) < 0.15
    assert np.array_equal(trust_rgb_frames(frames, visited, walls), trust_rgb(frames, visited, walls))
    assert np.array_equal(trust_rgb_frames(frames[:1], visited[:1], walls), trust_rgb(frames[:1], visited[:1], walls))


def test_zone_boxes_square_and_masks():
    mins, sizes = zone_boxes([{"kind": "square", "row": 2, "col": 3, "edge": 4}], np.zeros((8, 8), bool))
    assert mins.tolist() == [[3, 2]] and sizes.tolist() == [[4, 4]]
    mask = np.zeros((4, 4), bool)
    mask[1, 0:3] = True
    mask[2, 3] = True
    mins, sizes = zone_boxes([{"kind": "mask", "cells": []}], mask)
    assert mins.tolist() == [[0, 1], [3, 2]] and sizes.tolist() == [[3, 1], [1, 1]]


def test_the_default_blueprint_lays_out_maze_h_curves_and_text(small_store):
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp4"][0]
    reader = rc.RrdReader(store.recording_path(rid))
    views, queries, timeline = {}, {}, None
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        row = {name: batch.column(name)[0].as_py() for name in batch.schema.names}
        if "ViewBlueprint:space_origin" in row:
            views[row["ViewBlueprint:display_name"][0]] = row["ViewBlueprint:space_origin"][0]
        if "ViewContents:query" in row:
            queries[chunk.entity_path.rsplit("/", 1)[0]] = row["ViewContents:query"]
        if "TimePanelBlueprint:timeline" in row:
            timeline = row["TimePanelBlueprint:timeline"][0]
    assert timeline == "episode"
    assert views["maze · trust in teacher A"] == "/maze" and views["maze · trust in teacher B"] == "/maze"
    assert views["H · teacher B (quadrant per action)"] == "/h/t1"
    assert {views[v] for v in ("episode length", "instructions", "feedback", "mean trust in / out of zone")} == {
        "/curves/episode_length", "/curves/instructions", "/curves/feedback", "/curves/trust"}
    assert views["config"] == "/config" and views["notes"] == "/notes"
    assert ["+ /maze/**", "- /maze/trust/**", "+ /maze/trust/t1", "- /maze/value"] in queries.values()
