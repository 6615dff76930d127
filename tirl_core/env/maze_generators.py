"""Maze generators of both wall models (``maze.model``), seeded by ``maze.seed``.

=========  =====================================================================================
generator  what it builds
=========  =====================================================================================
dfs        thin: a depth-first perfect maze over every cell, then ``loops`` of the remaining
           interior walls knocked down (the default: every cell a state, alternative routes).
           cells: the same walk on the even-coordinate lattice, passages and walls as cells.
open       no wall at all (both models give the same maze).
walls      cells only: random wall cells at ``wall_ratio``, every free cell reaching the goal.
file       a maze file (``maze_io``); the file's format says which model it is.
=========  =====================================================================================
"""

from __future__ import annotations

import functools

import numpy as np

from tirl_core.spec.config import MazeConfig
from tirl_core.spec.maze_file import MazeError
from tirl_core.spec.records import ACTION_DELTAS, DOWN, RIGHT
from .maze import Maze, bfs_distance
from .maze_formats import load


def generate_thin_dfs(size: int, loops: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Walls between cells: a randomized depth-first spanning tree of all cells, then loops.

    Returns ``(east, south)``. The walk starts at (0, 0) and carves to a random unvisited neighbour
    (neighbours in action order, one ``rng.integers`` draw per carve). A fraction ``loops`` of the
    interior walls left standing (``(size-1)**2`` of them in a perfect maze) is then knocked down, in
    one ``rng.permutation`` order, each one closing a cycle: an alternative route.
    """
    east = np.ones((size, size), dtype=bool)
    south = np.ones((size, size), dtype=bool)
    visited = np.zeros((size, size), dtype=bool)
    visited[0, 0] = True
    stack = [(0, 0)]
    while stack:
        r, c = stack[-1]
        options = [(a, r + dr, c + dc) for a, (dr, dc) in enumerate(ACTION_DELTAS)
                   if 0 <= r + dr < size and 0 <= c + dc < size and not visited[r + dr, c + dc]]
        if not options:
            stack.pop()
            continue
        a, r2, c2 = options[rng.integers(len(options))]
        if a in (RIGHT, DOWN):
            (east if a == RIGHT else south)[r, c] = False
        else:
            (east if c2 != c else south)[r2, c2] = False
        visited[r2, c2] = True
        stack.append((r2, c2))
    if loops > 0:
        candidates = [("e", r, c) for r in range(size) for c in range(size - 1) if east[r, c]]
        candidates += [("s", r, c) for r in range(size - 1) for c in range(size) if south[r, c]]
        n_knock = int(round(loops * len(candidates)))
        for i in rng.permutation(len(candidates))[:n_knock]:
            kind, r, c = candidates[i]
            (east if kind == "e" else south)[r, c] = False
    return east, south


@functools.lru_cache(maxsize=8)
def carved_thin_dfs(size: int, loops: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``generate_thin_dfs`` of a seed, once per process (read-only arrays): every run of a sweep
    builds the same maze, and the walk is ~40 ms of Python on 60x60 (a third of a short run)."""
    walls = generate_thin_dfs(size, loops, np.random.default_rng(seed))
    for edges in walls:
        edges.setflags(write=False)
    return walls


def generate_dfs(size: int, loops: float, rng: np.random.Generator) -> np.ndarray:
    """Wall cells: a randomized depth-first perfect maze on the even-coordinate lattice, then loops.

    Rooms sit at cells whose row and column are both even; walls between two rooms are carved by
    the depth-first walk. A fraction ``loops`` of the interior walls that remain between two rooms
    is then knocked down, creating alternative routes. For an even ``size`` the last row and column
    are outside the lattice: the goal corner is joined to the room diagonally next to it.
    """
    walls = np.ones((size, size), dtype=bool)
    last = size - 1 if size % 2 == 1 else size - 2
    rooms = [(r, c) for r in range(0, last + 1, 2) for c in range(0, last + 1, 2)]
    for r, c in rooms:
        walls[r, c] = False
    visited = np.zeros((size, size), dtype=bool)
    stack = [(0, 0)]
    visited[0, 0] = True
    steps = ((-2, 0), (0, 2), (2, 0), (0, -2))
    while stack:
        r, c = stack[-1]
        options = [(r + dr, c + dc) for dr, dc in steps
                   if 0 <= r + dr <= last and 0 <= c + dc <= last and not visited[r + dr, c + dc]]
        if not options:
            stack.pop()
            continue
        r2, c2 = options[rng.integers(len(options))]
        walls[(r + r2) // 2, (c + c2) // 2] = False
        visited[r2, c2] = True
        stack.append((r2, c2))
    if loops > 0:
        candidates = [(r, c) for r in range(0, last + 1) for c in range(0, last + 1)
                      if (r + c) % 2 == 1 and walls[r, c]]
        n_knock = int(round(loops * len(candidates)))
        for i in rng.permutation(len(candidates))[:n_knock]:
            walls[candidates[i]] = False
    if size % 2 == 0:
        walls[size - 1, size - 2] = False
        walls[size - 1, size - 1] = False
    return walls


def generate_walls(size: int, ratio: float, rng: np.random.Generator, max_tries: int = 1000,
                   clean_tries: int = 20) -> np.ndarray:
    """Random wall cells at ``ratio``, resampled until every free cell can reach the goal.

    On large mazes such a sample is all but impossible (60x60 at ratio 0.25 has ~10 isolated free
    cells on average), so after ``clean_tries`` draws the first sample whose start reaches the goal is
    kept with its cut-off free pockets turned into walls: every free cell still reaches the goal.
    """
    goal = (size - 1, size - 1)
    for i in range(max_tries):
        walls = rng.random((size, size)) < ratio
        walls[0, 0] = walls[goal] = False
        dist = bfs_distance(walls, goal)
        if ((dist >= 0) | walls).all():
            return walls
        if i >= clean_tries and dist[0, 0] >= 0:
            return walls | (dist < 0)
    raise MazeError(f"maze.wall_ratio={ratio}: no maze with every free cell reaching the goal in {max_tries} tries")


def generate(cfg: MazeConfig) -> Maze:
    """The maze a config describes."""
    if cfg.generator == "file":
        return load(cfg.file)
    rng = np.random.default_rng(cfg.seed)
    size = cfg.size
    corners = (0, 0), (size - 1, size - 1)
    no_cells = np.zeros((size, size), dtype=bool)
    if cfg.generator == "open":
        return Maze(no_cells, *corners)
    if cfg.model == "thin":
        if cfg.generator != "dfs":
            raise MazeError(f"maze.generator={cfg.generator!r} builds wall cells: use it with maze.model='cells'")
        east, south = carved_thin_dfs(size, cfg.loops, cfg.seed)   # Maze takes copies
        return Maze(no_cells, *corners, east=east, south=south)
    if cfg.generator == "dfs":
        return Maze(generate_dfs(size, cfg.loops, rng), *corners)
    return Maze(generate_walls(size, cfg.wall_ratio, rng), *corners)


def build_maze(cfg: MazeConfig) -> Maze:
    """The maze a config describes (seeded by ``cfg.seed``)."""
    return generate(cfg)
