"""Starting, watching and cancelling the sweeps the Launch view starts, without Streamlit.

Safety, by construction:
- the only program started is this interpreter's ``tirl`` CLI (``python -m tirl``) with a
  ``sweep`` argv built here from validated values, as a list (never a shell, never a user string as
  a command); user text reaches it only as the value of ``--set=KEY=V1,V2`` after the key was
  checked against the config tree;
- every path it names lies inside the store (the design folder under ``<store>/.launches/``, the
  store itself as ``--out``);
- one launch at a time per store: the sweep runs with ``--exclusive`` (the store's launch lock,
  ``tirl_logging.locks``), and a launch is refused while the lock is held or a sweep this server
  started is still starting;
- cancelling sends SIGINT to the sweep process this server started (or, after a restart of the
  dashboard, to the process the sweep's own state file names, identified by pid and start time):
  the sweep starts no further run, the runs in flight land whole (worker processes), or are stored
  as failed when interrupted a second time (``Stop now``), as Ctrl-C in a terminal does.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

import tirl_logging
from tirl_core.spec.atomic_file import open_append
from tirl_core.spec.config import apply_set
from tirl_core.spec.text import ConfigError, one_line
from tirl_logging import layout as L
from tirl_logging.live import read_sweeps, sweep_path

from tirl_logging.viewer import rerun_env

from .design import LAUNCHES, SavedDesign
from .processes import neutral_cwd, tirl_command

DRY_RUN_TIMEOUT_S = 120
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*$")


class LaunchError(Exception):
    """One-line reason a launch cannot start (shown in the page)."""


# ----------------------------------------------------------------------------- the grid and its argv

@dataclass
class Grid:
    sparsities: tuple[float, ...] = ()      # empty: each teacher's own sparsity
    seeds: int = 2
    seed_start: int = 0
    axes: tuple[str, ...] = ()               # "key=v1,v2" lines
    jobs: int = 1
    rerun: bool = True


def check_axis(line: str, config: dict) -> str:
    """A ``--set`` grid axis ``key=v1,v2`` whose key names a field of ``config`` (the config tree's
    own walk says which; the values are checked by the CLI when it expands the grid)."""
    if "=" not in line:
        raise LaunchError(f"grid axis {line!r}: expected key=value1,value2")
    key, values = (part.strip() for part in line.split("=", 1))
    if not _KEY.match(key) or not values or "\n" in values:
        raise LaunchError(f"grid axis {line!r}: expected key=value1,value2 with a dotted config key")
    try:
        apply_set(config, f"{key}=0")
    except ConfigError as exc:
        raise LaunchError(str(exc)) from None
    return f"{key}={values}"


def sweep_argv(design: SavedDesign, grid: Grid, root: Path, config: dict, *, sweep_id: str | None = None,
               live_url: str | None = None) -> list[str]:
    """The ``tirl sweep`` arguments of a launch (the dashboard adds ``--exclusive --sweep-id --connect``)."""
    root = Path(root).resolve()
    if not L.inside(root, design.config_path):
        raise LaunchError(f"{design.config_path} lies outside the store {root}")
    if not (1 <= grid.seeds <= 10_000) or grid.seed_start < 0 or not (1 <= grid.jobs <= 256):
        raise LaunchError("seeds must be 1-10000, the first seed >= 0, jobs 1-256")
    argv = ["sweep", "--config", str(design.config_path)]
    if grid.sparsities:
        if any(not (0.0 <= s <= 1.0) for s in grid.sparsities):
            raise LaunchError("sparsities lie in [0, 1]")
        argv += ["--sparsity", ",".join(f"{s:g}" for s in grid.sparsities)]
    argv += ["--seeds", str(int(grid.seeds)), "--seed-start", str(int(grid.seed_start))]
    argv += [f"--set={check_axis(a, config)}" for a in grid.axes]
    if not grid.rerun:
        argv.append("--no-rerun")
    argv += ["--out", str(root), "--jobs", str(int(grid.jobs))]
    if sweep_id is not None:
        argv += ["--exclusive", "--sweep-id", L.check_name(sweep_id, "sweep id")]
    if live_url:
        argv += ["--connect", live_url]
    return argv


def cli_command(argv: list[str]) -> str:
    """The command a researcher types to run the same grid into the same store (no launch lock,
    no live stream: those are the page's)."""
    shown, skip = [], 0
    for i, a in enumerate(argv):
        if skip:
            skip -= 1
            continue
        if a in ("--sweep-id", "--connect"):
            skip = 1
            continue
        if a == "--exclusive":
            continue
        shown.append(a)
    return "tirl " + shlex.join(shown)


def dry_run(argv: list[str]) -> dict:
    """``tirl sweep --dry-run``: the grid the CLI will run (run ids, already complete), or LaunchError
    with the CLI's own one-line message."""
    core = [a for a in argv if a != "--exclusive"]
    if "--sweep-id" in core:
        i = core.index("--sweep-id")
        del core[i:i + 2]
    if "--connect" in core:
        i = core.index("--connect")
        del core[i:i + 2]
    try:
        out = subprocess.run(tirl_command(core + ["--dry-run"]), capture_output=True, text=True,
                             timeout=DRY_RUN_TIMEOUT_S, env=rerun_env(), stdin=subprocess.DEVNULL, cwd=neutral_cwd())
    except subprocess.TimeoutExpired:
        raise LaunchError(f"expanding the grid took longer than {DRY_RUN_TIMEOUT_S} s") from None
    if out.returncode != 0:
        lines = [ln for ln in out.stderr.strip().splitlines() if ln.strip()]
        raise LaunchError(lines[-1].removeprefix("tirl: error: ") if lines else f"tirl exited with {out.returncode}")
    return json.loads(out.stdout)


# ----------------------------------------------------------------------------- the estimate

def folder_bytes(path: str) -> int:
    total = 0
    try:
        for entry in os.scandir(path):
            if entry.is_file(follow_symlinks=False):
                total += entry.stat().st_size
    except OSError:
        pass
    return total


def past_runs(runs: pl.DataFrame) -> pl.DataFrame:
    """The store's complete runs with their wall time and bytes on disk (what the estimate learns from)."""
    if runs.height == 0 or "wall_time_s" not in runs.columns:
        return pl.DataFrame(schema={"maze_size": pl.Int64, "n_teachers": pl.Int64, "sparsity": pl.Float64,
                                    "wall_time_s": pl.Float64, "bytes": pl.Int64, "has_recording": pl.Boolean})
    done = runs.filter((pl.col("status") == "complete") & pl.col("wall_time_s").is_not_null())
    return done.select(pl.col("maze_size").cast(pl.Int64), pl.col("n_teachers").cast(pl.Int64),
                       pl.col("sparsity").cast(pl.Float64), pl.col("wall_time_s").cast(pl.Float64),
                       pl.Series("bytes", [folder_bytes(p) for p in done["path"].to_list()], dtype=pl.Int64),
                       pl.col("has_recording").cast(pl.Boolean))


def estimate(grid_rows: list[dict], past: pl.DataFrame, jobs: int, rerun: bool) -> dict:
    """Time and disk of the runs still to do, from the store's own past runs most like each one:
    same maze size, teachers and sparsity, else same maze size and teachers, else same maze size,
    else any (scaled by the cells, size^2). Returns seconds, bytes, how many runs each basis covered."""
    todo = [r for r in grid_rows if not r.get("complete")]
    if past.height and not rerun:
        past = past.filter(~pl.col("has_recording")) if (~past["has_recording"]).any() else past
    seconds, disk, basis = 0.0, 0, {"same set-up": 0, "same maze size": 0, "scaled from other sizes": 0, "none": 0}
    for r in todo:
        levels = [("same set-up", (pl.col("maze_size") == r["maze_size"]) & (pl.col("n_teachers") == r["n_teachers"])
                   & (pl.col("sparsity").fill_null(-1.0) == (r["sparsity"] if r["sparsity"] is not None else -1.0))),
                  ("same set-up", (pl.col("maze_size") == r["maze_size"]) & (pl.col("n_teachers") == r["n_teachers"])),
                  ("same maze size", pl.col("maze_size") == r["maze_size"]),
                  ("scaled from other sizes", pl.lit(True))]
        for name, cond in levels:
            like = past.filter(cond) if past.height else past
            if like.height:
                scale = 1.0
                if name == "scaled from other sizes":
                    scale = float(r["maze_size"]) ** 2 / float(np.median(like["maze_size"].to_numpy())) ** 2
                seconds += float(np.median(like["wall_time_s"].to_numpy())) * scale
                disk += int(float(np.median(like["bytes"].to_numpy())) * scale)
                basis[name] += 1
                break
        else:
            basis["none"] += 1
    return {"runs": len(grid_rows), "todo": len(todo), "complete": len(grid_rows) - len(todo),
            "seconds": seconds / max(1, min(jobs, len(todo) or 1)), "bytes": disk, "basis": basis}


# ----------------------------------------------------------------------------- processes

_PROCS: dict[str, subprocess.Popen] = {}   # launch id -> the sweep this server started (reaped by poll)
_LOCK = threading.Lock()


def launches_dir(root: Path) -> Path:
    return Path(root).resolve() / LAUNCHES


# A launch record is data the page wrote and reads back: these fields, each checked on the way in,
# from which the argv is rebuilt (``resume_launch``). It never holds an argv to replay.
RECORD_FIELDS = frozenset({"launch_id", "design", "config", "grid", "log", "pid", "started", "cancelled"})
GRID_FIELDS = {"sparsities": list, "seeds": int, "seed_start": int, "axes": list, "jobs": int, "rerun": bool}
MAX_AXES, MAX_SPARSITIES, MAX_AXIS_CHARS = 32, 101, 4096


def grid_record(grid: Grid) -> dict:
    return {"sparsities": list(grid.sparsities), "seeds": int(grid.seeds), "seed_start": int(grid.seed_start),
            "axes": list(grid.axes), "jobs": int(grid.jobs), "rerun": bool(grid.rerun)}


def _grid_from(doc) -> Grid:
    if not isinstance(doc, dict) or set(doc) != set(GRID_FIELDS):
        raise LaunchError(f"grid: expected the fields {', '.join(GRID_FIELDS)}")
    for name, kind in GRID_FIELDS.items():
        value = doc[name]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise LaunchError(f"grid.{name}: expected {kind.__name__}")
    sparsities, axes = doc["sparsities"], doc["axes"]
    if len(sparsities) > MAX_SPARSITIES or not all(
            isinstance(s, (int, float)) and not isinstance(s, bool) and 0.0 <= s <= 1.0 for s in sparsities):
        raise LaunchError(f"grid.sparsities: at most {MAX_SPARSITIES} numbers in [0, 1]")
    if len(axes) > MAX_AXES or not all(isinstance(a, str) and len(a) <= MAX_AXIS_CHARS for a in axes):
        raise LaunchError(f"grid.axes: at most {MAX_AXES} lines key=v1,v2")
    return Grid(tuple(float(s) for s in sparsities), doc["seeds"], doc["seed_start"], tuple(axes), doc["jobs"],
                doc["rerun"])


def _design_from(root: Path, design_id, config) -> SavedDesign:
    """The design a record names: a Launch design (``.launches/designs/<id>/config.toml``) or a taught
    run's counterparts (``<experiment>/<id>/counterpart.toml``), a regular file of this store reached
    without a symlink; nothing else."""
    from tirl_logging.human_signals import COUNTERPART_FILE
    design_id = L.check_name(design_id, "design id")
    if not isinstance(config, str) or not os.path.isabs(config):
        raise LaunchError("config: expected the absolute path of the design's config.toml")
    path = Path(config)
    designs = root / LAUNCHES / "designs" / design_id / "config.toml"
    counterpart = path.parent.name == design_id and path.name == COUNTERPART_FILE and path.parent.parent.parent == root
    if path != designs and not counterpart:
        raise LaunchError(f"config {one_line(config, 120)!r} is neither a design of this store nor a run's counterparts")
    L.check_file(root, path)
    maze = path.with_name("maze.txt") if path == designs else path.with_name(L.MAZE)
    return SavedDesign(design_id, path.parent, path, maze)


def parse_record(root: Path, record: dict, launch_id: str) -> tuple[SavedDesign, Grid]:
    """A launch record checked field by field (``RECORD_FIELDS``): its design and grid, or LaunchError."""
    root = Path(root).resolve()
    extra = sorted(set(record) - RECORD_FIELDS)
    if extra:
        raise LaunchError(f"unexpected fields {', '.join(map(repr, extra))[:120]}: not a record this page wrote")
    if record.get("launch_id") != launch_id:
        raise LaunchError("its launch_id is not its file name")
    try:
        return _design_from(root, record.get("design"), record.get("config")), _grid_from(record.get("grid"))
    except tirl_logging.StoreError as exc:
        raise LaunchError(str(exc)) from None


def record_argv(root: Path, design: SavedDesign, grid: Grid, sweep_id: str | None = None,
                live_url: str | None = None) -> list[str]:
    """The argv of a design and grid, rebuilt: the axes checked against the design's own config."""
    from tirl_core.spec.config import load_config, to_dict
    try:
        config = to_dict(load_config(config_file=str(design.config_path)))
    except (ConfigError, OSError) as exc:
        raise LaunchError(f"{design.config_path.name}: {one_line(str(exc), 200)}") from None
    return sweep_argv(design, grid, root, config, sweep_id=sweep_id, live_url=live_url)


def new_launch_id() -> str:
    return time.strftime("launch-%Y%m%dT%H%M%S", time.gmtime()) + f"-{os.getpid() % 100000}"


def starting(root: Path) -> bool:
    """A sweep this server started on ``root`` that has not exited yet."""
    root = Path(root).resolve()
    with _LOCK:
        return any(p.poll() is None and getattr(p, "tirl_root", None) == root for p in _PROCS.values())


def start_launch(root: Path, design: SavedDesign, grid: Grid, launch_id: str, *, config: dict | None = None,
                 live_url: str | None = None) -> dict:
    """Start ``tirl sweep`` of ``design`` over ``grid`` in the background, in its own session (it
    outlives this page and this server); its output goes to ``<store>/.launches/<launch_id>.log``.
    Refused while a launch runs. ``config``: the design as a dict (axes are checked against it;
    None: read from its file). The record written holds the checked fields, never the argv."""
    root = Path(root).resolve()
    L.check_name(launch_id, "launch id")
    if config is None:
        argv = record_argv(root, design, grid, sweep_id=launch_id, live_url=live_url)
    else:
        argv = sweep_argv(design, grid, root, config, sweep_id=launch_id, live_url=live_url)
    if starting(root) or tirl_logging.launch_running(root):
        raise LaunchError("a launch is already running on this store: wait for it or cancel it")
    folder = launches_dir(root)
    try:
        L.make_store_folder(root, folder)
    except tirl_logging.StoreError as exc:
        raise LaunchError(str(exc)) from None
    log_path = folder / f"{launch_id}.log"
    try:
        log = open_append(log_path)
    except OSError as exc:
        raise LaunchError(f"{log_path}: cannot open the log ({exc.strerror or exc}); {L.SYMLINK_RULE}") from None
    with log:
        proc = subprocess.Popen(tirl_command(argv), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                cwd=neutral_cwd(), env=rerun_env(), start_new_session=True)
    proc.tirl_root = root
    with _LOCK:
        _PROCS[launch_id] = proc
    record = {"launch_id": launch_id, "design": design.design_id, "config": str(design.config_path),
              "grid": grid_record(grid), "log": str(log_path), "pid": proc.pid, "started": L.now_iso()}
    L.write_json(folder / f"{launch_id}.json", record)
    return {**record, "command": cli_command(argv)}


def resume_launch(root: Path, record: dict) -> dict:
    """The grid of a listed launch started again under a new launch id (complete runs are skipped),
    its argv rebuilt from its record file read again and checked whole (``parse_record``): only the
    launch id of ``record`` is used, so a record the listing refused is never started."""
    root = Path(root).resolve()
    try:
        launch_id = L.check_name(record.get("launch_id"), "launch id")
        stored = L.read_json(root, launches_dir(root) / f"{launch_id}.json", max_depth=8)
    except tirl_logging.StoreError as exc:
        raise LaunchError(str(exc)) from None
    design, grid = parse_record(root, stored, launch_id)
    return start_launch(root, design, grid, new_launch_id())


def launches(root: Path) -> list[dict]:
    """Every launch of the store, newest first, with its state: starting / running / cancelling, or
    the sweep's final status (complete, failed, interrupted, stopped) and the exit code when known."""
    folder = launches_dir(root)
    if os.path.islink(folder) or not folder.is_dir():   # a symlinked .launches is no folder of the store
        return []
    sweeps = {d.get("sweep_id"): d for d in read_sweeps(root)}
    out = []
    for path in sorted(folder.glob("launch-*.json"), reverse=True):
        try:
            rec = L.read_json(Path(root).resolve(), path)
        except tirl_logging.StoreError:
            continue
        try:
            design, grid = parse_record(root, rec, path.stem)
            command, problem = cli_command(record_argv(root, design, grid)), None
        except (LaunchError, tirl_logging.StoreError) as exc:
            command, problem = "", one_line(str(exc), 300)
        cancelled = rec.get("cancelled", 0)
        rec = {"launch_id": path.stem, "design": rec.get("design"), "config": rec.get("config"),
               "grid": rec.get("grid"), "started": one_line(str(rec.get("started", "")), 40),
               "cancelled": cancelled if isinstance(cancelled, int) and not isinstance(cancelled, bool) else 0,
               "command": command, "problem": problem}
        with _LOCK:
            proc = _PROCS.get(rec.get("launch_id"))
        code = proc.poll() if proc is not None else None
        sweep = sweeps.get(rec.get("launch_id"))
        if proc is not None and code is None:
            state = "cancelling" if rec.get("cancelled") else ("running" if sweep else "starting")
        elif sweep is not None:
            state = sweep.get("status", "stopped")
            if state == "running" and rec.get("cancelled"):
                state = "cancelling"
        elif proc is not None:
            state = "failed to start"      # it exited before publishing its state: see its log
        else:
            state = "stopped"              # started by an earlier dashboard, never published a state
        out.append({**rec, "state": state, "exit_code": code, "sweep": sweep})
    return out


def _alive_sweep_pid(root: Path, launch_id: str) -> int | None:
    with _LOCK:
        proc = _PROCS.get(launch_id)
    if proc is not None:
        return proc.pid if proc.poll() is None else None
    try:
        doc = L.read_json(Path(root).resolve(), sweep_path(Path(root).resolve(), launch_id))
    except tirl_logging.StoreError:
        return None
    return int(doc["pid"]) if doc.get("status") == "running" and L.writer_alive(doc) else None


def cancel_launch(root: Path, launch_id: str) -> bool:
    """SIGINT to the launch's sweep (a second call interrupts the runs in flight). False when it
    already ended."""
    pid = _alive_sweep_pid(root, L.check_name(launch_id, "launch id"))
    if pid is None:
        return False
    path = launches_dir(root) / f"{launch_id}.json"
    try:
        rec = L.read_json(Path(root).resolve(), path)
        rec["cancelled"] = rec.get("cancelled", 0) + 1
        L.write_json(path, rec)
    except tirl_logging.StoreError:
        pass
    try:
        os.kill(pid, signal.SIGINT)
    except ProcessLookupError:
        return False
    return True


LOG_TAIL_BYTES = 64 << 10


def log_tail(root: Path, launch_id: str, lines: int = 12) -> str:
    """The last lines of a launch's log, ``<store>/.launches/<launch_id>.log`` (never a path a record names)."""
    root = Path(root).resolve()
    try:
        fd = L.open_in_store(root, launches_dir(root) / f"{L.check_name(launch_id, 'launch id')}.log")
    except tirl_logging.StoreError:
        return ""
    try:
        size = os.fstat(fd).st_size
        os.lseek(fd, max(0, size - LOG_TAIL_BYTES), os.SEEK_SET)
        text = os.read(fd, LOG_TAIL_BYTES).decode("utf-8", "replace")
    except OSError:
        return ""
    finally:
        os.close(fd)
    return "\n".join(text.strip().splitlines()[-lines:])


# ----------------------------------------------------------------------------- the live server

class LiveServer:
    """One Rerun web viewer + gRPC proxy per dashboard server (``tirl_logging.viewer``), started when
    a launch asks to stream live, stopped at exit (and killed with the server if it dies); every run
    of such a launch streams to it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.viewer = None

    def get(self, log: Path):
        with self._lock:
            if self.viewer is None or self.viewer.proc.poll() is not None:
                from tirl_logging.viewer import spawn_viewer

                from .rerun_viewer import SPAWNER   # the viewer dies with the server (PR_SET_PDEATHSIG)
                L.make_store_folder(log.parent.parent, log.parent)      # .launches: never a symlink out
                self.viewer = spawn_viewer(web=True, log=log, popen=SPAWNER.popen)
            return self.viewer

    def stop(self) -> None:
        with self._lock:
            if self.viewer is not None:
                self.viewer.stop()
                self.viewer = None


LIVE = LiveServer()


def _stop_at_exit() -> None:
    LIVE.stop()


import atexit  # noqa: E402
atexit.register(_stop_at_exit)
