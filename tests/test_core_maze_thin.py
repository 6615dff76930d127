"""The thin-wall maze (every cell a state, walls between cells): hand-drawn distances and paths, the
generator, the text and .npy formats, zone detours, the store's maze document, file-maze identity,
the trapped guard, and the behaviour the maze issue is about (trust falls in a corridor zone)."""

from __future__ import annotations

import numpy as np
import pytest

import tirl_logging
from tirl_core.spec.config import MazeConfig, load_config
from tirl_core.spec.text import ConfigError
from tirl_core.env.maze import Maze
from tirl_core.spec.maze_file import MazeError
from tirl_core.spec.records import DOWN, LEFT, RIGHT, UP
from tirl_core.env.maze_generators import build_maze
from tirl_core.env.maze_generators import generate_thin_dfs
from tirl_core.engine.runner import MemorySink, run, run_id_for
from tirl_core.env import maze_formats

# A 3x3 tree maze, drawn by hand. Its graph: (0,0)-(0,1)-(1,1)-(1,0)-(2,0)-(2,1)-(2,2)-(1,2)-(0,2).
# Distances to G worked out by hand:   6 5 2 / 3 4 1 / 2 1 0
TREE = """\
+--+--+--+
|S    |  |
+--+  +  +
|     |  |
+  +--+  +
|      G |
+--+--+--+
"""
TREE_DIST = [[6, 5, 2], [3, 4, 1], [2, 1, 0]]
TREE_PATH = [(0, 0), (0, 1), (1, 1), (1, 0), (2, 0), (2, 1), (2, 2)]
# The same maze with the wall between (0, 1) and (0, 2) knocked down: a loop, a 4-move route.
LOOP = TREE.replace("|S    |  |", "|S       |")
LOOP_DIST = [[4, 3, 2], [3, 4, 1], [2, 1, 0]]


def test_hand_drawn_tree_distances_path_and_moves():
    maze = maze_formats.maze_from_text(TREE)
    assert maze.model == "thin" and maze.size == 3 and not maze.walls.any()
    assert maze.distance.tolist() == TREE_DIST
    assert maze.optimal_path() == TREE_PATH
    nxt = maze.transitions()
    assert nxt[0].tolist() == [0, 1, 0, 0]        # up: border, right: open, down: wall below, left: border
    assert nxt[4, UP] == 1 and nxt[4, RIGHT] == 4 and nxt[4, DOWN] == 4 and nxt[4, LEFT] == 3
    assert maze.optimal_actions()[4].tolist() == [False, False, False, True]   # from (1,1) go left


def test_text_round_trip_is_exact_and_the_path_reads_back():
    maze = maze_formats.maze_from_text(TREE)
    assert maze_formats.maze_to_text(maze) == TREE
    drawn = maze_formats.maze_to_text(maze, path=maze.optimal_path())
    assert drawn.splitlines()[1] == "|S   *|  |"
    again = maze_formats.maze_from_text(drawn)
    np.testing.assert_array_equal(again.transitions(), maze.transitions())


def test_render_marks_the_zone_on_and_off_the_path():
    maze = maze_formats.maze_from_text(TREE)
    zone = np.zeros((3, 3), dtype=bool)
    zone[1, :] = True
    lines = maze_formats.render(maze, zones=zone).splitlines()
    assert lines[3] == "| Z  Z| z|"          # (1,0) and (1,1) on the path, (1,2) off it


def test_loop_gives_a_shorter_route_and_a_zone_detour():
    maze = maze_formats.maze_from_text(LOOP)
    assert maze.distance.tolist() == LOOP_DIST
    assert maze.optimal_path() == [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2)]
    zone = np.zeros((3, 3), dtype=bool)
    zone[0, 2] = True                             # avoiding it: the tree's 6-move route
    assert maze.zone_report(zone) == {"path_cells": 1, "cells": 1, "optimal_length": 4,
                                      "avoiding_length": 6, "detour_cost": 2}
    zone[1, 0] = True                             # now no route avoids the zone
    assert maze.zone_report(zone)["detour_cost"] is None
    assert maze_formats.maze_from_text(TREE).zone_report(zone)["path_cells"] == 1


@pytest.mark.parametrize("size", [2, 5, 8, 13])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_thin_dfs_is_a_spanning_tree_then_loops(size, seed):
    east, south = generate_thin_dfs(size, 0.0, np.random.default_rng(seed))
    open_edges = int((~east[:, :-1]).sum() + (~south[:-1, :]).sum())
    assert open_edges == size * size - 1, "a perfect maze is a spanning tree of all cells"
    maze = Maze(np.zeros((size, size), dtype=bool), (0, 0), (size - 1, size - 1), east=east, south=south)
    assert (maze.distance >= 0).all(), "every cell reaches the goal"
    loops = 0.3
    e2, s2 = generate_thin_dfs(size, loops, np.random.default_rng(seed))
    extra = int((~e2[:, :-1]).sum() + (~s2[:-1, :]).sum()) - (size * size - 1)
    assert extra == round(loops * (size - 1) ** 2), "each knocked-down wall closes one cycle"


def test_a_maze_built_again_is_its_own_copy():
    # the walk is made once per process and seed: a maze edited in place never reaches the next one
    first = build_maze(MazeConfig(size=9, loops=0.2, seed=11))
    walk = generate_thin_dfs(9, 0.2, np.random.default_rng(11))
    np.testing.assert_array_equal(first.east[:, :-1], walk[0][:, :-1])
    first.east[:, :-1] = ~first.east[:, :-1]
    first.south[:] = False
    again = build_maze(MazeConfig(size=9, loops=0.2, seed=11))
    np.testing.assert_array_equal(again.east[:, :-1], walk[0][:, :-1])
    np.testing.assert_array_equal(again.south[:-1], walk[1][:-1])


def test_thin_dfs_is_seeded_and_the_default_maze():
    a, b, c = (build_maze(MazeConfig(size=11, seed=s)) for s in (3, 3, 4))
    assert a.model == "thin" and not a.walls.any()
    np.testing.assert_array_equal(a.transitions(), b.transitions())
    assert not np.array_equal(a.transitions(), c.transitions())
    for preset in ("exp1", "exp2", "exp3", "exp4", "none"):
        cfg = load_config(preset)
        assert (cfg.maze.model, cfg.maze.generator, cfg.maze.loops, cfg.maze.size) == ("thin", "dfs", 0.1, 60)


def test_walls_generator_needs_the_cell_model():
    with pytest.raises(ConfigError, match="model='cells'"):
        load_config("exp3", sets=["maze.generator=walls"])
    assert build_maze(MazeConfig(size=9, model="cells", generator="walls")).model == "cells"


@pytest.mark.parametrize("text, words", [
    (TREE.replace("|S    |  |", " S    |  |"), "border must be closed"),
    (TREE.replace("+--+  +  +", "+--+ -+  +"), "wall segment"),
    (TREE.replace("+--+  +  +", "+--+  +  "), "line 3 is not 10"),
    (TREE.replace("|     |  |", "|S    |  |"), "exactly one 'S'"),
    (TREE.replace("|     |  |", "| x   |  |"), "unknown cell content"),
    ("+--+--+\n|S |  |\n+--+--+\n|  | G|\n+--+--+\n", "unreachable"),
    ("+--+--+--+\n|S       |\n+--+--+--+\n", "needs 7 lines"),
])
def test_malformed_thin_text_is_one_line(text, words, tmp_path):
    with pytest.raises(MazeError, match=words) as exc:
        maze_formats.maze_from_text(text)
    assert "\n" not in str(exc.value)
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(MazeError) as exc:
        maze_formats.load(path)
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def test_npy_holds_next_state_and_round_trips(tmp_path):
    maze = build_maze(MazeConfig(size=7, seed=5))
    maze_formats.save(maze, tmp_path / "m.npy")
    arr = np.load(tmp_path / "m.npy")
    assert arr.shape == (49, 4) and arr.dtype == np.int32
    np.testing.assert_array_equal(arr, maze.transitions())
    back = maze_formats.load(tmp_path / "m.npy")
    np.testing.assert_array_equal(back.east, maze.east)
    np.testing.assert_array_equal(back.south, maze.south)
    broken = arr.copy()
    broken[0, RIGHT] = 0 if arr[0, RIGHT] == 1 else 1      # a one-way door
    np.save(tmp_path / "oneway.npy", broken)
    with pytest.raises(MazeError, match="not symmetric"):
        maze_formats.load(tmp_path / "oneway.npy")
    broken = arr.copy()
    broken[0, DOWN] = 20                                    # a jump across the maze
    np.save(tmp_path / "jump.npy", broken)
    with pytest.raises(MazeError, match="neither the cell nor its neighbour"):
        maze_formats.load(tmp_path / "jump.npy")
    assert LEFT == 3


def test_file_maze_limits_size_and_identity(tmp_path):
    big = tmp_path / "big.txt"
    big.write_text("S" + "." * 1499 + "\n" + ("." * 1500 + "\n") * 1498 + "." * 1499 + "G\n")
    with pytest.raises(MazeError, match="larger than the largest maze"):
        maze_formats.load(big)
    path = tmp_path / "m.txt"
    path.write_text(TREE)
    sets = ["maze.generator=file", f"maze.file={path}"]
    cfg = load_config("exp3", sets=sets + ["teachers.0.zones.0.edge=1"])
    assert cfg.maze.size == 3, "the file, not the preset, says how large the maze is"
    first = run_id_for(cfg)
    assert run_id_for(load_config("exp3", sets=sets + ["teachers.0.zones.0.edge=1"])) == first
    path.write_text(LOOP)                                   # same path, new content: a new run
    assert run_id_for(load_config("exp3", sets=sets + ["teachers.0.zones.0.edge=1"])) != first


def test_store_maze_document_round_trips_thin_walls(tmp_path):
    cfg = load_config("exp3", sets=["maze.size=9", "teachers.0.zones.0.edge=3", "train.max_episodes=3"], seed=1)
    mem = MemorySink()
    from tirl_core.engine.runner import MultiSink
    run(cfg, MultiSink(mem, tirl_logging.make_run_sink(tmp_path, rerun=False)))
    doc = tirl_logging.open_store(tmp_path).maze(run_id_for(cfg))
    maze = mem.meta.env.maze
    assert doc["model"] == "thin"
    np.testing.assert_array_equal(doc["east"], maze.east)
    np.testing.assert_array_equal(doc["south"], maze.south)
    np.testing.assert_array_equal(doc["optimal_actions"], maze.optimal_actions().reshape(9, 9, 4))
    assert doc["teachers"][0]["zone_report"] == maze.zone_report(mem.meta.teachers.zone[0])


def test_wall_segments_join_collinear_walls():
    from tirl_logging.layout import wall_segments
    maze = maze_formats.maze_from_text(TREE)
    # east walls of (0,1) and (1,1) join into x=2 from y=0 to 2; south walls of (0,0) and (1,1).
    assert sorted(map(tuple, wall_segments(maze.east, maze.south).tolist())) == [
        (0, 1, 1, 1), (1, 2, 2, 2), (2, 0, 2, 2)]


def test_trapped_guard_stops_after_consecutive_cut_episodes():
    # A 1x cut (size^2 = 100 steps) on a 10x10 maze with no teacher: early episodes are cut.
    cfg = load_config("none", sets=["maze.size=10", "train.step_cut_factor=1", "train.stop_after_cut_episodes=3"],
                      seed=0)
    mem = MemorySink()
    result = run(cfg, mem)
    assert result.status == "trapped" and mem.info["episodes"] == result.episodes
    reached = [e.reached_goal for e in mem.episodes]
    assert reached[-3:] == [False, False, False], "stopped on the third cut episode in a row"
    assert all(any(reached[i:i + 3]) for i in range(len(reached) - 3)), "no earlier run of three cuts"
    free = run(load_config("none", sets=["maze.size=10", "train.step_cut_factor=1", "train.max_episodes=40"], seed=0))
    assert free.status != "trapped"


@pytest.mark.parametrize("seed", [0, 1])
def test_trust_falls_in_a_corridor_zone_at_full_sparsity_and_the_run_converges(seed):
    """The maze issue's behaviour: on a perfect thin-wall maze (corridors: a wrong instruction can
    only mean 'go back' or 'bump'), with a teacher wrong in a 4x4 zone on the optimal path at every
    step, the agent converges and distrusts the teacher on the zone cells it still crosses."""
    cfg = load_config("exp3", sets=["maze.size=10", "maze.loops=0", "teachers.0.zones.0.edge=4"],
                      sparsity=1.0, seed=seed)
    mem = MemorySink()
    result = run(cfg, mem)
    assert result.status == "converged"
    maze, zone = mem.meta.env.maze, mem.meta.teachers.zone[0]
    exits = (maze.transitions()[zone] != np.flatnonzero(zone)[:, None]).sum(axis=1)
    assert (exits <= 2).mean() >= 0.75, "the zone is a corridor"
    steps = mem.steps
    last = steps["state"][steps["episode"] == mem.episodes[-1].episode]
    crossed = np.unique(last[zone[last]])
    assert len(crossed) >= 3
    trust = mem.episodes[-1].trust[0]
    assert (trust[crossed] < cfg.agent.trust_threshold).all(), trust[crossed]
