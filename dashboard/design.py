"""The experiment the Launch view designs, without Streamlit: a config (the config tree as a dict),
optionally walls edited on the page, and what the engine's own code says about it.

The maze comes from ``tirl_core.env.maze`` (generators, BFS, zone reports), each zone's cells from
``tirl_core.teachers.zones.zone_mask`` (what the engine's teacher tables use), validation from
``tirl_core.spec.config``: the import contracts let the dashboard read these record and geometry modules,
never the engine's kernel, runner or teachers. Saving writes ``<store>/.launches/designs/<id>/``
(``config.toml`` + ``maze.txt``, each written then renamed), the files ``tirl sweep --config`` runs.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tirl_core.spec.atomic_file import write_atomic
from tirl_core.spec.config import (MazeConfig, RunConfig, ZoneConfig, from_dict, load_config, preset_names, to_dict,
                                   validate)
from tirl_core.spec.text import ConfigError
from tirl_core.spec.toml_file import config_toml
from tirl_core.env.maze import Maze, bfs_distance
from tirl_core.spec.maze_file import MazeError
from tirl_core.env.maze_generators import build_maze
from tirl_core.env.tabular import TabularEnv
from tirl_core.spec.records import teacher_color
from tirl_core.teachers.zones import zone_mask
from tirl_core.env import maze_formats
from tirl_logging.layout import check_name, make_store_folder

LAUNCHES = ".launches"       # hidden: the store lists <root>/<experiment>/<run>/ folders only
ZONE_KINDS = {"square": "square", "strip": "diagonal", "free cells": "mask"}


@dataclass
class Preview:
    """A design as the engine sees it; ``error`` is the one-line reason it cannot run (else None)."""

    cfg: RunConfig | None
    error: str | None
    n: int = 0
    walls: np.ndarray | None = None           # wall cells (the cells model)
    east: np.ndarray | None = None
    south: np.ndarray | None = None
    start: tuple = (0, 0)
    goal: tuple = (0, 0)
    maze: Maze | None = None                  # None when the edited walls cut the start off the goal
    path: list = field(default_factory=list)
    unreachable: np.ndarray | None = None     # free cells from which the goal cannot be reached
    zone_masks: list = field(default_factory=list)    # per teacher, per zone: (n, n) bool or None
    zone_errors: list = field(default_factory=list)   # per teacher, per zone: str or None
    reports: list = field(default_factory=list)       # per teacher: Maze.zone_report of all its zones, or None


@functools.lru_cache(maxsize=16)
def _generated(maze_json: str) -> Maze:
    return build_maze(from_dict(MazeConfig, json.loads(maze_json)))


def base_maze(config: dict) -> Maze:
    """The maze the config's generator builds (cached: a 60x60 depth-first maze costs ~0.1 s)."""
    return _generated(json.dumps(config.get("maze", {}), sort_keys=True))


def from_preset(name: str, taken: set[str] | frozenset[str] = frozenset()) -> dict:
    """The preset's config under a new experiment name (``new_experiment``): a design launched from
    it never writes into a paper preset's experiment, where Compare would meet its runs."""
    config = to_dict(load_config(name))
    config["experiment"] = new_experiment(name, taken)
    return config


def new_experiment(preset: str, taken: set[str] | frozenset[str] = frozenset()) -> str:
    """``<preset>-custom``, ``<preset>-custom-2``, ...: the first that is neither a preset's name nor
    an experiment of the store (``taken``)."""
    reserved = set(preset_names()) | set(taken)
    name, i = f"{preset}-custom", 1
    while name in reserved:
        i += 1
        name = f"{preset}-custom-{i}"
    return name


# A square zone this many times larger (as a share of the maze) than the preset's drew a different experiment.
ZONE_SHARE_TOLERANCE = 2.0


def zone_fit_warnings(config: dict, preset: str) -> list[str]:
    """One line per square zone kept at the preset's edge on a maze of another size, when it now
    covers a share of the maze more than ``ZONE_SHARE_TOLERANCE`` times the preset's (the paper's
    10x10 zone is 3 % of a 60x60 maze and 69 % of a 12x12 one), with the edge that keeps the share."""
    base = to_dict(load_config(preset))
    n, n0 = int(config["maze"]["size"]), int(base["maze"]["size"])
    if n == n0:
        return []
    out = []
    for k, (teacher, original) in enumerate(zip(config.get("teachers", []), base.get("teachers", []))):
        for z, (zone, zone0) in enumerate(zip(teacher.get("zones", []), original.get("zones", []))):
            if zone.get("kind") != "square" or zone0.get("kind") != "square":
                continue
            edge, edge0 = int(zone["edge"]), int(zone0["edge"])
            if edge != edge0:          # resized by hand: the designer's choice
                continue
            share, share0 = min(1.0, edge * edge / (n * n)), edge0 * edge0 / (n0 * n0)
            if share > ZONE_SHARE_TOLERANCE * share0:
                scaled = max(1, round(edge0 * n / n0))
                out.append(f"teacher {k + 1}, zone {z + 1}: the preset's {edge}x{edge} zone was {share0:.0%} of its "
                           f"{n0}x{n0} maze and is {share:.0%} of this {n}x{n} one: set its edge to about {scaled} "
                           "(Config fields → teachers) to keep the experiment's shape.")
    return out


def edge_rows(mask: np.ndarray) -> list[str]:
    return ["".join("1" if v else "0" for v in row) for row in np.asarray(mask, dtype=bool)]


def parse_edge_rows(rows: list[str], n: int) -> np.ndarray:
    if len(rows) != n or any(len(r) != n or set(r) - {"0", "1"} for r in rows):
        raise ConfigError(f"edited walls: expected {n} rows of {n} digits 0/1")
    return np.array([[ch == "1" for ch in r] for r in rows], dtype=bool)


def preview(config: dict, edited: dict | None = None) -> Preview:
    """Validate ``config``, build its maze (``edited``: {"east": rows, "south": rows} replaces the
    generator's walls between cells), resolve every zone and report how it meets the optimal path."""
    try:
        cfg = from_dict(RunConfig, copy.deepcopy(config))
        validate(RunConfig(maze=cfg.maze))       # the maze part first: the maze is built from it
        base = base_maze(config)
    except ConfigError as exc:
        return Preview(None, str(exc))
    try:
        validate(copy.deepcopy(cfg))
        invalid = None
    except ConfigError as exc:   # e.g. a mask zone not painted yet: the maze is still drawn
        invalid = str(exc)
    n = base.size
    east, south = base.east, base.south
    if edited:
        try:
            east, south = parse_edge_rows(edited["east"], n), parse_edge_rows(edited["south"], n)
        except (ConfigError, KeyError, TypeError) as exc:
            return Preview(cfg, f"{exc}")
    dist = bfs_distance(base.walls, base.goal, east, south)
    unreachable = (dist < 0) & ~base.walls
    out = Preview(cfg, invalid, n, base.walls, east, south, base.start, base.goal, unreachable=unreachable)
    try:
        out.maze = Maze(base.walls, base.start, base.goal, east=east, south=south) if edited else base
    except MazeError as exc:
        out.error = out.error or f"{exc}: open a wall on the way (the greyed cells cannot reach the goal)"
    env = TabularEnv.from_maze(out.maze, cfg.train.step_cut_factor) if out.maze is not None else None
    if out.maze is not None:
        out.path = out.maze.optimal_path()
        if unreachable.any():
            out.error = out.error or (f"{int(unreachable.sum())} cells cannot reach the goal (greyed): "
                                      "open a wall to them")
    for k, teacher in enumerate(cfg.teachers):
        masks, errors = [], []
        for z, zone in enumerate(teacher.zones):
            try:
                if env is None:
                    raise ConfigError("no maze to place it on")
                mask, _ = zone_mask(zone, env, where=f"teachers.{k}.zones.{z}")
                masks.append(mask)
                errors.append(None)
            except ConfigError as exc:
                masks.append(None)
                errors.append(str(exc))
                out.error = out.error or str(exc)
        out.zone_masks.append(masks)
        out.zone_errors.append(errors)
        union = np.zeros((n, n), dtype=bool)
        for m in masks:
            if m is not None:
                union |= m
        out.reports.append(out.maze.zone_report(union) if out.maze is not None and union.any() else None)
    return out


# ----------------------------------------------------------------------------- edits

def new_teacher(config: dict) -> dict:
    k = len(config.get("teachers", []))
    return {"name": f"teacher {chr(ord('A') + k)}", "sparsity": 0.6, "instruction_sparsity": -1.0,
            "feedback_sparsity": -1.0, "zones": [],
            "schedule": [{"start_episode": 0, "behaviour": "erroneous"}]}


def new_zone(kind: str, n: int) -> dict:
    """A zone of the config kind (square, diagonal, mask) sized for an n x n maze: a square on the
    optimal path halfway (as the presets place it), a strip on the diagonal, an empty mask to paint."""
    zone = to_dict(ZoneConfig(kind=kind))
    zone["edge"] = max(1, min(zone["edge"], n // 5))
    zone["width"] = max(1, min(zone["width"], n // 5))
    return zone


def apply_edit(config: dict, edited: dict | None, preview_: Preview, teacher: int, zone: int,
               edit: dict) -> tuple[dict, dict | None]:
    """The design after one pointer edit of the editor; malformed edits change nothing (they come
    from the browser)."""
    config, n = copy.deepcopy(config), preview_.n

    def cell(value) -> int | None:
        return int(value) if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < n else None

    kind = edit.get("kind")
    if kind == "wall":
        r, c, side = cell(edit.get("row")), cell(edit.get("col")), edit.get("side")
        if r is None or c is None or side not in ("east", "south") or (side == "east" and c == n - 1) or (
                side == "south" and r == n - 1):
            return config, edited
        walls = {"east": np.array(preview_.east), "south": np.array(preview_.south)}
        walls[side][r, c] = not walls[side][r, c]
        return config, {"east": edge_rows(walls["east"]), "south": edge_rows(walls["south"])}
    try:
        target = config["teachers"][teacher]["zones"][zone]
    except (KeyError, IndexError, TypeError):
        return config, edited
    if kind == "square" and target.get("kind") == "square":
        r, c = cell(edit.get("row")), cell(edit.get("col"))
        if r is not None and c is not None:
            target["row"], target["col"] = r, c
    elif kind == "diagonal" and target.get("kind") == "diagonal":
        offset = edit.get("offset")
        if isinstance(offset, int) and not isinstance(offset, bool) and -n < offset < n:
            target["offset"] = offset
    elif kind == "mask" and target.get("kind") == "mask" and isinstance(edit.get("cells"), list):
        cells = [[cell(v[0]), cell(v[1])] for v in edit["cells"] if isinstance(v, list) and len(v) == 2]
        target["cells"] = sorted({(r, c) for r, c in cells if r is not None and c is not None})
        target["cells"] = [list(rc) for rc in target["cells"]]
    return config, edited


def _rgb(hex_color: str) -> tuple[int, int, int]:
    return tuple(int(hex_color[i:i + 2], 16) for i in (1, 3, 5))


def editor_payload(p: Preview, teacher: int, zone: int, tool: str, revision: int, cell_px: int) -> dict:
    """What the editor component draws: walls, path, unreachable cells, every teacher's zones, and
    the selected zone (the one the pointer edits)."""
    n = p.n
    teachers = []
    selected = None
    for k, masks in enumerate(p.zone_masks):
        union = np.zeros((n, n), dtype=bool)
        others = np.zeros((n, n), dtype=bool)
        for z, m in enumerate(masks):
            if m is not None:
                union |= m
                if not (k == teacher and z == zone):
                    others |= m
        r, g, b = _rgb(teacher_color(k))
        teachers.append({"mask": edge_rows(union), "others": edge_rows(others),
                         "fill": f"rgba({r},{g},{b},0.35)", "strong": f"rgba({r},{g},{b},0.75)"})
    if p.cfg is not None and 0 <= teacher < len(p.cfg.teachers) and 0 <= zone < len(p.cfg.teachers[teacher].zones):
        z = dataclasses.asdict(p.cfg.teachers[teacher].zones[zone])
        mask = p.zone_masks[teacher][zone]
        if z["kind"] == "square" and (z["row"] < 0 or z["col"] < 0) and mask is not None:
            rows, cols = np.nonzero(mask)       # placed on the path by the engine: start the drag there
            z["row"], z["col"] = int(rows.min()), int(cols.min())
        selected = z
    hints = {"walls": "click near a cell edge to add or remove the wall there",
             "square": "click to place the square, drag to move it", "diagonal": "drag to move the strip",
             "mask": "click or drag over cells to paint the zone (start on a zone cell to erase)"}
    return {"n": n, "cell": cell_px, "revision": revision, "tool": tool, "target": [teacher, zone],
            "east": edge_rows(p.east), "south": edge_rows(p.south), "walls": edge_rows(p.walls),
            "unreachable": edge_rows(p.unreachable) if p.unreachable is not None and p.unreachable.any() else None,
            "start": list(p.start), "goal": list(p.goal), "path": [list(c) for c in p.path],
            "teachers": teachers, "active": teacher, "zone": selected if tool == "zone" else None,
            "hint": hints["walls" if tool == "walls" else (selected or {}).get("kind", "square")]
            if tool == "walls" or selected else "add a zone to this teacher to draw it"}


# ----------------------------------------------------------------------------- saving

@dataclass
class SavedDesign:
    design_id: str
    folder: Path
    config_path: Path
    maze_path: Path


def save_design(root: str | Path, config: dict, edited: dict | None, p: Preview) -> SavedDesign:
    """Write the design into the store: ``maze.txt`` (the maze the runs use, drawn) and
    ``config.toml`` (the whole resolved config; edited walls make it a file maze on ``maze.txt``).
    Content-addressed: the same design is the same folder, so its run ids stay the same."""
    if p.error or p.maze is None:
        raise ConfigError(p.error or "the design has no maze")
    maze_text = maze_formats.maze_to_text(p.maze)
    digest = hashlib.sha256((json.dumps(config, sort_keys=True) + maze_text + str(bool(edited))).encode())
    design_id = check_name(f"design-{digest.hexdigest()[:12]}", "design id")
    root = Path(root).resolve()
    folder = root / LAUNCHES / "designs" / design_id
    make_store_folder(root, folder)                        # never through a planted symlink
    maze_path = folder / "maze.txt"
    maze_formats.save(p.maze, maze_path)                                   # atomic (maze_io.save)
    final = copy.deepcopy(config)
    if edited:
        final["maze"].update({"generator": "file", "file": str(maze_path), "size": p.n})
    cfg = validate(from_dict(RunConfig, final))
    note = ("walls edited on the page: the runs read maze.txt" if edited else
            f"maze.txt draws the maze the {cfg.maze.generator} generator builds (seed {cfg.maze.seed})")
    text = config_toml(cfg, header=f"{design_id}: designed in the dashboard's Launch view\n{note}")
    config_path = folder / "config.toml"
    write_atomic(config_path, text)
    load_config(config_file=str(config_path))               # what the CLI will read, checked now
    return SavedDesign(design_id, folder, config_path, maze_path)
