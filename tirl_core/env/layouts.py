"""Each environment's layout (``tirl_core.spec.state_layout``): how its states are drawn.

The maze is a grid with thin walls; FrozenLake a grid with holes, CliffWalking one with the cliff;
Taxi a 5x5 grid with thin walls x passenger x destination; a Minigrid task its grid x direction x
object layer; any other model a strip of states. ``layout_of_gym`` picks by the env's type; the
builders read what the env itself says (its ``desc``, ``_cliff``, Minigrid's maps), never guess.
"""

from __future__ import annotations

import numpy as np

from tirl_core.spec.state_layout import KIND_CODES, StateLayout, factored_layout, grid_layout, strip_layout

from .maze import Maze

TAXI_LOCS = ("R", "G", "Y", "B")


def maze_layout(maze: Maze) -> StateLayout:
    """The maze: a grid, wall cells (the cell model's), walls between cells (the thin model's)."""
    kinds = np.where(maze.walls, KIND_CODES["wall"], KIND_CODES["free"])
    return grid_layout(kinds, start=maze.start, goals=(maze.goal,), east=maze.east, south=maze.south)


def model_layout(n_states: int, grid: tuple[int, int] | None, cells: list[str], start: int, goals) -> StateLayout:
    """A model with a known grid (its cells are its states): 'H' cells holes, 'X' (never entered) walls;
    without a grid, a strip."""
    if grid is None:
        return strip_layout(n_states, start=start, goals=np.flatnonzero(goals))
    rows, cols = grid
    letters = np.array([list(r) for r in cells])
    kinds = np.full(grid, KIND_CODES["free"], dtype=np.uint8)
    kinds[letters == "H"] = KIND_CODES["hole"]
    kinds[letters == "X"] = KIND_CODES["wall"]
    return grid_layout(kinds, start=divmod(int(start), cols),
                       goals=[divmod(int(g), cols) for g in np.flatnonzero(goals)])


def layout_of_gym(unwrapped, n_states: int, grid: tuple[int, int] | None, cells: list[str], start: int,
                  goals: np.ndarray) -> StateLayout:
    """The layout the env's own description gives (by its type), else ``model_layout``'s. ``start``:
    the reference start state, ``goals`` (S,) bool the goal states."""
    fallback = model_layout(n_states, grid, cells, start, goals)
    name = type(unwrapped).__name__
    if name == "CliffWalkingEnv" and getattr(unwrapped, "_cliff", None) is not None:
        kinds = fallback.kinds.copy()
        kinds[np.asarray(unwrapped._cliff, dtype=bool)] = KIND_CODES["cliff"]
        return grid_layout(kinds, start=fallback.start, goals=fallback.goals)
    if name == "TaxiEnv" and getattr(unwrapped, "desc", None) is not None:
        return taxi_layout(unwrapped.desc, n_states, start, goals)
    model = getattr(unwrapped, "model", None)
    if model is not None and hasattr(model, "maps") and hasattr(model, "direction"):
        return minigrid_layout(model, start, goals)
    return fallback


def taxi_layout(desc: np.ndarray, n_states: int, start: int, goals: np.ndarray) -> StateLayout:
    """Taxi: state ((row * 5 + col) * 5 + passenger) * 4 + destination (Gymnasium's encoding); the taxi
    cell is drawn, passenger (R, G, Y, B, in the taxi) and destination (R, G, Y, B) are dimensions.
    The walls ('|' in ``desc``) stand between cells."""
    text = ["".join(ch.decode() if isinstance(ch, bytes) else str(ch) for ch in row) for row in np.asarray(desc)]
    rows, cols = len(text) - 2, (len(text[0]) - 1) // 2
    east = np.zeros((rows, cols), dtype=bool)
    south = np.zeros((rows, cols), dtype=bool)
    east[:, -1] = south[-1, :] = True
    marks = []
    for r in range(rows):
        line = text[r + 1]
        for c in range(cols):
            if c + 1 < cols and line[2 * c + 2] == "|":
                east[r, c] = True
            if line[2 * c + 1] in TAXI_LOCS:
                marks.append(((r, c), line[2 * c + 1]))
    marks.sort(key=lambda m: TAXI_LOCS.index(m[1]))
    s = np.arange(n_states)
    dest, rest = s % 4, s // 4
    passenger, taxi = rest % 5, rest // 5
    return factored_layout(np.zeros((rows, cols), np.uint8), taxi,
                           (("passenger", TAXI_LOCS + ("in taxi",)), ("destination", TAXI_LOCS)),
                           np.stack([passenger, dest], axis=1), start=divmod(int(taxi[start]), cols),
                           goals=_cells_of(taxi[np.asarray(goals, bool)], cols), east=east, south=south,
                           marks=marks)


def minigrid_layout(model, start: int, goals: np.ndarray) -> StateLayout:
    """A Minigrid task: the agent's cell on Minigrid's grid (its first layer's walls, lava, objects),
    direction (east, south, west, north) and object layer as dimensions."""
    letters = np.array([list(r) for r in model.maps[0]])
    kinds = np.full(letters.shape, KIND_CODES["free"], dtype=np.uint8)
    kinds[letters == "#"] = KIND_CODES["wall"]
    kinds[letters == "~"] = KIND_CODES["lava"]
    objects = ~np.isin(letters, ["#", "~", ".", "G"])
    kinds[objects] = KIND_CODES["object"]
    rows, cols = letters.shape
    cell = model.cell[:, 0] * cols + model.cell[:, 1]
    marks = [((int(r), int(c)), str(letters[r, c])) for r, c in zip(*np.nonzero(objects))]
    return factored_layout(kinds, cell, (("direction", ("east", "south", "west", "north")),
                                         ("layer", tuple(model.layers))),
                           np.stack([model.direction, model.layer], axis=1),
                           start=divmod(int(cell[start]), cols), goals=_cells_of(cell[np.asarray(goals, bool)], cols),
                           marks=marks)


def _cells_of(cells: np.ndarray, cols: int) -> list[tuple[int, int]]:
    return [divmod(int(c), cols) for c in np.unique(cells)]
