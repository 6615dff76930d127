"""A small real run store for the dashboard tests, and a big one for timing Compare.

Every run is a real engine run (``tirl_core.runner.run``) written by the real sink
(``tirl_logging.make_run_sink``), on small mazes so the whole store takes seconds. On top of the
complete runs the store holds the cases the dashboard must survive: a failed run, a run still
running (its writer is this very process, so it stays "running"), and, in a copy, a corrupt
Parquet file and a run without recording.
"""

from __future__ import annotations

import os
import shutil
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from tirl_core.config import load_config
from tirl_core.runner import run, run_id_for

SMALL = ["maze.size=12"]


def config(preset: str | None, sparsity: float | None, seed: int, sets: list[str] = ()):
    return load_config(preset, None, list(SMALL) + list(sets), sparsity, seed)


def add_run(root: Path, preset: str | None, sparsity: float | None, seed: int, sets: list[str] = (),
            rerun: bool = False) -> str:
    import tirl_logging
    cfg = config(preset, sparsity, seed, sets)
    sink = tirl_logging.make_run_sink(root, parquet=True, rerun=rerun)
    run(cfg, sink)
    return run_id_for(cfg)


class _Boom(Exception):
    pass


def add_failed_run(root: Path) -> str:
    """A run that raises in the middle: the sink records ``failed`` with the error."""
    import tirl_logging
    cfg = config("exp3", 0.6, 99)
    sink = tirl_logging.make_run_sink(root, parquet=True, rerun=False)

    def explode(episode: int, steps: int, streak: int) -> None:
        if episode == 3:
            raise _Boom("engine stopped on purpose by the dashboard tests")
    try:
        run(cfg, sink, progress=explode)
    except _Boom:
        pass
    return run_id_for(cfg)


def add_running_run(root: Path):
    """Start a run and never end it: its manifest says running and this process is alive."""
    import tirl_logging
    from tirl_core.runner import Engine, RunMeta
    cfg = config("exp1", 0.6, 98)
    sink = tirl_logging.make_run_sink(root, parquet=True, rerun=False)
    eng = Engine.build(cfg)
    rid = run_id_for(cfg)
    sink.start(RunMeta(rid, cfg, eng.maze, eng.maze.optimal_path(), eng.teachers,
                       __import__("tirl_core.records", fromlist=["x"]).step_column_names(eng.teachers.n_teachers)))
    return rid, sink


def build_small_store(root: Path) -> dict:
    """exp1-exp4 (+ no teacher) at two sparsities, 2 seeds, one recording, a failed and a running run."""
    root.mkdir(parents=True, exist_ok=True)
    ids: dict = {"complete": []}
    for preset in ("exp1", "exp2", "exp3", "exp4"):
        for sparsity in (0.2, 0.6):
            for seed in (0, 1):
                rerun = preset == "exp2" and sparsity == 0.6 and seed == 0
                rid = add_run(root, preset, sparsity, seed, rerun=rerun)
                ids["complete"].append(rid)
                if rerun:
                    ids["recorded"] = rid
    ids["complete"].append(add_run(root, "exp3", 0.6, 0, ["reading.td_gate=abs"]))
    ids["failed"] = add_failed_run(root)
    ids["running"], ids["_running_sink"] = add_running_run(root)
    return ids


def corrupt_copy(src: Path, dst: Path, run_id: str) -> Path:
    """A copy of the store in which ``run_id``'s episodes.parquet is truncated garbage."""
    shutil.copytree(src, dst, symlinks=True)
    hits = list(dst.glob(f"*/{run_id}/episodes.parquet"))
    assert hits, run_id
    data = hits[0].read_bytes()
    hits[0].write_bytes(b"PAR1" + data[100:len(data) // 2])
    return hits[0]


# ----------------------------------------------------------------------------- big store (timing)

def _one(args) -> str:
    root, preset, sparsity, seed = args
    return add_run(Path(root), preset, sparsity, seed)


def build_big_store(root: Path, seeds: int = 20, jobs: int | None = None) -> int:
    """exp1-exp4 x 6 sparsities x ``seeds`` + no-teacher x ``seeds``: 500 runs with 20 seeds."""
    points = [(str(root), p, s, seed) for p in ("exp1", "exp2", "exp3", "exp4")
              for s in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0) for seed in range(seeds)]
    points += [(str(root), "none", None, seed) for seed in range(seeds)]
    root.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(jobs or os.cpu_count()) as pool:
        done = list(pool.map(_one, points, chunksize=8))
    return len(done)


if __name__ == "__main__":  # python tests/dashboard_support.py big /tmp/store500 [seeds]
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    kind, where = sys.argv[1], Path(sys.argv[2])
    if kind == "big":
        print(build_big_store(where, int(sys.argv[3]) if len(sys.argv) > 3 else 20), "runs in", where)
    else:
        ids = build_small_store(where)
        print({k: v for k, v in ids.items() if not k.startswith("_")})
        np.seterr()


# ----------------------------------------------------------------------------- the real server (browser tests)

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
REPO = Path(__file__).resolve().parent.parent


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(root: Path, port: int, log: Path):
    """``streamlit run dashboard/app.py`` on 127.0.0.1:port over ``root``; returns once it answers."""
    import subprocess
    import time
    import urllib.request
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "streamlit", "run", str(REPO / "dashboard" / "app.py"),
           "--server.address", "127.0.0.1", "--server.port", str(port), "--server.headless", "true",
           "--browser.gatherUsageStats", "false", "--server.fileWatcherType", "none", "--", "--runs", str(root)]
    out = open(log, "wb")
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.time() + 60
    while time.time() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"streamlit exited with {proc.returncode}: {log.read_text()[-2000:]}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/_stcore/health", timeout=1) as r:
                if r.status == 200:
                    return proc
        except OSError:
            time.sleep(0.3)
    stop_server(proc)
    raise RuntimeError(f"streamlit did not answer on port {port}: {log.read_text()[-2000:]}")


def stop_server(proc) -> None:
    """Stop the server and whatever it started (its process group: the Rerun viewer child too)."""
    import signal
    import subprocess
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
