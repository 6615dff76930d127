"""Maze: BFS distances, optimal actions and path on hand-drawn mazes, generators, I/O, errors."""

from __future__ import annotations

import numpy as np
import pytest
from core_support import free_graph

from tirl_core.spec.config import MazeConfig
from tirl_core.env.maze import Maze
from tirl_core.spec.maze_file import MazeError
from tirl_core.spec.records import DOWN, LEFT, RIGHT, UP
from tirl_core.env.maze_generators import build_maze
from tirl_core.env.maze_generators import generate_dfs
from tirl_core.env import maze_formats

# A tree (perfect) maze drawn by hand. Distances to G worked out by hand, -1 on walls:
#   S . . # .        8  7  6 -1  4
#   # # . # .       -1 -1  5 -1  3
#   . . . # .        6  5  4 -1  2
#   . # . . .        7 -1  3  2  1
#   . # . # G        8 -1  4 -1  0
TREE = """\
S..#.
##.#.
...#.
.#...
.#.#G
"""
TREE_DIST = np.array([
    [8, 7, 6, -1, 4],
    [-1, -1, 5, -1, 3],
    [6, 5, 4, -1, 2],
    [7, -1, 3, 2, 1],
    [8, -1, 4, -1, 0],
])
TREE_PATH = [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (3, 2), (3, 3), (3, 4), (4, 4)]

# A ring: two disjoint shortest routes of 6 moves from S to G (one cycle).
#   S . . .        6 5 4 3
#   . # # .        5 . . 2
#   . # # .        4 . . 1
#   . . . G        3 2 1 0
RING = "S...\n.##.\n.##.\n...G\n"
RING_DIST = np.array([[6, 5, 4, 3], [5, -1, -1, 2], [4, -1, -1, 1], [3, 2, 1, 0]])


def test_bfs_distances_on_hand_drawn_tree():
    maze = maze_formats.maze_from_text(TREE)
    assert maze.size == 5 and maze.start == (0, 0) and maze.goal == (4, 4)
    np.testing.assert_array_equal(maze.distance, TREE_DIST)


def test_optimal_path_on_hand_drawn_tree():
    maze = maze_formats.maze_from_text(TREE)
    assert maze.optimal_path() == TREE_PATH
    assert len(maze.optimal_path()) - 1 == TREE_DIST[0, 0]


def test_bfs_distances_on_ring():
    np.testing.assert_array_equal(maze_formats.maze_from_text(RING).distance, RING_DIST)


def test_optimal_actions_at_a_junction():
    maze = maze_formats.maze_from_text(RING)
    opt = maze.optimal_actions()
    # At S both right (to distance 5) and down (to distance 5) are optimal, up/left bump the border.
    assert opt[maze.state(0, 0)].tolist() == [False, True, True, False]
    # (0, 3): only down; (3, 0): only right; the goal has no optimal action.
    assert np.flatnonzero(opt[maze.state(0, 3)]).tolist() == [DOWN]
    assert np.flatnonzero(opt[maze.state(3, 0)]).tolist() == [RIGHT]
    assert not opt[maze.goal_state].any()
    # Walls have no optimal action either.
    assert not opt[maze.state(1, 1)].any()
    # Ties are broken by action order (up, right, down, left): the path goes right first.
    assert maze_formats.maze_from_text(RING).optimal_path() == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 3), (2, 3), (3, 3)]


def test_optimal_actions_in_tree():
    maze = maze_formats.maze_from_text(TREE)
    opt = maze.optimal_actions()
    assert np.flatnonzero(opt[maze.state(2, 2)]).tolist() == [DOWN]      # junction of 4 ways: only down
    assert np.flatnonzero(opt[maze.state(2, 0)]).tolist() == [RIGHT]
    assert np.flatnonzero(opt[maze.state(0, 4)]).tolist() == [DOWN]      # dead end top-right
    assert np.flatnonzero(opt[maze.state(4, 0)]).tolist() == [UP]
    assert np.flatnonzero(opt[maze.state(3, 3)]).tolist() == [RIGHT]
    assert np.flatnonzero(opt[maze.state(0, 2)]).tolist() == [DOWN]
    assert opt[maze.state(4, 2)].tolist() == [True, False, False, False]
    assert np.flatnonzero(opt[maze.state(2, 1)]).tolist() == [RIGHT]
    assert LEFT not in np.flatnonzero(opt[maze.state(0, 1)]).tolist()


def test_transitions_blocked_moves_stay():
    maze = maze_formats.maze_from_text(TREE)
    nxt = maze.transitions()
    s = maze.state(0, 0)
    assert nxt[s].tolist() == [s, maze.state(0, 1), s, s]     # up: border, down: wall, left: border
    s = maze.state(2, 2)
    assert nxt[s].tolist() == [maze.state(1, 2), s, maze.state(3, 2), maze.state(2, 1)]


def test_render_marks_path_and_zone():
    maze = maze_formats.maze_from_text(RING)
    zone = np.zeros((4, 4), dtype=bool)
    zone[0:2, 2:4] = True
    assert maze_formats.render(maze, zones=zone) == "S*ZZ\n.##Z\n.##*\n...G\n"
    assert maze_formats.render(maze, show_path=False) == RING


def test_tree_and_ring_graph_counts():
    # The hand-drawn tree: 17 free cells, 16 edges (edges = nodes - 1); the ring: 12 and 12.
    assert free_graph(maze_formats.maze_from_text(TREE).walls) == (17, 16)
    assert free_graph(maze_formats.maze_from_text(RING).walls) == (12, 12)


def test_open_maze_distance_is_manhattan():
    maze = build_maze(MazeConfig(size=7, generator="open"))
    rows, cols = np.indices((7, 7))
    np.testing.assert_array_equal(maze.distance, (6 - rows) + (6 - cols))
    assert len(maze.optimal_path()) == 13
    assert not maze.walls.any()


# ----------------------------------------------------------------------------- generators

GEN_SIZES = [5, 8, 11, 14]
GEN_SEEDS = [0, 1, 2, 3]


@pytest.mark.parametrize("model, generator", [("thin", "dfs"), ("thin", "open"), ("cells", "dfs"),
                                              ("cells", "walls"), ("cells", "open")])
@pytest.mark.parametrize("size", GEN_SIZES)
@pytest.mark.parametrize("seed", GEN_SEEDS)
def test_generator_every_free_cell_reaches_goal(model, generator, size, seed):
    maze = build_maze(MazeConfig(size=size, model=model, generator=generator, seed=seed, loops=0.1, wall_ratio=0.3))
    assert maze.start == (0, 0) and maze.goal == (size - 1, size - 1)
    free = ~maze.walls
    assert free[0, 0] and free[size - 1, size - 1]
    assert (maze.distance[free] >= 0).all(), "a free cell cannot reach the goal"
    assert (maze.distance[maze.walls] == -1).all()
    # The optimal path is a chain of free neighbours ending at the goal.
    path = maze.optimal_path()
    assert path[0] == (0, 0) and path[-1] == maze.goal
    assert all(abs(r1 - r2) + abs(c1 - c2) == 1 for (r1, c1), (r2, c2) in zip(path, path[1:]))
    assert all(free[c] for c in path)


@pytest.mark.parametrize("size", GEN_SIZES + [15])
@pytest.mark.parametrize("seed", GEN_SEEDS)
def test_dfs_without_loops_is_perfect(size, seed):
    walls = generate_dfs(size, 0.0, np.random.default_rng(seed))
    nodes, edges = free_graph(walls)
    assert edges == nodes - 1, "a perfect maze is a tree"
    # Rooms on the even lattice, all joined: m*m rooms + (m*m - 1) passages (+2 corner cells if even).
    m = (size - 1) // 2 + 1 if size % 2 else (size - 2) // 2 + 1
    assert nodes == 2 * m * m - 1 + (0 if size % 2 else 2)


@pytest.mark.parametrize("size, loops, extra_cycles", [
    # size 11: 6x6 rooms, 2*6*5 = 60 walls between rooms, 35 carved by the tree, 25 left;
    # round(0.2 * 25) = 5 knocked down -> 5 independent cycles.
    (11, 0.2, 5),
    # size 12 (even) uses the same 6x6 lattice as 11.
    (12, 0.2, 5),
    # size 15: 8x8 rooms, 2*8*7 = 112 walls, 63 carved, 49 left; round(0.2 * 49) = round(9.8) = 10.
    (15, 0.2, 10),
    # every remaining wall knocked down: 25 cycles on the 6x6 lattice.
    (11, 1.0, 25),
])
@pytest.mark.parametrize("seed", [0, 7])
def test_dfs_loops_create_alternative_routes(size, loops, extra_cycles, seed):
    walls = generate_dfs(size, loops, np.random.default_rng(seed))
    nodes, edges = free_graph(walls)
    assert edges - nodes + 1 == extra_cycles


def test_default_loops_give_a_second_route_around_the_path():
    # With loops the maze is not a tree, so some path cell can be blocked and the goal stays reachable.
    from tirl_core.env.maze import bfs_distance
    maze = build_maze(MazeConfig(size=15, model="cells", loops=0.2, seed=0))
    detours = 0
    for cell in maze.optimal_path()[1:-1]:
        walls = maze.walls.copy()
        walls[cell] = True
        detours += bfs_distance(walls, maze.goal)[maze.start] > 0
    assert detours > 0
    perfect = build_maze(MazeConfig(size=15, model="cells", loops=0.0, seed=0))
    for cell in perfect.optimal_path()[1:-1]:
        walls = perfect.walls.copy()
        walls[cell] = True
        assert bfs_distance(walls, perfect.goal)[perfect.start] == -1


def test_generators_are_seeded():
    a = build_maze(MazeConfig(size=11, model="cells", seed=3))
    b = build_maze(MazeConfig(size=11, model="cells", seed=3))
    c = build_maze(MazeConfig(size=11, model="cells", seed=4))
    np.testing.assert_array_equal(a.walls, b.walls)
    assert not np.array_equal(a.walls, c.walls)
    w1 = build_maze(MazeConfig(size=11, model="cells", generator="walls", seed=3)).walls
    w2 = build_maze(MazeConfig(size=11, model="cells", generator="walls", seed=4)).walls
    assert not np.array_equal(w1, w2)


@pytest.mark.parametrize("seed", [0, 1])
def test_walls_generator_on_the_default_maze_size(seed):
    # 60x60 at the default ratio 0.25: ~10 isolated free cells per sample, so a pocket-free sample
    # (what the generator first looks for) practically never comes; the maze must still be built.
    maze = build_maze(MazeConfig(size=60, model="cells", generator="walls", seed=seed))
    free = ~maze.walls
    assert (maze.distance[free] >= 0).all()
    # Sealing pockets adds a few walls: 0.25 +- 5 sigma (0.036) plus well under 1 % of cells.
    assert 0.21 < maze.walls.mean() < 0.30


def test_walls_generator_impossible_ratio_raises():
    with pytest.raises(MazeError, match="wall_ratio"):
        from tirl_core.env.maze_generators import generate_walls
        generate_walls(9, 0.89, np.random.default_rng(0), max_tries=20)


# ----------------------------------------------------------------------------- I/O

def _same(a: Maze, b: Maze) -> None:
    np.testing.assert_array_equal(a.walls, b.walls)
    np.testing.assert_array_equal(a.east, b.east)
    np.testing.assert_array_equal(a.south, b.south)
    np.testing.assert_array_equal(a.transitions(), b.transitions())
    assert (a.start, a.goal) == (b.start, b.goal)


def test_text_round_trip():
    maze = maze_formats.maze_from_text(TREE)
    assert maze_formats.maze_to_text(maze) == TREE
    _same(maze_formats.maze_from_text(maze_formats.maze_to_text(maze)), maze)
    # With the path drawn ('*' is read back as free).
    drawn = maze_formats.maze_to_text(maze, path=maze.optimal_path())
    assert drawn.splitlines()[0] == "S**#."
    _same(maze_formats.maze_from_text(drawn), maze)


@pytest.mark.parametrize("suffix", [".txt", ".npy"])
@pytest.mark.parametrize("model, generator", [("thin", "dfs"), ("cells", "dfs"), ("cells", "walls")])
def test_file_round_trip(tmp_path, suffix, model, generator):
    maze = build_maze(MazeConfig(size=9, model=model, generator=generator, seed=2))
    path = tmp_path / f"maze{suffix}"
    maze_formats.save(maze, path)
    _same(maze_formats.load(path), maze)
    _same(build_maze(MazeConfig(generator="file", file=str(path))), maze)
    assert not list(tmp_path.glob("*.tmp")), "the save is atomic and leaves no temporary file"


def test_npy_encoding(tmp_path):
    maze = maze_formats.maze_from_text(RING)
    maze_formats.save(maze, tmp_path / "m.npy")
    arr = np.load(tmp_path / "m.npy")
    assert arr.dtype == np.int8
    assert arr.tolist() == [[2, 0, 0, 0], [0, 1, 1, 0], [0, 1, 1, 0], [0, 0, 0, 3]]


def test_start_and_goal_anywhere_in_text():
    maze = maze_formats.maze_from_text("G..\n.#.\n..S\n")
    assert maze.start == (2, 2) and maze.goal == (0, 0)
    assert maze.distance[2, 2] == 4


MALFORMED = {
    "ragged": ("S..\n.#\n..G\n", "ragged"),
    "not square": ("S...\n...G\n", "square"),
    "unknown chars": ("S..\n.x.\n..G\n", "unknown characters"),
    "no start": ("...\n.#.\n..G\n", "exactly one 'S'"),
    "two starts": ("S.S\n...\n..G\n", "exactly one 'S'"),
    "no goal": ("S..\n...\n...\n", "exactly one 'G'"),
    "two goals": ("S.G\n...\n..G\n", "exactly one 'G'"),
    "unreachable goal": ("S.#\n.##\n#.G\n", "unreachable"),
    "empty": ("\n\n", "empty"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_text_raises_one_line(case, tmp_path):
    text, words = MALFORMED[case]
    with pytest.raises(MazeError, match=words) as exc:
        maze_formats.maze_from_text(text)
    assert "\n" not in str(exc.value)
    # The same through a file, naming the file.
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(MazeError) as exc:
        maze_formats.load(path)
    assert "\n" not in str(exc.value)
    assert str(path) in str(exc.value)


def test_start_on_wall_raises():
    walls = np.zeros((4, 4), dtype=bool)
    walls[0, 0] = True
    with pytest.raises(MazeError, match="start .* on a wall") as exc:
        Maze(walls, (0, 0), (3, 3))
    assert "\n" not in str(exc.value)
    with pytest.raises(MazeError, match="goal .* on a wall"):
        Maze(np.eye(4, dtype=bool)[::-1] | np.eye(4, dtype=bool), (0, 1), (3, 3))
    with pytest.raises(MazeError, match="outside"):
        Maze(np.zeros((4, 4), dtype=bool), (0, 0), (4, 4))


@pytest.mark.parametrize("array, words", [
    (np.array([[2, 0], [5, 3]], dtype=np.int8), "0 free, 1 wall"),
    (np.array([[2, 0], [0, 0]], dtype=np.int8), "exactly one start"),
    (np.array([[2, 0, 3]], dtype=np.int8), "next_state, or"),
    (np.zeros((2, 2, 2), dtype=np.int8), "next_state, or"),
    (np.array([[0, 1, 2, 0], [0, 1, 1, 0], [2, 2, 2, 2], [3, 3, 3, 3]], dtype=np.int32)[[0, 1, 2, 3, 3]], "square"),
    (np.array([[2, 1], [1, 3]], dtype=np.int8), "unreachable"),
])
def test_malformed_npy_raises(tmp_path, array, words):
    path = tmp_path / "bad.npy"
    np.save(path, array)
    with pytest.raises(MazeError, match=words) as exc:
        maze_formats.load(path)
    assert "\n" not in str(exc.value)
    assert str(path) in str(exc.value)


def test_missing_or_unreadable_file_raises(tmp_path):
    with pytest.raises(MazeError, match="does not exist"):
        maze_formats.load(tmp_path / "nope.txt")
    bad = tmp_path / "garbage.npy"
    bad.write_bytes(b"not an array")
    with pytest.raises(MazeError, match="not a maze array"):
        maze_formats.load(bad)


def test_optimal_actions_of_a_stored_maze_document_follow_the_bfs_distance():
    """Readers (the dashboard's policy maps) take the expert's actions from the stored maze: the ones
    maze.json holds, or for an older document the engine's own BFS on its walls, never a second BFS."""
    from tirl_core.env.maze import optimal_actions_of
    walls = np.array([[0, 0, 0], [1, 1, 0], [0, 0, 0]], bool)
    opt = optimal_actions_of({"walls": walls, "start": (0, 0), "goal": (2, 0)})   # a wall-cell document
    assert opt[0, 0].tolist() == [False, True, False, False]     # only right leads round
    assert opt[0, 2].tolist() == [False, False, True, False]     # then down
    assert opt[2, 2].tolist() == [False, False, False, True]     # then left
    assert not opt[1, 0].any() and not opt[2, 0].any()           # wall; the goal itself
    maze = build_maze(MazeConfig(size=9))                       # thin walls: edges between cells
    doc = {"walls": maze.walls, "east": maze.east, "south": maze.south, "start": maze.start, "goal": maze.goal}
    assert np.array_equal(optimal_actions_of(doc).reshape(-1, 4), maze.optimal_actions())
    stored = np.zeros((9, 9, 4), bool)
    assert optimal_actions_of({**doc, "optimal_actions": stored}) is not None
    assert not optimal_actions_of({**doc, "optimal_actions": stored}).any()   # what the document says wins
