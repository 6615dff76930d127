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
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

import tirl_logging
from tirl_core.spec.config import apply_set
from tirl_core.spec.text import ConfigError
from tirl_logging import layout as L
from tirl_logging.live import read_sweeps, sweep_path

from .design import LAUNCHES, SavedDesign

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


def _tirl(argv: list[str]) -> list[str]:
    return [sys.executable, "-m", "tirl", *argv]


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
        out = subprocess.run(_tirl(core + ["--dry-run"]), capture_output=True, text=True,
                             timeout=DRY_RUN_TIMEOUT_S, env={**os.environ, "CI": "1"}, stdin=subprocess.DEVNULL)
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


def new_launch_id() -> str:
    return time.strftime("launch-%Y%m%dT%H%M%S", time.gmtime()) + f"-{os.getpid() % 100000}"


def starting(root: Path) -> bool:
    """A sweep this server started on ``root`` that has not exited yet."""
    root = Path(root).resolve()
    with _LOCK:
        return any(p.poll() is None and getattr(p, "tirl_root", None) == root for p in _PROCS.values())


def start_launch(root: Path, argv: list[str], launch_id: str, design: SavedDesign, command: str) -> dict:
    """Start ``tirl sweep`` in the background, in its own session (it outlives this page and this
    server); its output goes to ``<store>/.launches/<launch_id>.log``. Refused while a launch runs."""
    root = Path(root).resolve()
    if starting(root) or tirl_logging.launch_running(root):
        raise LaunchError("a launch is already running on this store: wait for it or cancel it")
    if argv[:1] != ["sweep"] or "--exclusive" not in argv:
        raise LaunchError("the page starts exclusive `tirl sweep` runs only")
    folder = launches_dir(root)
    folder.mkdir(parents=True, exist_ok=True)
    log_path = folder / f"{L.check_name(launch_id, 'launch id')}.log"
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(_tirl(argv), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                cwd=root, env={**os.environ, "CI": "1"}, start_new_session=True)
    proc.tirl_root = root
    with _LOCK:
        _PROCS[launch_id] = proc
    record = {"launch_id": launch_id, "argv": argv, "command": command, "design": design.design_id,
              "config": str(design.config_path), "maze": str(design.maze_path), "log": str(log_path),
              "pid": proc.pid, "started": L.now_iso()}
    L.write_json(folder / f"{launch_id}.json", record)
    return record


def launches(root: Path) -> list[dict]:
    """Every launch of the store, newest first, with its state: starting / running / cancelling, or
    the sweep's final status (complete, failed, interrupted, stopped) and the exit code when known."""
    folder = launches_dir(root)
    sweeps = {d.get("sweep_id"): d for d in read_sweeps(root)}
    out = []
    for path in sorted(folder.glob("launch-*.json"), reverse=True) if folder.is_dir() else []:
        try:
            rec = L.read_json(Path(root).resolve(), path)
        except tirl_logging.StoreError:
            continue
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


def log_tail(record: dict, lines: int = 12) -> str:
    path = Path(record.get("log", ""))
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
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
