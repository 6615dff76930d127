"""A maze file as a config names it (``maze.generator = "file"``): the formats' bounds, the maze
error type, and how large a maze a file describes, read from the file's shape alone.

``load_config`` takes the maze size from the file (the file, not the default, says how large the
maze is) without building the maze; ``tirl_core.env.maze_formats`` parses the whole file into a
``Maze`` with the same bounds and the same size rule. Formats: docs in ``maze_formats``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .fields import MAX_MAZE_SIZE
from .text import ConfigError

MAX_FILE_BYTES = 16 << 20    # a 1000x1000 thin-wall drawing is ~6 MB


class MazeError(ConfigError):
    """A maze (or maze file) is invalid; one line naming the file and the problem."""


def checked_path(path: str | Path) -> Path:
    """``path`` if it is a regular file no larger than a maze file may be."""
    path = Path(path)
    if not path.is_file():
        raise MazeError(f"maze file {path} does not exist or is not a regular file")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise MazeError(f"{path}: {path.stat().st_size} bytes is larger than a maze file may be ({MAX_FILE_BYTES})")
    return path


def text_grid_size(lines: list[str], source: str) -> tuple[int, bool]:
    """(size, thin) of a text maze from its non-blank lines: a thin-wall drawing (``+--+``) has
    2n+1 lines, a wall-cell drawing n lines."""
    if not lines:
        raise MazeError(f"{source}: empty maze file")
    thin = lines[0].startswith("+")
    size = (len(lines) - 1) // 2 if thin else len(lines)
    if size > MAX_MAZE_SIZE:
        raise MazeError(f"{source}: {size}x{size} cells is larger than the largest maze ({MAX_MAZE_SIZE})")
    return size, thin


def array_grid_size(shape: tuple, source: str) -> int:
    """The maze size of a ``.npy`` maze array of this shape: (n*n, 4) next_state or (n, n) cells."""
    if len(shape) == 2 and shape[1] == 4 and shape[0] != 4:
        n = math.isqrt(shape[0])
        if n * n != shape[0] or not 1 <= n <= MAX_MAZE_SIZE:
            raise MazeError(f"{source}: {shape[0]} states is not a square maze of at most "
                            f"{MAX_MAZE_SIZE}x{MAX_MAZE_SIZE} cells")
        return n
    if len(shape) != 2 or shape[0] != shape[1]:
        raise MazeError(f"{source}: a maze array is (n*n, 4) next_state, or (n, n) with 0 free, 1 wall, "
                        "2 start, 3 goal")
    if shape[0] > MAX_MAZE_SIZE:
        raise MazeError(f"{source}: {shape[0]}x{shape[0]} cells is larger than the largest maze ({MAX_MAZE_SIZE})")
    return shape[0]


def described_size(path: str | Path) -> int:
    """How large a maze the file at ``path`` describes (its contents are checked when it is built)."""
    path = checked_path(path)
    if path.suffix == ".npy":
        try:
            with open(path, "rb") as fh:
                version = np.lib.format.read_magic(fh)
                read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                               else np.lib.format.read_array_header_2_0)
                shape, _, _ = read_header(fh)
        except (ValueError, OSError, EOFError) as exc:
            raise MazeError(f"{path}: not a maze array ({exc})") from None
        return array_grid_size(shape, str(path))
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise MazeError(f"cannot read maze file {path}: {exc}") from None
    return text_grid_size([ln for ln in text.splitlines() if ln.strip()], str(path))[0]
