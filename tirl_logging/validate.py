"""Typed checks of the store's documents before any reader uses a value of them.

A store is anyone's folder: a manifest or maze document may be hand-edited, copied, truncated or
made to hurt. Every field a reader uses is checked here for its type and range, and a run's
identity is its folder (``<experiment>/<run_id>``), never what its manifest claims. A failed check
is one StoreError line naming the file, the field and what is wrong; the store lists the run as
``corrupt`` with that reason and every other run keeps working.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from tirl_core.spec.config import (EnvConfig, MazeConfig, PhaseConfig, RunConfig, TeacherConfig, ZoneConfig, from_dict,
                                   validate)
from tirl_core.spec.fields import MAX_EPISODES, MAX_MAZE_SIZE, MAX_NAME_LENGTH, MAX_TEACHERS
from tirl_core.spec.text import ConfigError
from tirl_core.spec.records import ACTION_NAMES
from tirl_core.spec.state_layout import KIND_CODES, StateLayout, from_document, grid_layout

from . import layout as L
from . import schema as S
from .errors import StoreError

STATUSES = (L.STATUS_RUNNING, L.STATUS_COMPLETE, L.STATUS_FAILED)
REQUIRED = ("schema_version", "run_id", "experiment", "seed", "status", "key", "config", "n_teachers")
REQUIRED_COMPLETE = ("episodes", "total_steps", "converged", "final_streak")
MAX_STEPS = 2**62  # a step count no run reaches, far below what an int64 column holds
MAX_STATES = MAX_MAZE_SIZE ** 2  # the largest grid a run can index (the maze's; a gym env's states)
MAX_ACTIONS = 127  # the action column is int8
_TYPES = {"int": int, "str": str, "dict": dict, "bool": bool, "float": float, "list[str]": list}


# A value the config bounds (a seed, a maze size, a zone's width, the number of phases) is checked
# against that field's own bounds: the metadata ``param`` gave it in tirl_core.spec.config.
@lru_cache(maxsize=None)
def _param(cls: type, name: str) -> dict:
    """The metadata of config field ``cls.name``: its doc, choices and bounds."""
    return next(f.metadata for f in dataclasses.fields(cls) if f.name == name)


@lru_cache(maxsize=None)
def _int_range(cls: type, name: str) -> tuple[int, int]:
    """The inclusive range of integer config field ``cls.name`` (an exclusive bound moves one inside)."""
    meta = _param(cls, name)
    low = meta["ge"] if meta["ge"] is not None else meta["gt"] + 1
    high = meta["le"] if meta["le"] is not None else meta["lt"] - 1
    return int(low), int(high)


def _max_len(cls: type, name: str) -> int:
    """Most characters of a string config field, most items of a list one."""
    return _param(cls, name)["max_len"]


_PHASE_BEHAVIOURS = _param(PhaseConfig, "behaviour")["choices"]
_ZONE_KINDS = _param(ZoneConfig, "kind")["choices"]
_MAZE_MODELS = _param(MazeConfig, "model")["choices"]


def manifest_types() -> dict[str, str]:
    """Field -> type name, from the documented manifest fields (schema.MANIFEST_FIELDS)."""
    out = {}
    for names, types, _ in S.MANIFEST_FIELDS:
        for name, tp in zip(names.split(" / "), types.split(" / ")):
            out[name] = tp
    return out


MANIFEST_TYPES = manifest_types()


def _fail(path: Path, field: str, what: str) -> StoreError:
    return StoreError(f"{path}: {field} {what}")


def _typed(path: Path, field: str, value: Any, tp: str) -> None:
    want = _TYPES[tp]
    if want is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif want is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    else:
        ok = isinstance(value, want)
    if tp == "list[str]" and ok:
        ok = all(isinstance(v, str) for v in value)
    if not ok:
        raise _fail(path, field, f"must be {'a finite number' if want is float else tp}, got {_shown(value)}")


def _shown(value: Any) -> str:
    return L.one_line(repr(value), 60)


def _int_in(path: Path, field: str, value: Any, lo: int, hi: int) -> int:
    _typed(path, field, value, "int")
    if not lo <= value <= hi:
        raise _fail(path, field, f"must be in [{lo}, {hi}], got {_shown(value)}")
    return value


# A writer's hidden working name: group 1 the run id it holds (``.tmp-<run_id>-<pid>``, ``.old-<run_id>-<pid>``).
ATTEMPT_NAME = rf"^(?:{re.escape(L.TMP_PREFIX)}|{re.escape(L.OLD_PREFIX)})(.+)-[0-9]+$"


def identity(folder: Path) -> str:
    """The run id a folder stands for: its name, or the id inside a writer's hidden working name
    (``ATTEMPT_NAME``). A StoreError when it names no run."""
    name = folder.name
    attempt = re.fullmatch(ATTEMPT_NAME, name)   # (fullmatch: a "$" of re also matches before a final newline)
    if attempt:
        return L.check_name(attempt.group(1), "run id")
    if name.startswith("."):
        raise StoreError(f"{folder}: a hidden folder that is no run attempt ({L.TMP_PREFIX}<run_id>-<pid>)")
    return L.check_name(name, "run folder name")


def check_manifest(manifest: dict, path: Path) -> dict:
    """``manifest`` (read from ``path`` = <root>/<experiment>/<folder>/run.json) if every field is
    well typed and in range and it belongs to its folder, else a StoreError naming the first problem."""
    folder = path.parent
    for field in REQUIRED:
        if manifest.get(field) is None:
            raise _fail(path, field, "is missing")
    if manifest.get("status") == L.STATUS_COMPLETE:
        for field in REQUIRED_COMPLETE:
            if manifest.get(field) is None:
                raise _fail(path, field, "is missing (a complete run has it)")
    for field, tp in MANIFEST_TYPES.items():
        if manifest.get(field) is not None:
            _typed(path, field, manifest[field], tp)
    if manifest["status"] not in STATUSES:
        raise _fail(path, "status", f"must be one of {', '.join(STATUSES)}, got {_shown(manifest['status'])}")
    outcome = manifest.get("outcome")
    if outcome is not None and not (outcome.isidentifier() and outcome.islower() and len(outcome) <= 40):
        raise _fail(path, "outcome", f"is not an engine outcome: {_shown(outcome)}")
    _int_in(path, "seed", manifest["seed"], *_int_range(RunConfig, "seed"))
    _int_in(path, "n_teachers", manifest["n_teachers"], 0, MAX_TEACHERS)
    for field, hi in (("episodes", MAX_EPISODES), ("total_steps", MAX_STEPS), ("final_streak", MAX_EPISODES),
                      ("pid", 2**62), ("pid_start", 2**62)):
        if manifest.get(field) is not None:
            _int_in(path, field, manifest[field], 0, hi)
    if manifest.get("wall_time_s") is not None and manifest["wall_time_s"] < 0:
        raise _fail(path, "wall_time_s", f"must be >= 0, got {_shown(manifest['wall_time_s'])}")
    for field in ("started", "finished", "host"):
        if manifest.get(field) is not None and len(manifest[field]) > 255:
            raise _fail(path, field, f"is {len(manifest[field]):,} characters long")
    # identity: the folder, not the manifest's word
    run_id, experiment = manifest["run_id"], manifest["experiment"]
    if identity(folder) != run_id:
        raise _fail(path, "run_id", f"{_shown(run_id)} is not its folder's run id {folder.name!r} (a copied or "
                                    "renamed run)")
    if folder.parent.name != experiment:
        raise _fail(path, "experiment", f"{_shown(experiment)} is not its folder {folder.parent.name!r}")
    _check_key(manifest, path)
    try:
        cfg = validate(from_dict(RunConfig, manifest["config"]))
    except ConfigError as exc:
        raise StoreError(f"{path}: config: {L.one_line(str(exc), 300)}") from None
    if (cfg.experiment, cfg.seed, len(cfg.teachers)) != (experiment, manifest["seed"], manifest["n_teachers"]):
        raise _fail(path, "config", "does not match the manifest's experiment, seed or n_teachers")
    size = manifest["key"]["maze_size"]
    if cfg.env.is_gym and size != 0:
        raise _fail(path, "key.maze_size", f"{size} for a gym env (0 expected)")
    if not cfg.env.is_gym and size != cfg.maze.size:
        raise _fail(path, "key.maze_size", f"{size} is not config maze.size {cfg.maze.size}")
    return manifest


def _check_key(manifest: dict, path: Path) -> None:
    key = manifest["key"]
    for col in S.KEY_COLUMNS:
        field, value = f"key.{col.name}", key.get(col.name)
        if value is None:
            if col.name == "sparsity" and manifest["n_teachers"] == 0:
                continue
            raise _fail(path, field, "is missing")
        if col.dtype == pl.String:
            _typed(path, field, value, "str")
            if len(value) > MAX_TEACHERS * (MAX_NAME_LENGTH + 1):
                raise _fail(path, field, f"is {len(value):,} characters long")
        elif col.dtype.is_float():
            _typed(path, field, value, "float")
        else:
            _typed(path, field, value, "int")
    if key["maze_size"] != 0:   # 0: a gym env (its grid is in maze.json)
        _int_in(path, "key.maze_size", key["maze_size"], *_int_range(MazeConfig, "size"))
    sparsity = _param(TeacherConfig, "sparsity")
    if key["sparsity"] is not None and not sparsity["ge"] <= key["sparsity"] <= sparsity["le"]:
        raise _fail(path, "key.sparsity", f"must be in [{sparsity['ge']}, {sparsity['le']}], "
                                          f"got {_shown(key['sparsity'])}")
    for name in ("run_id", "experiment", "seed", "n_teachers"):
        if key[name] != manifest[name]:
            raise _fail(path, f"key.{name}", f"{_shown(key[name])} differs from the manifest's {name}")


# ----------------------------------------------------------------------------- maze document

def _cell(path: Path, field: str, value: Any, shape: tuple[int, int]) -> tuple[int, int]:
    if not (isinstance(value, (list, tuple)) and len(value) == 2):
        raise _fail(path, field, f"must be a [row, col] cell, got {_shown(value)}")
    return (_int_in(path, field, value[0], 0, shape[0] - 1), _int_in(path, field, value[1], 0, shape[1] - 1))


def read_maze(root: Path, folder: Path, size: int, n_teachers: int) -> dict:
    """The maze document of a run folder (the maze, or a gym env's grid), parsed (``Store.maze``)
    and checked (``check_maze``)."""
    path = folder / L.MAZE
    doc = L.read_json(root, path, L.MAZE_MAX_BYTES, max_depth=None)  # check_maze checks each value
    try:
        n = int(doc["size"])
        shape = tuple(int(v) for v in doc.get("shape", (n, n)))   # a gym env: its grid, or (1, S)
        if len(shape) != 2 or not 1 <= shape[0] * shape[1] <= MAX_STATES or min(shape) < 1:
            raise ValueError(f"shape {shape} is no grid of 1 to {MAX_STATES:,} cells")
        teachers = [{
            "index": t["index"], "name": t["name"], "zones": t["zones"],
            "zone_mask": L.parse_rows(t["zone_mask"], shape, "z", f"{path}: teachers.{i}.zone_mask"),
            "schedule": t["schedule"], "p_instruction": t.get("p_instruction"), "p_feedback": t.get("p_feedback"),
            "zone_report": t.get("zone_report"), "error": _check_error(t.get("error"), path, i),
            "correctness": L.parse_correctness(t.get("correctness"), shape, f"{path}: teachers.{i}.correctness"),
        } for i, t in enumerate(doc["teachers"])]
        walls = L.parse_rows(doc["walls"], shape, "#", f"{path}: walls")
        if "edge_walls" in doc:
            east, south = L.parse_edge_rows(doc["edge_walls"], n, f"{path}: edge_walls")
        else:  # a store of the wall-cell maze, or a gym env: no wall between cells but the border
            east, south = np.zeros(shape, dtype=bool), np.zeros(shape, dtype=bool)
            east[:, -1] = south[-1, :] = True
        optimal = (L.parse_action_rows(doc["optimal_actions"], n, f"{path}: optimal_actions")
                   if "optimal_actions" in doc else None)
        env = _check_env(doc.get("env"), path, shape)
        if env is not None:   # a gym env: the expert's actions per state, on the grid shape
            optimal = np.zeros((*shape, env["n_actions"]), dtype=bool)
            for s, acts in enumerate(env["optimal_actions"]):
                optimal[divmod(s, shape[1])][list(acts)] = True
        out = {"size": n, "shape": shape, "env": env,
               "action_names": tuple(env["action_names"]) if env is not None else ACTION_NAMES,
               "model": doc.get("model", "cells"), "walls": walls, "east": east, "south": south,
               "optimal_actions": optimal, "start": tuple(doc["start"]), "goal": tuple(doc["goal"]),
               "optimal_path": [tuple(c) for c in doc["optimal_path"]], "teachers": teachers}
        out["layout"] = _layout_of(doc, out, path)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise StoreError(f"{path}: not a maze document ({type(exc).__name__}: {L.one_line(str(exc), 200)})") from None
    return check_maze(out, path, size, n_teachers)


def _layout_of(doc: dict, out: dict, path: Path) -> StateLayout:
    """The document's state layout (``spec.state_layout``); a store written before layouts: its
    grid, wall cells and thin walls as a one-state-per-cell layout (what those runs drew)."""
    shape = out["shape"]
    if doc.get("layout") is None:
        kinds = np.where(out["walls"], KIND_CODES["wall"], KIND_CODES["free"])
        return grid_layout(kinds, start=out["start"], goals=(out["goal"],), east=out["east"], south=out["south"])
    layout = from_document(doc["layout"], f"{path}: layout")
    if layout.n_states != shape[0] * shape[1]:
        raise ValueError(f"layout: {layout.n_states} states, the tables' grid {shape} holds {shape[0] * shape[1]}")
    return layout


def _check_error(error: Any, path: Path, k: int) -> dict | None:
    """A teacher's error model as maze.json keeps it: {model, label, config}, or None (older stores)."""
    if error is None:
        return None
    if not (isinstance(error, dict) and isinstance(error.get("model"), str) and isinstance(error.get("label"), str)
            and isinstance(error.get("config", {}), dict)):
        raise _fail(path, f"teachers.{k}.error", "must be {model, label, config}")
    return {"model": L.one_line(error["model"], 40), "label": L.one_line(error["label"], 200),
            "config": error.get("config", {})}


def grid_of(maze: dict) -> tuple[int, int, int, int]:
    """(size, rows, cols, actions) of a checked maze document: what a run's tables can index."""
    rows, cols = maze["shape"]
    return maze["size"], rows, cols, len(maze["action_names"])


def _check_env(env: Any, path: Path, shape: tuple[int, int]) -> dict | None:
    """A gym env's description (docs/gymnasium.md), rebuilt from its checked keys only."""
    if env is None:
        return None
    if not isinstance(env, dict):
        raise _fail(path, "env", f"must be a table, got {_shown(env)}")
    n_states = _int_in(path, "env.n_states", env.get("n_states"), 1, MAX_STATES)
    if n_states != shape[0] * shape[1]:
        raise _fail(path, "env.n_states", f"{n_states} does not fill the grid {shape}")
    n_actions = _int_in(path, "env.n_actions", env.get("n_actions"), 1, MAX_ACTIONS)
    names = env.get("action_names")
    if not (isinstance(names, list) and len(names) == n_actions
            and all(isinstance(a, str) and a.isprintable() and len(a) <= MAX_NAME_LENGTH for a in names)):
        raise _fail(path, "env.action_names", f"must be {n_actions} printable names")
    opt = env.get("optimal_actions")
    if not (isinstance(opt, list) and len(opt) == n_states and all(isinstance(a, list) for a in opt)):
        raise _fail(path, "env.optimal_actions", f"must list the actions of each of {n_states} states")
    for s, acts in enumerate(opt):
        for a in acts:
            _int_in(path, f"env.optimal_actions.{s}", a, 0, n_actions - 1)
    grid = env.get("grid")
    if grid is not None and [int(v) if isinstance(v, int) else v for v in grid] != list(shape):
        raise _fail(path, "env.grid", f"{_shown(grid)} is not the shape {shape}")
    cells = env.get("cells", [])   # rows of cell letters, for drawing
    if not (isinstance(cells, list) and len(cells) <= shape[0]
            and all(isinstance(c, str) and c.isprintable() and len(c) <= shape[1] for c in cells)):
        raise _fail(path, "env.cells", f"must be at most {shape[0]} rows of at most {shape[1]} letters")
    kwargs = env.get("kwargs", {})
    longest = _max_len(EnvConfig, "kwargs")   # the config holds them as JSON text of at most this length
    if not isinstance(kwargs, dict) or L.json_depth(kwargs) > 8 or len(repr(kwargs)) > longest:
        raise _fail(path, "env.kwargs", "must be a small table of gymnasium.make arguments")
    out = {"kind": env.get("kind"), "id": env.get("id"), "kwargs": kwargs, "n_states": n_states,
           "n_actions": n_actions, "action_names": list(names), "grid": None if grid is None else list(shape),
           "cells": cells, "optimal_actions": opt}
    for key in ("kind", "id"):
        if not (isinstance(out[key], str) and out[key].isprintable() and len(out[key]) <= MAX_NAME_LENGTH):
            raise _fail(path, f"env.{key}", "must be printable text")
    for key, kind in (("reward_scale", "float"), ("stochastic", "bool"), ("success_steps", "int"),
                      ("cut_steps", "int")):
        if env.get(key) is not None:
            _typed(path, f"env.{key}", env[key], kind)
            out[key] = env[key]
    return out


def check_maze(maze: dict, path: Path, size: int, n_teachers: int) -> dict:
    """The parsed maze document (``Store.maze``) if every number indexes its grid (the n x n maze,
    or a gym env's rows x cols) and the teachers are those of the manifest, else a StoreError."""
    n, shape, gym = maze["size"], maze["shape"], maze["env"] is not None
    if gym and size != 0:
        raise _fail(path, "env", f"describes a gym env, the run's key says a maze of size {size}")
    if not gym and (n != size or shape != (n, n)):
        raise _fail(path, "size", f"{_shown(n)} (shape {shape}) is not the run's maze size {size}")
    if maze.get("model", "cells") not in (*_MAZE_MODELS, *(("gym",) if gym else ())):
        raise _fail(path, "model", f"must be one of {', '.join(_MAZE_MODELS)}, got {_shown(maze['model'])}")
    start = _cell(path, "start", maze["start"], shape)
    goal = _cell(path, "goal", maze["goal"], shape)
    walls = maze["walls"]
    for name, cell in (("start", start), ("goal", goal)):
        if walls[cell]:
            raise _fail(path, name, f"{cell} is a wall")
    n_cells = shape[0] * shape[1]
    if not isinstance(maze["optimal_path"], list) or len(maze["optimal_path"]) > n_cells:
        raise _fail(path, "optimal_path", "must be a list of at most as many cells as the grid")
    maze["optimal_path"] = [_cell(path, f"optimal_path.{i}", c, shape) for i, c in enumerate(maze["optimal_path"])]
    maze["start"], maze["goal"] = start, goal
    teachers = maze["teachers"]
    if len(teachers) != n_teachers:
        raise _fail(path, "teachers", f"lists {len(teachers)} teachers, the run has {n_teachers}")
    for k, t in enumerate(teachers):
        where = f"teachers.{k}"
        if t["index"] != k:
            raise _fail(path, f"{where}.index", f"{t['index']} is not {k}")
        name = t["name"]
        longest = _max_len(TeacherConfig, "name")
        if not isinstance(name, str) or len(name) > longest or not name.isprintable():
            raise _fail(path, f"{where}.name", f"must be printable text of at most {longest} characters")
        for prob in ("p_instruction", "p_feedback"):
            v = t.get(prob)
            if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 1):
                raise _fail(path, f"{where}.{prob}", f"must be a probability, got {_shown(v)}")
        report = t.get("zone_report")
        if report is not None:
            if not isinstance(report, dict):
                raise _fail(path, f"{where}.zone_report", f"must be a table, got {_shown(report)}")
            t["zone_report"] = {k: None if report[k] is None else
                                _int_in(path, f"{where}.zone_report.{k}", report[k], -MAX_STEPS, MAX_STEPS)
                                for k in ZONE_REPORT_KEYS if k in report}
        # rebuilt from the checked keys only: nothing unchecked (deeply nested, huge) reaches a reader
        t["zones"] = _check_zones(path, where, t["zones"], shape)
        t["schedule"] = _check_schedule(path, where, t["schedule"])
    return maze


ZONE_REPORT_KEYS = ("path_cells", "cells", "optimal_length", "avoiding_length", "detour_cost")  # maze.zone_report
_ZONE_KEYS = {"square": ("row", "col", "edge"), "diagonal": ("width", "offset"), "mask": ("cells",),
              "states": ("states",)}


def _check_zones(path: Path, where: str, zones: Any, shape: tuple[int, int]) -> list[dict]:
    most = _max_len(TeacherConfig, "zones")
    if not isinstance(zones, list) or len(zones) > most:
        raise _fail(path, f"{where}.zones", f"must be a list of at most {most} zones")
    n_cells = shape[0] * shape[1]
    for z, geo in enumerate(zones):
        field = f"{where}.zones.{z}"
        if not isinstance(geo, dict) or geo.get("kind") not in _ZONE_KINDS:
            raise _fail(path, field, f"must be a zone ({', '.join(_ZONE_KINDS)}), got {_shown(geo)}")
        if geo["kind"] == "square":
            edge = _int_in(path, f"{field}.edge", geo.get("edge"), _int_range(ZoneConfig, "edge")[0], min(shape))
            _int_in(path, f"{field}.row", geo.get("row"), 0, shape[0] - edge)
            _int_in(path, f"{field}.col", geo.get("col"), 0, shape[1] - edge)
        elif geo["kind"] == "diagonal":
            _int_in(path, f"{field}.width", geo.get("width"), *_int_range(ZoneConfig, "width"))
            _int_in(path, f"{field}.offset", geo.get("offset"), *_int_range(ZoneConfig, "offset"))
        else:
            key = _ZONE_KEYS[geo["kind"]][0]
            items = geo.get(key)
            if not isinstance(items, list) or len(items) > n_cells:
                raise _fail(path, f"{field}.{key}", "must be a list of at most as many items as the grid has cells")
            for i, c in enumerate(items):
                if key == "cells":
                    _cell(path, f"{field}.cells.{i}", c, shape)
                else:
                    _int_in(path, f"{field}.states.{i}", c, 0, n_cells - 1)
    return [{"kind": g["kind"], **{k: g[k] for k in _ZONE_KEYS[g["kind"]]}} for g in zones]


def _check_schedule(path: Path, where: str, schedule: Any) -> list[dict]:
    most = _max_len(TeacherConfig, "schedule")
    if not isinstance(schedule, list) or not 1 <= len(schedule) <= most:
        raise _fail(path, f"{where}.schedule", f"must be a list of 1 to {most} phases")
    for i, phase in enumerate(schedule):
        field = f"{where}.schedule.{i}"
        if not isinstance(phase, dict):
            raise _fail(path, field, f"must be a phase, got {_shown(phase)}")
        episodes = _int_range(PhaseConfig, "start_episode")   # a phase ends where the next one starts
        _int_in(path, f"{field}.start_episode", phase.get("start_episode"), *episodes)
        if phase.get("end_episode") is not None:
            _int_in(path, f"{field}.end_episode", phase["end_episode"], *episodes)
        if phase.get("behaviour") not in _PHASE_BEHAVIOURS:
            raise _fail(path, f"{field}.behaviour", f"must be one of {', '.join(_PHASE_BEHAVIOURS)}")
        if not isinstance(phase.get("zones_active", False), bool):
            raise _fail(path, f"{field}.zones_active", "must be true or false")
    return [{k: phase.get(k) for k in ("start_episode", "end_episode", "behaviour", "zones_active")}
            for phase in schedule]


# ----------------------------------------------------------------------------- checked once per file version

CACHE_ENTRIES = 200_000
CHECKED: dict[tuple, tuple] = {}                 # Parquet file versions that passed check_parquet_file: (rows, episodes)
MANIFESTS: dict[str, tuple[tuple, object]] = {}  # manifest path -> (version, checked manifest or its StoreError)
VERIFIED: dict[tuple, str | None] = {}           # file versions of a complete run -> None or the reason it is corrupt


def remember(cache: dict, key, value) -> None:
    if len(cache) >= CACHE_ENTRIES:
        cache.clear()
    cache[key] = value


def folder_versions(folder: Path) -> tuple:
    """The folder and the version (inode, size, mtime) of every file a result read opens."""
    out = [str(folder)]
    for name in (L.MANIFEST, L.MAZE, L.RECORDING, *L.TABLE_FILES.values()):
        try:
            st = os.lstat(folder / name)
            out.append((st.st_ino, st.st_size, st.st_mtime_ns, st.st_mode))
        except OSError:
            out.append(None)
    return tuple(out)


# ----------------------------------------------------------------------------- tables

def check_parquet_file(root: Path, path: Path, run_id: str, table: str, grid: tuple, n_teachers: int) -> int:
    """A truncated, foreign, borrowed or retyped file is a StoreError now, not a polars error (or
    another run's rows) deep inside someone's query. Checks, once per file version: a regular file
    inside the store, the magic bytes and footer length, then the footer (``check_parquet_metadata``:
    schema, run_id, ranges, decompressed size). Returns its row count; damage inside a file that
    keeps an honest footer surfaces as a polars error when read."""
    return checked_parquet(root, path, run_id, table, grid, n_teachers)[0]


def checked_parquet(root: Path, path: Path, run_id: str, table: str, grid: tuple, n_teachers: int) -> tuple:
    """``check_parquet_file``'s checks; returns (rows, episodes): the episodes its rows hold by the
    footer's statistics (the largest ``episode`` + 1; None when a row group has no statistics)."""
    fd = L.open_in_store(root, path)
    try:
        st = os.fstat(fd)
        key = (str(path), st.st_size, st.st_mtime_ns, st.st_ino, n_teachers)
        if key in CHECKED:
            return CHECKED[key]
        with os.fdopen(os.dup(fd), "rb") as fh:
            head = fh.read(4)
            fh.seek(max(0, st.st_size - 8))
            tail = fh.read(8)
            footer = int.from_bytes(tail[:4], "little") if len(tail) == 8 else -1
            if head != b"PAR1" or tail[4:] != b"PAR1" or not 0 < footer <= st.st_size - 12:
                raise StoreError(f"{path}: corrupt Parquet file (truncated or not Parquet: {st.st_size} bytes)")
            fh.seek(0)
            facts = check_parquet_metadata(fh, path, run_id, table, grid, n_teachers)
    except OSError as exc:
        raise StoreError(f"{path}: cannot read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    remember(CHECKED, key, facts)
    return facts


# What one stored value can cost once decompressed, by Parquet physical type (bytes), plus the
# levels and page headers around it: a column chunk whose footer promises more than its values can
# hold (a 29 KB zstd file holding a 300 MB string) is refused before any reader inflates it.
# Strings are names and labels (run ids, map kinds), dictionary-encoded: a few hundred bytes at most.
MAX_STRING_BYTES = 256      # a run id is at most 200 characters (layout.check_name), a label fewer
VALUE_BYTES = {"BOOLEAN": 1, "INT32": 4, "INT64": 8, "INT96": 12, "FLOAT": 4, "DOUBLE": 8,
               "FIXED_LEN_BYTE_ARRAY": 16, "BYTE_ARRAY": MAX_STRING_BYTES}
VALUE_OVERHEAD_BYTES = 16
CHUNK_SLACK_BYTES = 1 << 20


def _arrow_type(tp):
    """A column's type as the schema module compares it: a dictionary-encoded string is a string."""
    import pyarrow as pa
    return tp.value_type if pa.types.is_dictionary(tp) else tp


def check_schema(meta, path: Path, table: str, n_teachers: int) -> None:
    """The file holds exactly the schema module's columns for this run (``schema.arrow_schema``):
    none missing, none retyped, none extra (an extra column is refused, not projected away: a file
    that is not what the writer writes is not this run's result)."""
    try:
        got = {f.name: _arrow_type(f.type) for f in meta.schema.to_arrow_schema()}
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a schema it cannot map
        raise StoreError(f"{path}: unreadable schema ({type(exc).__name__})") from None
    want = {f.name: _arrow_type(f.type) for f in S.arrow_schema(S.TABLES[table], n_teachers)}
    missing = [n for n in want if n not in got]
    if missing:
        raise StoreError(f"{path}: required column {L.one_line(', '.join(missing), 120)} is missing")
    extra = [n for n in got if n not in want]
    if extra:
        raise StoreError(f"{path}: column {L.one_line(', '.join(extra), 120)} is not in the schema of {table}")
    for name, tp in want.items():
        if got[name] != tp:
            raise StoreError(f"{path}: column {name} is {L.one_line(str(got[name]), 60)}, the schema says {tp}")


def check_decompressed_size(meta, path: Path) -> None:
    """Every column chunk's decompressed size (footer) within what its values can hold (``VALUE_BYTES``)."""
    for g in range(meta.num_row_groups):
        group = meta.row_group(g)
        for j in range(group.num_columns):
            col = group.column(j)
            width = VALUE_BYTES.get(col.physical_type, MAX_STRING_BYTES)
            most = col.num_values * (width + VALUE_OVERHEAD_BYTES) + CHUNK_SLACK_BYTES
            if col.total_uncompressed_size > most:
                raise StoreError(f"{path}: column {L.one_line(col.path_in_schema, 60)} decompresses to "
                                 f"{col.total_uncompressed_size:,} bytes for {col.num_values:,} values "
                                 f"(more than the {most:,} they can hold)")


# Columns whose stored values have a range a reader relies on (a state indexes the grid, an
# episode number a list): (low, high) with "n2" for the last state (cells - 1), "n" for the maze
# size (0 for a gym env), "a" for the last action, "k" for the last teacher index, None for
# unbounded. Checked from the Parquet footer's statistics, so a value out of range is found without
# reading the file; trust in zones is a mean of trust values in [0, 1] (NaN, for a teacher without
# zone, is not in the statistics).
TABLE_RANGES: dict[str, dict[str, tuple]] = {
    "steps": {"episode": (0, MAX_EPISODES), "step": (0, None), "global_step": (0, MAX_STEPS),
              "state": (0, "n2"), "next_state": (0, "n2"), "action": (0, "a"), "chooser": (-1, "k")},
    "episodes": {"episode": (0, MAX_EPISODES), "length": (0, MAX_STEPS), "steps_total": (0, MAX_STEPS),
                 "trust_in_zone_t{k}": (0.0, 1.0), "trust_out_zone_t{k}": (0.0, 1.0)},
    "maps": {"episode": (0, MAX_EPISODES), "size": ("n", "n"), "teacher": (-1, "k")},
}


def _bound(value, grid: tuple[int, int, int, int], n_teachers: int):
    """A TABLE_RANGES bound for this run: a letter resolved on its grid, a number as it is."""
    if not isinstance(value, str):
        return value
    size, rows, cols, n_actions = grid
    return {"n2": rows * cols - 1, "n": size, "a": n_actions - 1, "k": n_teachers - 1}[value]


def check_parquet_metadata(fh, path: Path, run_id: str, table: str, grid: tuple, n_teachers: int) -> tuple:
    """From the footer of an open Parquet file: its schema is the schema module's, every row group's
    ``run_id`` is ``run_id`` and never null (a copied folder keeps the rows of the run it was copied
    from), the ranged columns hold values in range and no column decompresses to more than its
    values can hold. Returns (the row count, the episodes its rows hold by the statistics: the
    largest ``episode`` + 1, None when a row group has none); a StoreError names the first problem."""
    import pyarrow.parquet as pq
    try:
        meta = pq.read_metadata(fh)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a damaged footer
        cause = f"{type(exc).__name__}: {L.one_line(str(exc), 200)}"
        raise StoreError(f"{path}: unreadable Parquet footer ({cause})") from None
    ranges = {}
    for name, (lo, hi) in TABLE_RANGES.get(table, {}).items():
        for k in (range(n_teachers) if "{k}" in name else (None,)):
            ranges[name.format(k=k) if k is not None else name] = (_bound(lo, grid, n_teachers),
                                                                   _bound(hi, grid, n_teachers))
    check_schema(meta, path, table, n_teachers)
    check_decompressed_size(meta, path)
    if meta.num_row_groups == 0:
        return meta.num_rows, 0
    first = meta.row_group(0)
    index = {first.column(j).path_in_schema: j for j in range(first.num_columns)}
    if "run_id" not in index:
        raise StoreError(f"{path}: no run_id column")
    episodes = 0 if "episode" in index else None
    for g in range(meta.num_row_groups):
        group = meta.row_group(g)
        if episodes is not None and group.num_rows:
            st = group.column(index["episode"]).statistics
            episodes = max(episodes, int(st.max) + 1) if st is not None and st.has_min_max else None
        stats = group.column(index["run_id"]).statistics
        if group.num_rows and (stats is None or not stats.has_min_max or stats.null_count):
            raise StoreError(f"{path}: run_id is null (or has no statistics) in row group {g}")
        if group.num_rows and not (stats.min == stats.max == run_id):
            raise StoreError(f"{path}: rows of run {L.one_line(str(stats.min), 120)!r}, not of {run_id!r} "
                             "(a copied run folder?)")
        for name, (lo, hi) in ranges.items():
            if name not in index:
                continue
            st = group.column(index[name]).statistics
            if st is None or not st.has_min_max:
                continue
            low, high = st.min, st.max
            below = lo is not None and low < lo
            above = hi is not None and high > hi
            not_finite = isinstance(high, float) and not (math.isfinite(low) and math.isfinite(high))
            if below or above or not_finite:
                raise StoreError(f"{path}: column {name} holds values in [{low}, {high}], outside "
                                 f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}] for this run")
    return meta.num_rows, episodes


def check_counts(root: Path, folder: Path, manifest: dict, rows: dict[str, int]) -> None:
    """A complete run's tables hold what its manifest counts (``rows``: table -> rows, from the
    footers): one episodes row per episode, one steps row per step, and the episode lengths add up
    to the steps (read from the length column alone: at most MAX_EPISODES values). Duplicated or
    dropped rows make the run corrupt instead of silently wrong sums and counts."""
    import pyarrow.parquet as pq
    episodes, steps = manifest.get("episodes"), manifest.get("total_steps")
    if "episodes" in rows and rows["episodes"] != episodes:
        raise StoreError(f"{folder / L.TABLE_FILES['episodes']}: {rows['episodes']:,} rows, the manifest counts "
                         f"{episodes:,} episodes")
    if "steps" in rows and rows["steps"] != steps:
        raise StoreError(f"{folder / L.TABLE_FILES['steps']}: {rows['steps']:,} rows, the manifest counts "
                         f"{steps:,} steps")
    if "episodes" not in rows:
        return
    path = folder / L.TABLE_FILES["episodes"]
    fd = L.open_in_store(root, path)
    try:
        with os.fdopen(os.dup(fd), "rb") as fh:
            lengths = pq.read_table(fh, columns=["length"]).column("length")
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for damaged pages
        raise StoreError(f"{path}: unreadable length column ({type(exc).__name__})") from None
    finally:
        os.close(fd)
    total = sum(v for v in lengths.to_pylist() if v is not None)
    if lengths.null_count or total != steps:
        raise StoreError(f"{path}: the episode lengths add up to {total:,} steps"
                         f"{f' ({lengths.null_count} null)' if lengths.null_count else ''}, the manifest counts "
                         f"{steps:,}")
