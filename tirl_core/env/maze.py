"""The maze environment: two wall models, BFS distances, optimal actions and path, zone detours.

Description
    A square grid of ``size x size`` cells. The agent starts in the top-left cell and must reach
    the goal in the bottom-right cell. State index ``s = row * size + col``.
Wall models
    ``thin`` (the paper's maze, the default): every cell is a state; walls stand on the edges
    between cells (``east[r, c]``: wall between (r, c) and (r, c+1); ``south[r, c]``: between
    (r, c) and (r+1, c)). ``cells`` (the first wave's maze): walls are whole cells, about half of
    them, and the free cells are mostly one-cell corridors. A maze may hold both kinds; the kernel
    only sees ``next_state[S, 4]``.
Actions
    ====  ======  ==============
    code  name    move
    ====  ======  ==============
    0     up      row - 1
    1     right   col + 1
    2     down    row + 1
    3     left    col - 1
    ====  ======  ==============
    A move into a wall (either kind) or off the grid leaves the agent in place.
Rewards
    ``-0.1 / size**2`` per step, ``+1`` on the step that reaches the goal (paper, Section IV-A).
Termination
    The goal is terminal. An episode succeeds if the goal is reached within ``size**2`` steps and is
    cut (failure) after ``step_cut_factor * size**2`` steps.

Generators live in ``maze_generators.py``, the text and array formats in ``maze_formats.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tirl_core.spec.maze_file import MazeError
from tirl_core.spec.records import ACTION_DELTAS, DOWN, LEFT, N_ACTIONS, RIGHT, UP

UNREACHABLE = -1
MAZE_MODELS = ("thin", "cells")


def _edge_array(edges: np.ndarray | None, n: int, name: str) -> np.ndarray:
    if edges is None:
        return np.zeros((n, n), dtype=bool)
    edges = np.array(edges, dtype=bool)  # a copy: the border is set below
    if edges.shape != (n, n):
        raise MazeError(f"{name} walls must have shape {(n, n)}, got {edges.shape}")
    return edges


@dataclass
class Maze:
    """A square maze: ``walls[r, c]`` True for a wall cell, ``east``/``south`` for walls between cells."""

    walls: np.ndarray
    start: tuple[int, int]
    goal: tuple[int, int]
    east: np.ndarray | None = None
    south: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.walls = np.asarray(self.walls, dtype=bool)
        if self.walls.ndim != 2 or self.walls.shape[0] != self.walls.shape[1]:
            raise MazeError(f"maze must be square, got shape {self.walls.shape}")
        n = self.size
        self.east = _edge_array(self.east, n, "east")
        self.south = _edge_array(self.south, n, "south")
        self.east[:, -1] = True    # the outer border is always closed
        self.south[-1, :] = True
        for name, (r, c) in (("start", self.start), ("goal", self.goal)):
            if not (0 <= r < n and 0 <= c < n):
                raise MazeError(f"{name} {(r, c)} is outside the {n}x{n} maze")
            if self.walls[r, c]:
                raise MazeError(f"{name} {(r, c)} is on a wall")
        self.start = (int(self.start[0]), int(self.start[1]))
        self.goal = (int(self.goal[0]), int(self.goal[1]))
        self._next = next_states(self.walls, self.east, self.south)
        self._distance = graph_distance(self._next, self.goal_state).reshape(n, n)
        self._distance[self.walls] = UNREACHABLE
        if self._distance[self.start] == UNREACHABLE:
            raise MazeError(f"goal {self.goal} is unreachable from start {self.start}")

    # -------------------------------------------------------------- geometry
    @property
    def size(self) -> int:
        return self.walls.shape[0]

    @property
    def n_states(self) -> int:
        return self.size * self.size

    @property
    def model(self) -> str:
        """``cells`` when the maze has wall cells and no wall between cells, else ``thin``."""
        return "cells" if self.walls.any() and not self.has_thin_walls else "thin"

    @property
    def has_thin_walls(self) -> bool:
        return bool(self.east[:, :-1].any() or self.south[:-1, :].any())

    def state(self, r: int, c: int) -> int:
        return r * self.size + c

    def cell(self, s: int) -> tuple[int, int]:
        return divmod(int(s), self.size)

    @property
    def start_state(self) -> int:
        return self.state(*self.start)

    @property
    def goal_state(self) -> int:
        return self.state(*self.goal)

    @property
    def distance(self) -> np.ndarray:
        """BFS distance (moves) from every cell to the goal; -1 for wall cells and unreachable cells."""
        return self._distance

    def transitions(self) -> np.ndarray:
        """``next_state[s, a]`` for every state and action (blocked moves stay in place); read-only."""
        return self._next

    def optimal_actions(self) -> np.ndarray:
        """``opt[s, a]`` True when action a moves state s one step closer to the goal."""
        d = self._distance.ravel()
        here = d[:, None]
        return (here > 0) & (d[self._next] == here - 1) & (d[self._next] >= 0)

    def optimal_path(self) -> list[tuple[int, int]]:
        """One shortest path of cells from start to goal (ties broken by action order)."""
        opt = self.optimal_actions()
        s, path = self.start_state, [self.start]
        while s != self.goal_state:
            s = int(self._next[s, int(np.argmax(opt[s]))])
            path.append(self.cell(s))
        return path

    def free_mask(self) -> np.ndarray:
        return ~self.walls

    def path_length_avoiding(self, mask: np.ndarray) -> int:
        """Shortest start-to-goal moves that never enter a cell of ``mask``; -1 if there is none."""
        mask = np.asarray(mask, dtype=bool).ravel()
        if mask[self.start_state] or mask[self.goal_state]:
            return UNREACHABLE
        here = np.arange(self.n_states)[:, None]
        nxt = np.where(mask[self._next], here, self._next)
        return int(graph_distance(nxt, self.goal_state)[self.start_state])

    def zone_report(self, mask: np.ndarray) -> dict:
        """How a zone meets the optimal path: path cells it covers, and the detour that avoids it.

        ``detour_cost`` is the shortest path length avoiding the zone minus the optimal length
        (``None`` when no route avoids the zone): what an agent pays for the paper's "the agent's
        policy avoided the teacher's erroneous zone".
        """
        mask = np.asarray(mask, dtype=bool).reshape(self.size, self.size)
        path = self.optimal_path()
        optimal = len(path) - 1
        avoiding = self.path_length_avoiding(mask)
        return {"path_cells": int(sum(mask[r, c] for r, c in path)),
                "cells": int((mask & ~self.walls).sum()),
                "optimal_length": optimal,
                "avoiding_length": None if avoiding == UNREACHABLE else avoiding,
                "detour_cost": None if avoiding == UNREACHABLE else avoiding - optimal}


def next_states(walls: np.ndarray, east: np.ndarray, south: np.ndarray) -> np.ndarray:
    """``next_state[s, a]``: a move is blocked by the grid's edge, a wall between cells or a wall cell."""
    n = walls.shape[0]
    here = np.arange(n * n, dtype=np.int32).reshape(n, n)
    free = ~walls
    allowed = np.zeros((4, n, n), dtype=bool)
    allowed[UP, 1:, :] = ~south[:-1, :] & free[:-1, :]
    allowed[RIGHT, :, :-1] = ~east[:, :-1] & free[:, 1:]
    allowed[DOWN, :-1, :] = ~south[:-1, :] & free[1:, :]
    allowed[LEFT, :, 1:] = ~east[:, :-1] & free[:, :-1]
    nxt = np.empty((n * n, N_ACTIONS), dtype=np.int32)
    for a, (dr, dc) in enumerate(ACTION_DELTAS):
        nxt[:, a] = np.where(allowed[a], here + dr * n + dc, here).ravel()
    return nxt


def graph_distance(nxt: np.ndarray, goal_state: int) -> np.ndarray:
    """Moves from each state to ``goal_state`` along ``nxt`` (moves are symmetric); -1 if unreachable."""
    dist = np.full(len(nxt), UNREACHABLE, dtype=np.int64)
    dist[goal_state] = 0
    frontier, d = np.array([goal_state]), 0
    while frontier.size:
        d += 1
        reach = nxt[frontier].ravel()
        frontier = np.unique(reach[dist[reach] == UNREACHABLE])
        dist[frontier] = d
    return dist


def bfs_distance(walls: np.ndarray, goal: tuple[int, int], east: np.ndarray | None = None,
                 south: np.ndarray | None = None) -> np.ndarray:
    """Moves from each cell to ``goal``; -1 for wall cells and unreachable cells."""
    n = walls.shape[0]
    walls = np.asarray(walls, dtype=bool)
    nxt = next_states(walls, _edge_array(east, n, "east"), _edge_array(south, n, "south"))
    dist = graph_distance(nxt, goal[0] * n + goal[1]).reshape(n, n)
    dist[walls] = UNREACHABLE
    return dist


def optimal_actions_of(maze_doc: dict) -> np.ndarray:
    """(n, n, 4) bool optimal actions of a stored maze document (``Store.maze``): the ones maze.json
    stores, or for an older store without them the engine's own BFS on the stored walls, so a reader
    never recomputes them another way."""
    if maze_doc.get("optimal_actions") is not None:
        return np.asarray(maze_doc["optimal_actions"], dtype=bool)
    walls = np.asarray(maze_doc["walls"], dtype=bool)
    maze = Maze(walls, tuple(maze_doc["start"]), tuple(maze_doc["goal"]), maze_doc.get("east"), maze_doc.get("south"))
    return maze.optimal_actions().reshape(maze.size, maze.size, N_ACTIONS)
