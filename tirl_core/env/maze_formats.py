"""Maze files: the thin-wall drawing, the wall-cell grid, and ``.npy`` arrays; load/save round trip.

Thin walls (``.txt``), the common ASCII drawing: ``2n+1`` lines of ``3n+1`` characters for ``n x n``
cells. Even lines are wall lines (``+`` corners, ``--`` a wall on the cell's south/north edge,
two spaces none); odd lines are cell lines (``|`` a wall between two cells, a space none, then two
characters of cell content). The outer border is closed::

    +--+--+--+
    |S    |  |        cell content: '  ' free, 'S ' start, 'G ' goal, '##' a wall cell,
    +--+  +  +                      ' *' on a drawn path, ' z' / ' Z' zone (off / on the path)
    |     |  |
    +  +--+  +
    |       G|
    +--+--+--+

Wall cells (``.txt``, the ``cells`` model): ``n`` lines of ``n`` characters, ``#`` wall, ``.`` free,
``S`` start, ``G`` goal (``*`` path, ``z``/``Z`` zone when drawn). A file starting with ``+`` is a
thin-wall drawing, anything else a wall-cell grid.

Arrays (``.npy``): ``(n*n, 4)`` int32 ``next_state`` for a thin-wall maze (start top-left, goal
bottom-right, the paper's corners), or ``(n, n)`` int8 for wall cells (0 free, 1 wall, 2 start,
3 goal).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tirl_core.spec.atomic_file import exclusive_temp
from tirl_core.spec.maze_file import MazeError, array_grid_size, checked_path, text_grid_size
from tirl_core.spec.records import DOWN, LEFT, RIGHT, UP
from .maze import Maze


# ------------------------------------------------------------------ text out

def _cell_grid(maze: Maze, path=None, zones=None) -> np.ndarray:
    """One mark per cell: '#' wall, '.' free, '*' path, 'z'/'Z' zone, 'S', 'G'."""
    grid = np.where(maze.walls, "#", ".").astype("<U1")
    if zones is not None:
        grid[np.asarray(zones).reshape(maze.walls.shape) & ~maze.walls] = "z"
    for r, c in path or []:
        grid[r, c] = "Z" if grid[r, c] == "z" else "*"
    grid[maze.start] = "S"
    grid[maze.goal] = "G"
    return grid


_THIN_CONTENT = {"#": "##", ".": "  ", "*": " *", "z": " z", "Z": " Z", "S": "S ", "G": "G "}


def _thin_text(maze: Maze, grid: np.ndarray) -> str:
    n = maze.size
    lines = ["+" + "+".join("--" for _ in range(n)) + "+"]
    for r in range(n):
        cells = "|" + "".join(_THIN_CONTENT[grid[r, c]] + ("|" if maze.east[r, c] else " ") for c in range(n))
        lines.append(cells)
        lines.append("+" + "+".join("--" if maze.south[r, c] else "  " for c in range(n)) + "+")
    return "\n".join(lines) + "\n"


def _draw(maze: Maze, grid: np.ndarray) -> str:
    if maze.model == "cells":
        return "\n".join("".join(row) for row in grid) + "\n"
    return _thin_text(maze, grid)


def maze_to_text(maze: Maze, path=None) -> str:
    """The file text of ``maze`` in its model's format; '*' marks ``path`` (still loadable)."""
    return _draw(maze, _cell_grid(maze, path=path))


def render(maze: Maze, zones=None, show_path: bool = True) -> str:
    """ASCII drawing with the optimal path and an optional zone mask."""
    return _draw(maze, _cell_grid(maze, path=maze.optimal_path() if show_path else None, zones=zones))


# ------------------------------------------------------------------ text in

def _corners(found: dict, source: str) -> tuple:
    for mark in "SG":
        if len(found[mark]) != 1:
            raise MazeError(f"{source}: expected exactly one '{mark}', found {len(found[mark])}")
    return found["S"][0], found["G"][0]


def _cells_from_text(lines: list[str], source: str) -> Maze:
    widths = {len(ln) for ln in lines}
    if len(widths) != 1:
        raise MazeError(f"{source}: ragged rows (row lengths {sorted(widths)})")
    if widths.pop() != len(lines):
        raise MazeError(f"{source}: maze must be square, got {len(lines)} rows of {len(lines[0])}")
    bad = sorted({ch for ln in lines for ch in ln} - set("#.SG*zZ"))
    if bad:
        raise MazeError(f"{source}: unknown characters {''.join(bad)!r} (allowed: # . S G)")
    grid = np.array([list(ln) for ln in lines])
    found = {m: [tuple(int(v) for v in w) for w in np.argwhere(grid == m)] for m in "SG"}
    return Maze(grid == "#", *_corners(found, source))


def _thin_from_text(lines: list[str], source: str) -> Maze:
    width = len(lines[0])
    n = (width - 1) // 3
    if width != 3 * n + 1 or n < 1:
        raise MazeError(f"{source}: a thin-wall line is 3*n+1 characters ('+--+' per cell), got {width}")
    if len(lines) != 2 * n + 1:
        raise MazeError(f"{source}: {n} cells wide needs {2 * n + 1} lines (square maze), got {len(lines)}")
    ragged = [i + 1 for i, ln in enumerate(lines) if len(ln) != width]
    if ragged:
        raise MazeError(f"{source}: line {ragged[0]} is not {width} characters long")
    east = np.zeros((n, n), dtype=bool)
    south = np.zeros((n, n), dtype=bool)
    walls = np.zeros((n, n), dtype=bool)
    found: dict = {"S": [], "G": []}
    for i, ln in enumerate(lines):
        if i % 2 == 0:  # a wall line: '+' at every corner, '--' or '  ' between
            if any(ln[3 * c] != "+" for c in range(n + 1)):
                raise MazeError(f"{source}: line {i + 1}: a wall line has '+' at every cell corner")
            segs = [ln[3 * c + 1:3 * c + 3] for c in range(n)]
            if any(s not in ("--", "  ") for s in segs):
                raise MazeError(f"{source}: line {i + 1}: a wall segment is '--' or two spaces")
            closed = np.array([s == "--" for s in segs])
            if i in (0, 2 * n) and not closed.all():
                raise MazeError(f"{source}: line {i + 1}: the outer border must be closed")
            if 0 < i < 2 * n:
                south[i // 2 - 1] = closed
            continue
        r = i // 2
        seps = [ln[3 * c] for c in range(n + 1)]
        if any(s not in "| " for s in seps):
            raise MazeError(f"{source}: line {i + 1}: a wall between cells is '|' or a space")
        if seps[0] != "|" or seps[-1] != "|":
            raise MazeError(f"{source}: line {i + 1}: the outer border must be closed")
        east[r] = np.array([s == "|" for s in seps[1:]])
        for c in range(n):
            content = ln[3 * c + 1:3 * c + 3]
            mark = content.strip()
            if content == "##":
                walls[r, c] = True
            elif mark in found:
                found[mark].append((r, c))
            elif mark not in ("", "*", "z", "Z"):
                raise MazeError(f"{source}: line {i + 1}: unknown cell content {content!r} "
                                "(allowed: two spaces, 'S ', 'G ', '##')")
    return Maze(walls, *_corners(found, source), east=east, south=south)


def maze_from_text(text: str, source: str = "maze") -> Maze:
    lines = [ln.rstrip("\r") for ln in text.splitlines() if ln.strip()]
    _, thin = text_grid_size(lines, source)
    try:
        return _thin_from_text(lines, source) if thin else _cells_from_text(lines, source)
    except MazeError as exc:
        if str(exc).startswith(source):
            raise
        raise MazeError(f"{source}: {exc}") from None  # name the file in the one-line message


# ------------------------------------------------------------------ arrays

def _thin_from_next_state(nxt: np.ndarray, source: str) -> Maze:
    s_count = nxt.shape[0]
    n = array_grid_size(nxt.shape, source)
    here = np.arange(s_count).reshape(n, n)
    moves = {UP: here - n, RIGHT: here + 1, DOWN: here + n, LEFT: here - 1}
    inside = {UP: here >= n, RIGHT: here % n < n - 1, DOWN: here < s_count - n, LEFT: here % n > 0}
    opened = {}
    for a in (UP, RIGHT, DOWN, LEFT):
        col = nxt[:, a].reshape(n, n)
        ok = (col == here) | (inside[a] & (col == moves[a]))
        if not ok.all():
            r, c = np.argwhere(~ok)[0]
            raise MazeError(f"{source}: next_state[{r * n + c}, {a}]={col[r, c]} is neither the cell nor its neighbour")
        opened[a] = col != here
    if not (np.array_equal(opened[RIGHT][:, :-1], opened[LEFT][:, 1:])
            and np.array_equal(opened[DOWN][:-1], opened[UP][1:])):
        raise MazeError(f"{source}: next_state is not symmetric (a move has no way back)")
    return Maze(np.zeros((n, n), dtype=bool), (0, 0), (n - 1, n - 1), east=~opened[RIGHT], south=~opened[DOWN])


def _load_npy(path: Path) -> Maze:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise MazeError(f"{path}: not a maze array ({exc})") from None
    if not np.issubdtype(arr.dtype, np.integer):
        raise MazeError(f"{path}: a maze array holds integers, got {arr.dtype}")
    if arr.ndim == 2 and arr.shape[1] == 4 and arr.shape[0] != 4:
        return _thin_from_next_state(arr.astype(np.int64), str(path))
    array_grid_size(arr.shape, str(path))
    if not np.isin(arr, (0, 1, 2, 3)).all():
        raise MazeError(f"{path}: a maze array is (n*n, 4) next_state, or (n, n) with 0 free, 1 wall, 2 start, 3 goal")
    starts, goals = np.argwhere(arr == 2), np.argwhere(arr == 3)
    if len(starts) != 1 or len(goals) != 1:
        raise MazeError(f"{path}: expected exactly one start (2) and one goal (3)")
    try:
        return Maze(arr == 1, tuple(starts[0]), tuple(goals[0]))
    except MazeError as exc:
        raise MazeError(f"{path}: {exc}") from None


def save(maze: Maze, path: str | Path) -> None:
    """Write ``maze`` to ``path`` (.npy array, anything else text) atomically."""
    path = Path(path)
    fd, tmp = exclusive_temp(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            if path.suffix == ".npy":
                if maze.model == "cells":
                    arr = maze.walls.astype(np.int8)
                    arr[maze.start], arr[maze.goal] = 2, 3
                else:
                    if maze.walls.any() or maze.start != (0, 0) or maze.goal != (maze.size - 1,) * 2:
                        raise MazeError("a thin-wall .npy holds next_state only: no wall cells, start and goal "
                                        "in the corners; save as .txt instead")
                    arr = maze.transitions().astype(np.int32)
                np.save(fh, arr, allow_pickle=False)
            else:
                fh.write(maze_to_text(maze).encode())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load(path: str | Path) -> Maze:
    path = checked_path(path)
    if path.suffix == ".npy":
        return _load_npy(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise MazeError(f"cannot read maze file {path}: {exc}") from None
    return maze_from_text(text, source=str(path))


def file_digest(path: str | Path) -> str:
    """sha256 of a maze file's bytes: a run on a file maze is identified by what the file holds."""
    import hashlib
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise MazeError(f"cannot read maze file {path}: {exc.strerror}") from None
