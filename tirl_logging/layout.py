"""The run folder: names, atomic file writes, the manifest, the maze document, process identity.

Shared by the writer (``run_sink``) and the readers (``store``) so both agree on what a complete run is.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import os
import re
import shutil
import socket
import stat
import subprocess
import sys
import zlib
from functools import lru_cache
from pathlib import Path

import numpy as np

from tirl_core.spec.atomic_file import write_atomic
from tirl_core.spec.config import to_dict
from tirl_core.spec.records import error_label
from tirl_core.spec.state_layout import to_document as layout_document
from tirl_core.spec.text import one_line

from .errors import StoreError

MANIFEST = "run.json"
MAZE = "maze.json"
RECORDING = "recording.rrd"
TABLE_FILES = {"steps": "steps.parquet", "episodes": "episodes.parquet", "maps": "maps.parquet"}
PART_SUFFIX = ".part"        # a table while it is written
PARTIAL_SUFFIX = ".partial"  # a table of a failed run (closed, readable, outside result globs)
TMP_PREFIX = ".tmp-"
OLD_PREFIX = ".old-"

STATUS_RUNNING, STATUS_COMPLETE, STATUS_FAILED, STATUS_STALE = "running", "complete", "failed", "stale"

# Folder names come from the config (experiment) and the run id: keep them plain names.
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+=-]{0,199}$")


def check_name(value: str, what: str) -> str:
    if not isinstance(value, str) or not _SAFE_NAME.match(value) or ".." in value:
        raise StoreError(f"{what} {value!r} cannot name a store folder "
                         "(letters, digits and . _ + = - only, no '..', not starting with a dot)")
    return value


def inside(root: Path, path: Path) -> bool:
    """True when ``path`` (symlinks resolved) lies inside ``root``."""
    try:
        return path.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):
        return False


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


# ----------------------------------------------------------------------------- atomic writes

def write_json(path: Path, data: dict) -> None:
    """Write then rename (``atomic_file``: never through a planted temporary name), so a reader never
    sees half a file; a failed write (a full disk) leaves no half file behind."""
    write_atomic(path, json.dumps(data, indent=1, default=_json_default))


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# ----------------------------------------------------------------------------- reading inside the store

# Nothing a reader opens is trusted: it is found under the store root without following a symlink
# at any level (the writer refuses symlinked folders by the same rule), must be a regular file
# (a FIFO would block, a device never ends), and is read up to a cap.
SYMLINK_RULE = "the store never follows symlinks"
MANIFEST_MAX_BYTES = 16 << 20  # a manifest is ~3 KB; a mask zone of many cells in its config makes it larger
MAZE_MAX_BYTES = 256 << 20     # maze.json of a 1000x1000 maze, 8 teachers and a long optimal path: ~40 MB
JSON_MAX_DEPTH = 32            # the deepest store document (config.teachers.N.zones.N.cells.N.N) is 8 deep


def _below(root: Path, path: Path) -> list[str]:
    """The components of ``path`` below ``root`` (lexically: no '..', no '.'), or a StoreError."""
    try:
        parts = Path(os.path.abspath(path)).relative_to(Path(os.path.abspath(root))).parts
    except ValueError:
        raise StoreError(f"{path} lies outside the store {root}") from None
    if not parts or any(p in ("..", ".") for p in parts):
        raise StoreError(f"{path} does not name a file inside the store {root}")
    return list(parts)


def _refusal(path: Path, exc: OSError, what: str) -> StoreError:
    if os.path.islink(path):
        return StoreError(f"{path} is a symlink: {SYMLINK_RULE}")
    if isinstance(exc, FileNotFoundError):
        return StoreError(f"{path}: missing")
    return StoreError(f"{path}: cannot open {what} ({exc.strerror or exc})")


def open_in_store(root: Path, path: Path) -> int:
    """A read-only descriptor of the regular file ``path`` under ``root``, opened one component at a
    time without following symlinks (a symlinked folder or file is refused, not resolved)."""
    parts = _below(root, path)
    try:
        fd = os.open(root, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as exc:
        raise StoreError(f"store root {root}: cannot open ({exc.strerror or exc})") from None
    here = Path(root)
    try:
        for part in parts[:-1]:
            here = here / part
            try:
                nxt = os.open(part, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW, dir_fd=fd)
            except OSError as exc:
                raise _refusal(here, exc, "folder") from None
            os.close(fd)
            fd = nxt
        try:  # O_NONBLOCK: opening a FIFO must not wait for a writer
            out = os.open(parts[-1], os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK, dir_fd=fd)
        except OSError as exc:
            raise _refusal(Path(path), exc, "file") from None
    finally:
        os.close(fd)
    mode = os.fstat(out).st_mode
    if not stat.S_ISREG(mode):
        os.close(out)
        kind = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else \
            "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file"
        raise StoreError(f"{path} is {kind}, not a regular file")
    return out


def check_file(root: Path, path: Path) -> os.stat_result:
    """The stat of ``path`` if it is a regular file reachable under ``root`` without a symlink."""
    fd = open_in_store(root, path)
    try:
        return os.fstat(fd)
    finally:
        os.close(fd)


def read_in_store(root: Path, path: Path, max_bytes: int) -> bytes:
    fd = open_in_store(root, path)
    try:
        size = os.fstat(fd).st_size
        if size > max_bytes:
            raise StoreError(f"{path}: {size:,} bytes, more than the {max_bytes:,} such a file can hold")
        with os.fdopen(os.dup(fd), "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise StoreError(f"{path}: cannot read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:  # grew while read
        raise StoreError(f"{path}: more than the {max_bytes:,} bytes such a file can hold")
    return data


def read_head(root: Path, path: Path, n: int) -> bytes:
    """The first ``n`` bytes of a regular file inside the store (magic numbers)."""
    fd = open_in_store(root, path)
    try:
        return os.read(fd, n)
    except OSError as exc:
        raise StoreError(f"{path}: cannot read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def json_depth(data) -> int:
    """Nesting depth of a parsed JSON value, without recursion."""
    deepest, stack = 0, [(data, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, dict):
            value = list(value.values())
        if isinstance(value, list):
            deepest = max(deepest, depth)
            stack.extend((v, depth + 1) for v in value if isinstance(v, (dict, list)))
    return deepest


def read_json(root: Path, path: Path, max_bytes: int = MANIFEST_MAX_BYTES, max_depth: int | None = JSON_MAX_DEPTH) -> dict:
    """A JSON object from a regular file inside the store: capped, nesting-bounded (``max_depth``
    None: the caller checks every value it uses), one-line errors."""
    raw = read_in_store(root, path, max_bytes)
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StoreError(f"{path}: unreadable JSON ({type(exc).__name__}: {one_line(str(exc))})") from None
    except RecursionError:
        raise StoreError(f"{path}: JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise StoreError(f"{path}: expected a JSON object")
    if max_depth is not None and json_depth(data) > max_depth:
        raise StoreError(f"{path}: JSON nested more than {max_depth} levels deep")
    return data


def store_folder(root: Path, path: Path) -> Path:
    """``path`` (a folder under ``root``) for the writer: refused when it, or a folder above it inside
    the store, is a symlink or not a folder (the readers would not see what is written there)."""
    here = Path(root)
    for part in _below(root, path):
        here = here / part
        if os.path.islink(here):
            raise StoreError(f"{here} is a symlink: {SYMLINK_RULE}; write to a store without symlinks")
        if os.path.lexists(here) and not os.path.isdir(here):
            raise StoreError(f"{here} is not a folder")
    return path


def make_store_folder(root: Path, path: Path) -> Path:
    """``path`` under ``root`` created one folder at a time, each checked by ``store_folder``'s rule
    (the store's own folders, ``.launches``, ``.teach``, ``.sweeps``, ``.locks``, designs, are never a
    path out of it); a StoreError in one line otherwise."""
    here = Path(root)
    try:
        here.mkdir(parents=True, exist_ok=True)      # the root itself is the caller's choice
    except OSError as exc:
        raise StoreError(f"cannot create the store {root}: {exc.strerror or exc}") from None
    for part in _below(root, path):
        here = here / part
        try:
            os.mkdir(here)
        except FileExistsError:
            pass
        except OSError as exc:
            raise StoreError(f"cannot create {here}: {exc.strerror or exc}") from None
        store_folder(root, here)
    return path


def make_output_folder(root: Path, path: Path) -> Path:
    """A folder a command writes its output to (``tirl reproduce``'s report): under the store's
    symlink rule (``make_store_folder``) when it lies in the store as written, so a planted
    ``<store>/report`` link never sends the report elsewhere; anywhere else, created as asked."""
    root, path = Path(os.path.abspath(root)), Path(os.path.abspath(path))
    if path.is_relative_to(root):
        return make_store_folder(root, path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"cannot create {path}: {exc.strerror or exc}") from None
    return path


# ----------------------------------------------------------------------------- process identity

def _pid_start(pid: int) -> int | None:
    """Start time of a process in clock ticks (Linux), to tell a live writer from a reused pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _is_zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return False


def process_identity() -> dict:
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "pid_start": _pid_start(pid)}


def writer_alive(manifest: dict) -> bool:
    """Is the process that wrote a 'running' manifest still there? Unknown hosts count as alive."""
    if manifest.get("host") != socket.gethostname():
        return True
    pid = manifest.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    if _is_zombie(pid):  # killed, not yet reaped (an orphan whose new parent does not reap): dead
        return False
    start = manifest.get("pid_start")
    return start is None or _pid_start(pid) in (None, start)


def remove_dead_attempts(root: Path, final: Path, document: str) -> None:
    """Once ``final`` is stored, the earlier attempts at it killed mid-write (hidden
    ``.tmp-<name>-<pid>`` folders whose ``document`` says running by a process that is gone, or
    holds nothing) are garbage: removing them makes a resumed store the same as an uninterrupted one."""
    for attempt in final.parent.glob(f"{TMP_PREFIX}{final.name}-*"):
        if attempt.is_symlink():  # not ours to remove, nor to read through
            continue
        try:
            doc = read_json(root, attempt / document)
        except StoreError:
            doc = {}
        if doc.get("status") == STATUS_RUNNING and writer_alive(doc):
            continue
        shutil.rmtree(attempt, ignore_errors=True)


# ----------------------------------------------------------------------------- provenance

@lru_cache(maxsize=1)
def versions() -> dict:
    return dict(_versions())


@lru_cache(maxsize=1)
def _versions() -> dict:
    """Once per process: each lookup scans the installed distributions (~1 ms apiece)."""
    from importlib import metadata
    out = {"python": sys.version.split()[0]}
    for dist in ("numpy", "numba", "pyarrow", "polars", "rerun-sdk", "tirl"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


@lru_cache(maxsize=1)
def git_state() -> dict:
    """Commit of the source tree (once per process: a subprocess per run would cost a run's time)."""
    src = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit or None, "dirty": dirty if commit else None}


# ----------------------------------------------------------------------------- maze document

def _text_rows(codes: np.ndarray, alphabet: bytes) -> list[str]:
    """One character per cell, ``alphabet[code]``, a string per row (a table lookup: the per-cell
    Python loop this replaces took ~10 ms of a 60x60 run's start)."""
    chars = np.frombuffer(alphabet, dtype=np.uint8)[np.asarray(codes, dtype=np.intp)]
    return [row.tobytes().decode("ascii") for row in np.atleast_2d(chars)]


def _rows(mask: np.ndarray, on: str) -> list[str]:
    return _text_rows(np.asarray(mask, dtype=bool), ("." + on).encode("ascii"))


def _edge_rows(east: np.ndarray, south: np.ndarray) -> list[str]:
    """One digit per cell: 1 a wall on its east side, 2 on its south side, 3 both (outer border included)."""
    digits = east.astype(np.uint8) + 2 * south.astype(np.uint8)
    return _text_rows(digits, b"0123")


def parse_edge_rows(rows: list, n: int, where: str) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(rows, list) or len(rows) != n or any(
            not isinstance(r, str) or len(r) != n or not set(r) <= set("0123") for r in rows):
        raise StoreError(f"{where}: expected {n} rows of {n} digits 0-3")
    digits = np.array([[int(ch) for ch in r] for r in rows], dtype=np.uint8)
    return (digits & 1).astype(bool), (digits & 2).astype(bool)


def _action_rows(optimal: np.ndarray, n: int) -> list[str]:
    """One hex digit per cell: bit a set when action a is optimal there."""
    bits = (optimal.astype(np.uint8) << np.arange(optimal.shape[1], dtype=np.uint8)).sum(axis=1)
    if bits.max(initial=0) > 15:   # more than four actions: several hex digits to a cell
        return ["".join(f"{int(v):x}" for v in row) for row in bits.reshape(n, n)]
    return _text_rows(bits.reshape(n, n), b"0123456789abcdef")


def parse_action_rows(rows: list, n: int, where: str) -> np.ndarray:
    if not isinstance(rows, list) or len(rows) != n or any(
            not isinstance(r, str) or len(r) != n or not set(r) <= set("0123456789abcdef") for r in rows):
        raise StoreError(f"{where}: expected {n} rows of {n} hex digits")
    bits = np.array([[int(ch, 16) for ch in r] for r in rows], dtype=np.uint8)
    return ((bits[..., None] >> np.arange(4, dtype=np.uint8)) & 1).astype(bool)


def wall_segments(east: np.ndarray, south: np.ndarray) -> np.ndarray:
    """Interior walls between cells as line segments ``(x0, y0, x1, y1)`` in cell units (x = col, y = row).

    Collinear neighbouring walls are joined, so a 60x60 maze draws ~1,900 lines instead of ~3,200;
    the outer border is not included (drawers frame the maze themselves).
    """
    n = east.shape[0]
    if not n:
        return np.zeros((0, 4), dtype=np.int32)
    out = []
    for vertical, walls in ((True, east[:, :-1].T), (False, south[:-1, :])):
        # per grid line (x = line + 1 or y = line + 1), the runs of walls: where the padded row steps up / down
        padded = np.zeros((walls.shape[0], walls.shape[1] + 2), dtype=np.int8)
        padded[:, 1:-1] = walls
        step = np.diff(padded, axis=1)
        line, start = np.nonzero(step == 1)     # row-major: line by line, runs in order
        _, end = np.nonzero(step == -1)
        at = line + 1
        out.append(np.stack((at, start, at, end) if vertical else (start, at, end, at), axis=1))
    return np.concatenate(out).astype(np.int32).reshape(-1, 4)


def maze_document(meta) -> dict:
    """maze.json: the environment and every teacher's zones and schedule, readable without the engine."""
    maze = meta.env.maze
    if maze is None:
        return env_document(meta)
    n = maze.size
    teachers = _teacher_entries(meta, (n, n), maze.zone_report)
    return {
        "size": n, "model": maze.model, "walls": _rows(maze.walls, "#"),
        "edge_walls": _edge_rows(maze.east, maze.south), "start": list(maze.start), "goal": list(maze.goal),
        "optimal_path": [list(map(int, c)) for c in meta.env.path],
        "optimal_actions": _action_rows(maze.optimal_actions(), n), "teachers": teachers,
        "layout": layout_document(meta.env.layout),
    }


def encode_map(values: np.ndarray) -> str:
    """A float map as text: base64 of zlib-compressed little-endian float32, row after row (NaN: no
    value). The one map encoding of the store's documents: maze.json's correctness, progress.json's
    trust maps. A uniform or two-level map, the usual correctness, compresses to a few dozen bytes."""
    return base64.b64encode(zlib.compress(np.ascontiguousarray(values, dtype="<f4").tobytes(), 6)).decode("ascii")


def decode_map(text: str, n: int | tuple[int, int], where: str) -> np.ndarray:
    """encode_map's text back to the (n, n) (or (rows, cols)) float32 map; the caller checks its values."""
    n_rows, n_cols = (n, n) if isinstance(n, int) else n
    want = 4 * n_rows * n_cols
    try:
        # at most one byte more than a map holds: a hostile document cannot inflate into memory
        raw = zlib.decompressobj().decompress(base64.b64decode(text.encode("ascii"), validate=True), want + 1)
    except (ValueError, zlib.error, AttributeError) as exc:
        raise StoreError(f"{where}: not an encoded map ({type(exc).__name__})") from None
    if len(raw) != want:
        raise StoreError(f"{where}: {len(raw)}{'+' if len(raw) > want else ''} bytes, expected {want} for a "
                         f"{n_rows}x{n_cols} map")
    return np.frombuffer(raw, dtype="<f4").reshape(n_rows, n_cols)


def parse_correctness(segments: list | None, n: int | tuple[int, int], where: str) -> list[tuple[int, np.ndarray]] | None:
    """maze.json's teachers[k].correctness as [(start_episode, (n, n) float32)] (the document's grid
    shape); None when absent (stores written before the error models)."""
    if segments is None:
        return None
    if (not isinstance(segments, list) or not segments
            or not all(isinstance(s, dict) and isinstance(s.get("values"), str) for s in segments)):
        raise StoreError(f"{where}: expected a list of segments {{start_episode, values}}")
    starts = [s.get("start_episode") for s in segments]
    if (not all(isinstance(e, int) and not isinstance(e, bool) and e >= 0 for e in starts)
            or starts != sorted(set(starts))):
        raise StoreError(f"{where}: start_episode values {str(starts)[:80]} must be increasing integers >= 0")
    out = []
    for i, s in enumerate(segments):
        values = decode_map(s["values"], n, f"{where}.{i}")
        if not (np.isfinite(values) & (values >= 0) & (values <= 1)).all():
            raise StoreError(f"{where}.{i}: a correctness outside [0, 1]")
        out.append((s["start_episode"], values))
    return out


def correctness_at(segments: list[tuple[int, np.ndarray]], episode: int) -> np.ndarray:
    """The correctness map in force at ``episode`` (the last segment that started at or before it)."""
    current = segments[0][1]
    for start, values in segments:
        if start > episode:
            break
        current = values
    return current


def _teacher_entries(meta, shape: tuple[int, int], report) -> list[dict]:
    tt, cfg = meta.teachers, meta.config
    horizon = cfg.train.episodes or cfg.train.max_episodes
    out = []
    for k in range(tt.n_teachers):
        starts = tt.phase_starts[k]
        behaviours = [p.behaviour for p in cfg.teachers[k].schedule]
        phases = [{"start_episode": int(s), "end_episode": int(starts[i + 1]) if i + 1 < len(starts) else None,
                   "behaviour": behaviours[i], "zones_active": behaviours[i] == "erroneous"}
                  for i, s in enumerate(starts)]
        out.append({
            "index": k, "name": tt.names[k], "zones": tt.geometries[k],
            "zone_mask": _rows(tt.zone[k].reshape(shape), "z"), "schedule": phases,
            "p_instruction": float(tt.p_instruction[k]), "p_feedback": float(tt.p_feedback[k]),
            "zone_report": report(tt.zone[k]) if tt.zone[k].any() else None,
            "error": {"model": cfg.teachers[k].error.model, "label": error_label(cfg.teachers[k].error),
                      "config": to_dict(cfg.teachers[k].error)},
            "correctness": [{"start_episode": e, "values": encode_map(values.reshape(shape))}
                            for e, values in tt.correctness_segments(k, horizon)],
        })
    return out


def env_document(meta) -> dict:
    """maze.json of a Gymnasium env (config env.id = gym:<ID>): the maze document's keys on the env's
    grid ``shape`` (rows, cols), or on one row of states (1, S) when it has none (``env.grid`` null),
    plus ``env``: what drawing and reading need (states, actions, cell letters, the expert)."""
    env = meta.env
    shape = tuple(env.shape)
    return {
        "size": env.size, "shape": list(shape), "model": "gym", "walls": _rows(env.walls, "#"),
        "start": list(map(int, env.start)), "goal": list(map(int, env.goal)),
        "optimal_path": [list(map(int, c)) for c in meta.env.path],
        "teachers": _teacher_entries(meta, shape, lambda mask: None),
        "env": {"kind": "gym", "id": env.name, "kwargs": json.loads(meta.config.env.kwargs),
                "reward_scale": meta.config.env.reward_scale, "n_states": env.n_states,
                "n_actions": env.n_actions, "action_names": list(env.action_names),
                "grid": list(shape) if env.has_grid else None, "cells": list(env.cells),
                "stochastic": bool(env.stochastic), "success_steps": int(env.success_steps),
                "cut_steps": int(env.cut_steps),
                "optimal_actions": [np.flatnonzero(row).tolist() for row in env.opt]},
        "layout": layout_document(env.layout),   # how the states are drawn: readers never guess
    }


def parse_rows(rows: list, n: int | tuple[int, int], on: str, where: str) -> np.ndarray:
    """``n`` rows of ``n`` characters (or a (rows, cols) shape) -> bool array where the character is ``on``."""
    n_rows, n_cols = (n, n) if isinstance(n, int) else n
    if not isinstance(rows, list) or len(rows) != n_rows or any(not isinstance(r, str) or len(r) != n_cols for r in rows):
        raise StoreError(f"{where}: expected {n_rows} rows of {n_cols} characters")
    return np.array([[ch == on for ch in r] for r in rows], dtype=bool)
