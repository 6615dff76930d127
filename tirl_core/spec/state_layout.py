"""How an environment's states are drawn: its *layout*, one notion for every tabular environment.

A layout is a grid of drawing cells (``rows x cols``) and the cell of each state. Three kinds:

- ``grid``: every cell is one state (``cell[s] == s``): the maze, FrozenLake, CliffWalking. The
  maze is the case with thin walls (``east``/``south``: a wall on a cell's east or south edge).
- ``factored``: a grid with extra state dimensions (``dims``, each state's value of each in
  ``coords``): Taxi (taxi cell x passenger x destination), a Minigrid task (agent cell x direction x
  object layer). Several states share a cell; a drawing **aggregates** them: a cell shows the
  *mean* over its states (over those visited so far, where a drawing knows the visits), or, given
  a selection of dimension values (``select``), the mean over the states with those values only.
- ``strip``: no grid is known (any other model): the states in index order, ``ceil(sqrt(S))`` to
  a row, so S states read as a near-square block; cells past the last state are ``none``.

Cell kinds (``CELL_KINDS``, one letter each in a document) say what a cell is when the agent is not
acting there: a wall, a hole (FrozenLake), the cliff, lava (Minigrid), an object (a key, a door) or
no cell at all (a strip's padding). Numpy only: the env room builds layouts, the store writes and
reads them, the recording and the views draw them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# kind -> (letter in a document, colour where the kind is drawn instead of a value; None: the value)
CELL_KINDS: dict[str, tuple[str, str | None]] = {
    "free": (".", None),
    "wall": ("#", "#2b2b2b"),
    "hole": ("H", "#1d3f72"),
    "cliff": ("C", "#6b4226"),
    "lava": ("~", "#e8590c"),
    "object": ("o", None),       # a key, a door: the agent acts there, its value is drawn, a mark names it
    "none": (" ", "#ffffff"),
}
KIND_CODES = {name: i for i, name in enumerate(CELL_KINDS)}
KIND_OF_LETTER = {letter: name for name, (letter, _) in CELL_KINDS.items()}
LAYOUT_KINDS = ("grid", "factored", "strip")
AGGREGATE_RULE = ("a cell shows the mean over its states (those visited so far where visits are known), "
                  "or over the states with the selected values of the extra dimensions")


def kind_color(code: int) -> str | None:
    return list(CELL_KINDS.values())[int(code)][1]


@dataclass
class StateLayout:
    kind: str                                  # LAYOUT_KINDS
    rows: int
    cols: int
    cell: np.ndarray                           # (S,) int64: the drawing cell (row * cols + col) of each state
    kinds: np.ndarray                          # (rows, cols) uint8 codes of CELL_KINDS
    start: tuple[int, int] | None = None       # the reference start cell
    goals: tuple = ()                          # goal cells ((r, c), ...)
    east: np.ndarray | None = None             # (rows, cols) bool: a wall on the cell's east edge (thin walls)
    south: np.ndarray | None = None            # (rows, cols) bool: ... on its south edge
    dims: tuple = ()                           # extra dimensions: ((name, (value label, ...)), ...)
    coords: np.ndarray | None = None           # (S, len(dims)) int64: each state's value of each dimension
    marks: tuple = ()                          # ((r, c), label): letters drawn on cells (Taxi's R G Y B, a key)

    # ------------------------------------------------------------------ shape
    @property
    def n_states(self) -> int:
        return len(self.cell)

    @property
    def shape(self) -> tuple[int, int]:
        return self.rows, self.cols

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def one_state_per_cell(self) -> bool:
        return self.n_states == self.n_cells and bool((self.cell == np.arange(self.n_states)).all())

    def describe(self) -> str:
        """'8x8 grid', '5x5 grid x passenger (5) x destination (4)', 'strip of 20 states'."""
        if self.kind == "strip":
            return f"strip of {self.n_states} states ({self.rows}x{self.cols})"
        extra = "".join(f" x {name} ({len(values)})" for name, values in self.dims)
        return f"{self.rows}x{self.cols} grid{extra}"

    # ------------------------------------------------------------------ states <-> cells
    def centres(self, states: np.ndarray) -> np.ndarray:
        """(N, 2) float32 (x, y) = (col + 0.5, row + 0.5) of each state's cell."""
        rows, cols = np.divmod(self.cell[np.asarray(states, dtype=np.int64)], self.cols)
        return np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float32)

    def cell_mask(self, states: np.ndarray) -> np.ndarray:
        """(rows, cols) bool: the cells of the states where ``states`` ((S,) bool) is set."""
        out = np.zeros(self.n_cells, dtype=bool)
        out[self.cell[np.asarray(states, dtype=bool)]] = True
        return out.reshape(self.shape)

    def states_at(self, cells: np.ndarray) -> np.ndarray:
        """(S,) bool: the states whose cell is set in the (rows, cols) bool mask ``cells``."""
        return np.asarray(cells, dtype=bool).ravel()[self.cell]

    def selected(self, select: dict | None) -> np.ndarray:
        """(S,) bool: the states with the given extra-dimension values ({name: value index}); all without."""
        keep = np.ones(self.n_states, dtype=bool)
        names = [name for name, _ in self.dims]
        for name, value in (select or {}).items():
            keep &= self.coords[:, names.index(name)] == int(value)
        return keep

    def to_cells(self, values: np.ndarray, weight: np.ndarray | None = None) -> np.ndarray:
        """(..., S) per-state values -> (..., rows, cols): per cell the mean over its states where
        ``weight`` ((S,) bool, e.g. visited & selected) is set (all states without); NaN where none is.
        A one-state-per-cell layout with no weight is a reshape."""
        values = np.asarray(values, dtype=np.float64)
        lead = values.shape[:-1]
        if weight is None and self.one_state_per_cell:
            return values.reshape(*lead, self.rows, self.cols)
        w = np.ones(self.n_states) if weight is None else np.asarray(weight, dtype=np.float64)
        flat = np.nan_to_num(values.reshape(-1, self.n_states)) * w
        sums = np.zeros((flat.shape[0], self.n_cells))
        np.add.at(sums, (slice(None), self.cell), flat)
        counts = np.bincount(self.cell, weights=w, minlength=self.n_cells)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(counts > 0, sums / np.where(counts > 0, counts, 1), np.nan)
        return out.reshape(*lead, self.rows, self.cols)

    def wall_cells(self) -> np.ndarray:
        """(rows, cols) bool: cells drawn in a kind's colour instead of a value (walls, holes, cliff, lava, none)."""
        colored = np.array([c is not None for _, c in CELL_KINDS.values()])
        return colored[self.kinds]


# ----------------------------------------------------------------------------- builders

def grid_layout(kinds: np.ndarray, *, start=None, goals=(), east=None, south=None, marks=()) -> StateLayout:
    """One state per cell of the (rows, cols) ``kinds`` (codes or names)."""
    kinds = _codes(kinds)
    rows, cols = kinds.shape
    return StateLayout("grid", rows, cols, np.arange(rows * cols, dtype=np.int64), kinds, _cell(start),
                       tuple(_cell(g) for g in goals), east, south, marks=tuple(marks))


def factored_layout(kinds: np.ndarray, cell: np.ndarray, dims: tuple, coords: np.ndarray, *, start=None, goals=(),
                    east=None, south=None, marks=()) -> StateLayout:
    kinds = _codes(kinds)
    rows, cols = kinds.shape
    return StateLayout("factored", rows, cols, np.asarray(cell, dtype=np.int64), kinds, _cell(start),
                       tuple(_cell(g) for g in goals), east, south, tuple(dims),
                       np.asarray(coords, dtype=np.int64).reshape(len(cell), len(dims)), tuple(marks))


def strip_layout(n_states: int, *, start: int | None = None, goals=()) -> StateLayout:
    """The states in index order, ceil(sqrt(S)) to a row; padding cells are ``none``."""
    cols = max(1, math.ceil(math.sqrt(n_states)))
    rows = max(1, math.ceil(n_states / cols))
    kinds = np.full(rows * cols, KIND_CODES["none"], dtype=np.uint8)
    kinds[:n_states] = KIND_CODES["free"]
    return StateLayout("strip", rows, cols, np.arange(n_states, dtype=np.int64), kinds.reshape(rows, cols),
                       None if start is None else divmod(int(start), cols),
                       tuple(divmod(int(g), cols) for g in goals))


def _codes(kinds: np.ndarray) -> np.ndarray:
    kinds = np.asarray(kinds)
    if kinds.dtype.kind in "US":
        return np.vectorize(KIND_CODES.__getitem__, otypes=[np.uint8])(kinds)
    return kinds.astype(np.uint8)


def _cell(c) -> tuple[int, int] | None:
    return None if c is None else (int(c[0]), int(c[1]))


# ----------------------------------------------------------------------------- the run's document

def to_document(layout: StateLayout) -> dict:
    """The layout as JSON (maze.json's ``layout``): readers draw from it and never guess a shape.
    ``cell`` is left out of a one-state-per-cell layout (state s is cell s)."""
    letters = [CELL_KINDS[name][0] for name in CELL_KINDS]
    doc = {
        "kind": layout.kind, "rows": layout.rows, "cols": layout.cols, "describe": layout.describe(),
        "kinds": ["".join(letters[int(v)] for v in row) for row in layout.kinds],
        "start": None if layout.start is None else list(layout.start), "goals": [list(g) for g in layout.goals],
        "cell": None if layout.one_state_per_cell else layout.cell.tolist(),
        "n_states": layout.n_states,
        "dims": [{"name": name, "values": list(values)} for name, values in layout.dims],
        "coords": None if layout.coords is None else layout.coords.tolist(),
        "marks": [{"cell": list(map(int, rc)), "label": str(label)} for rc, label in layout.marks],
        "aggregate": AGGREGATE_RULE if not layout.one_state_per_cell else None,
    }
    if layout.east is not None:
        digits = np.asarray(layout.east, np.uint8) + 2 * np.asarray(layout.south, np.uint8)
        doc["edge_walls"] = ["".join(str(int(v)) for v in row) for row in digits]
    return doc


def from_document(doc: dict, where: str = "layout") -> StateLayout:
    """``to_document``'s dict back to a StateLayout; a malformed one raises ValueError naming ``where``."""
    try:
        kind, rows, cols = doc["kind"], int(doc["rows"]), int(doc["cols"])
        if kind not in LAYOUT_KINDS or rows < 1 or cols < 1 or len(doc["kinds"]) != rows:
            raise ValueError("kind or shape")
        kinds = np.array([[KIND_CODES[KIND_OF_LETTER[ch]] for ch in row] for row in doc["kinds"]], dtype=np.uint8)
        if kinds.shape != (rows, cols):
            raise ValueError("kinds rows")
        n_states = int(doc["n_states"])
        cell = np.arange(n_states, dtype=np.int64) if doc.get("cell") is None else np.asarray(doc["cell"], np.int64)
        if len(cell) != n_states or (n_states and (cell.min() < 0 or cell.max() >= rows * cols)):
            raise ValueError("cell of a state outside the grid")
        dims = tuple((d["name"], tuple(d["values"])) for d in doc.get("dims") or [])
        coords = None if doc.get("coords") is None else np.asarray(doc["coords"], np.int64).reshape(n_states, len(dims))
        east = south = None
        if doc.get("edge_walls") is not None:
            digits = np.array([[int(ch) for ch in row] for row in doc["edge_walls"]], dtype=np.uint8)
            if digits.shape != (rows, cols):
                raise ValueError("edge_walls rows")
            east, south = (digits & 1).astype(bool), (digits & 2).astype(bool)
        return StateLayout(kind, rows, cols, cell, kinds, _cell(doc.get("start")),
                           tuple(_cell(g) for g in doc.get("goals") or []), east, south, dims, coords,
                           tuple(((int(m["cell"][0]), int(m["cell"][1])), str(m["label"]))
                                 for m in doc.get("marks") or []))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ValueError(f"{where}: not a state layout ({type(exc).__name__}: {exc})") from None
