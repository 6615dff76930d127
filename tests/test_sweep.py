"""Sweeps: grid expansion (cartesian --set axes, zero-run grids), and resume — a sweep interrupted
after some runs (folders deleted or damaged, a process killed with SIGKILL, Ctrl-C) completes on
re-run with no duplicate and no missing run, and a complete sweep re-runs nothing."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import polars as pl
import pytest

import tirl_logging
from tirl.cli import INTERRUPTED, main
from tirl_core.spec.text import ConfigError
from tirl_core.experiments.executors.local import STOPPING
from tirl_core.experiments.sweep import expand_grid, split_values

REPO = Path(__file__).resolve().parents[1]
SMALL = ["--set", "maze.size=11", "--set", "teachers.0.zones.0.edge=3", "--set", "train.max_episodes=150",
         "--no-rerun", "--quiet"]
GRID = ["sweep", "--preset", "exp3", "--sparsity", "0.6,1.0", "--seeds", "3", *SMALL]
# A grid that lasts several seconds in a subprocess (sparsity 0: no teacher signal, slower learning;
# 16 runs: a kill after the first two or three leaves most of them to the rerun).
LONG_GRID = ["sweep", "--preset", "exp3", "--sparsity", "0,0.6", "--seeds", "8", "--set", "maze.size=24",
             "--set", "teachers.0.zones.0.edge=3", "--set", "train.max_episodes=150", "--no-rerun", "--quiet",
             "--jobs", "2"]


def grid_ids(argv: list[str]) -> set[str]:
    """The run ids a sweep command line expands to (the same expansion the CLI does)."""
    args = {"--preset": [], "--sparsity": None, "--seeds": "20", "--set": []}
    it = iter(argv[1:])
    for a in it:
        if a in ("--preset", "--set"):
            args[a].append(next(it))
        elif a in ("--sparsity", "--seeds", "--out", "--jobs"):
            args[a] = next(it)
    sparsities = [float(v) for v in args["--sparsity"].split(",")]
    return {p.run_id for p in expand_grid(args["--preset"], sparsities, range(int(args["--seeds"])), args["--set"])}


def complete_ids(root: Path) -> list[str]:
    runs = tirl_logging.open_store(root).runs(status="complete")
    return runs["run_id"].to_list()


def result_folders(root: Path) -> list[str]:
    """Visible run folders with a manifest (what a glob over the store finds; ``.tmp-*`` folders of
    runs killed while written are hidden and never results)."""
    return [p.parent.name for p in root.glob("*/*/run.json") if not p.parent.name.startswith(".")]


def assert_exactly(root: Path, expected: set[str]) -> None:
    ids = complete_ids(root)
    assert len(ids) == len(set(ids)), "a run id appears twice"
    assert set(ids) == expected, f"missing {expected - set(ids)}, unexpected {set(ids) - expected}"
    folders = result_folders(root)
    assert sorted(folders) == sorted(set(folders)) and set(folders) == expected
    # anything else the store lists is a leftover of a killed writer, never a result
    store = tirl_logging.open_store(root)
    others = store.runs().filter(pl.col("status") != "complete")
    assert set(others["status"].to_list()) <= {"stale"}, others.select("run_id", "status")
    assert all(Path(p).name.startswith(".tmp-") for p in others["path"].to_list())
    # every complete run is readable end to end
    eps = store.episodes(sorted(expected)).group_by("run_id").len().collect()
    assert eps.height == len(expected)


def summary_counts(out: str) -> tuple[int, int, int]:
    m = re.search(r"sweep: (\d+) runs in grid, (\d+) already complete, (\d+) run", out)
    assert m, out
    return int(m.group(1)), int(m.group(2)), int(m.group(3))


def manifest_mtimes(root: Path) -> dict[str, int]:
    return {p.parent.name: p.stat().st_mtime_ns for p in root.glob("*/*/run.json")}


# ----------------------------------------------------------------------------- grid

def test_set_axes_expand_as_a_cartesian_product():
    points = expand_grid(["exp3"], [0.6], range(2), ["agent.tau=2.0,2.5", "agent.ifr=0.5,0.6,0.7"])
    assert len(points) == 2 * 3 * 2
    combos = {(p.config.agent.tau, p.config.agent.ifr, p.seed) for p in points}
    assert combos == {(t, i, s) for t in (2.0, 2.5) for i in (0.5, 0.6, 0.7) for s in (0, 1)}
    assert len({p.run_id for p in points}) == len(points)
    # presets x sparsities x seeds x axes
    points = expand_grid(["exp3", "exp4"], [0.2, 0.6], range(3), ["agent.tau=2.0,2.5"])
    assert len(points) == 2 * 2 * 3 * 2
    # values are split on commas outside brackets: TOML arrays stay whole
    assert split_values("[1, 2],[3],x") == ["[1, 2]", "[3]", "x"]


def test_set_axes_through_the_cli_land_in_the_store(tmp_path, capsys):
    argv = ["sweep", "--preset", "exp3", "--sparsity", "0.6", "--seeds", "1", *SMALL,
            "--set", "agent.tau=2.0,2.5", "--set", "agent.ifr=0.5,0.6", "--jobs", "1", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert summary_counts(capsys.readouterr().out) == (4, 0, 4)
    runs = tirl_logging.open_store(tmp_path).runs(status="complete")
    got = sorted(zip(runs["agent.tau"].to_list(), runs["agent.ifr"].to_list()))
    assert got == [(2.0, 0.5), (2.0, 0.6), (2.5, 0.5), (2.5, 0.6)]


def test_a_grid_of_zero_runs_is_an_error(tmp_path, capsys):
    with pytest.raises(ConfigError, match="zero runs"):
        expand_grid([], [0.6], range(3))
    with pytest.raises(ConfigError, match="zero runs"):
        expand_grid(["exp3"], [0.6], range(0))
    assert main(["sweep", "--preset", "exp3", "--sparsity", ",", "--seeds", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "zero runs" in err and len(err.strip().splitlines()) == 1
    assert main(["sweep", "--preset", "exp3", "--set", "agent.tau=", "--out", str(tmp_path)]) == 2
    assert "no values" in capsys.readouterr().err
    assert not list(tmp_path.glob("*/*/run.json"))


# ----------------------------------------------------------------------------- resume

def test_rerunning_a_complete_sweep_runs_nothing(tmp_path, capsys):
    argv = [*GRID, "--jobs", "2", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert summary_counts(capsys.readouterr().out) == (6, 0, 6)
    before = manifest_mtimes(tmp_path)
    assert main(argv) == 0
    assert summary_counts(capsys.readouterr().out) == (6, 6, 0)
    assert manifest_mtimes(tmp_path) == before
    assert_exactly(tmp_path, grid_ids(argv))


def test_resume_redoes_deleted_damaged_and_half_written_runs_only(tmp_path, capsys):
    argv = [*GRID, "--jobs", "2", "--out", str(tmp_path)]
    expected = grid_ids(argv)
    assert main(argv) == 0
    capsys.readouterr()
    folders = sorted((tmp_path / "exp3").glob("exp3-*"))
    assert len(folders) == 6
    deleted, damaged, half, failed = folders[0], folders[1], folders[2], folders[3]
    shutil.rmtree(deleted)                                  # gone
    (damaged / "run.json").write_text('{"status": "compl')  # a torn manifest
    # killed while written: still in its temporary folder, manifest 'running', writer long gone
    manifest = json.loads((half / "run.json").read_text())
    manifest.update(status="running", pid=2**22 + 17, pid_start=1)
    tmp_folder = half.parent / f".tmp-{half.name}-{2**22 + 17}"
    half.rename(tmp_folder)
    (tmp_folder / "run.json").write_text(json.dumps(manifest))
    # a failed run (the manifest says so)
    manifest = json.loads((failed / "run.json").read_text())
    manifest.update(status="failed", error="RuntimeError: injected by the test")
    (failed / "run.json").write_text(json.dumps(manifest))
    untouched = {f.name: (f / "run.json").stat().st_mtime_ns for f in folders[4:]}
    assert len(complete_ids(tmp_path)) == 2

    assert main(argv) == 0
    assert summary_counts(capsys.readouterr().out) == (6, 2, 4)
    assert_exactly(tmp_path, expected)
    for name, mtime in untouched.items():  # complete runs were not run again
        assert (tmp_path / "exp3" / name / "run.json").stat().st_mtime_ns == mtime
    assert main(argv) == 0
    assert summary_counts(capsys.readouterr().out) == (6, 6, 0)


def _sweep_process(argv: list[str], out: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "NUMBA_CACHE_DIR": os.environ.get(
        "NUMBA_CACHE_DIR", str(REPO / ".numba_cache"))}
    # its own session: the signal reaches the sweep and its worker processes, nothing else
    return subprocess.Popen([sys.executable, "-m", "tirl", *argv, "--out", str(out)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_for_complete(root: Path, n: int, proc: subprocess.Popen, timeout: float = 180) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        done = sum(1 for p in root.glob("*/*/run.json") if '"complete"' in p.read_text(errors="replace"))
        if done >= n or proc.poll() is not None:
            return done
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} runs complete after {timeout} s")


def _ctrl_c(proc: subprocess.Popen, timeout: float = 120, said_within: float = 5) -> tuple[str, str]:
    """Ctrl-C to the sweep's process group, as a terminal sends it; once more when the sweep has not
    said it is stopping within ``said_within`` s, as a person would press again. CI once saw a first
    Ctrl-C not taken: the sweep ran to its end, exit 0, nothing on stderr (the pool executor
    documents one such moment: SIGINT is ignored while it submits a run). Returns stdout and stderr
    once the sweep has exited."""
    streams: dict[str, list[str]] = {"out": [], "err": []}
    readers = [threading.Thread(target=lambda name=name, f=f: streams[name].extend(iter(f.readline, "")),
                                daemon=True) for name, f in (("out", proc.stdout), ("err", proc.stderr))]
    for reader in readers:
        reader.start()
    said = STOPPING.decode().strip()
    _kill_group(proc, signal.SIGINT)
    t0 = time.monotonic()
    while proc.poll() is None and not any(said in line for line in streams["err"]):
        if time.monotonic() - t0 > said_within:
            _kill_group(proc, signal.SIGINT)
            break
        time.sleep(0.05)
    proc.wait(timeout=timeout)
    for reader in readers:
        reader.join(timeout=10)
    return "".join(streams["out"]), "".join(streams["err"])


def _kill_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def test_sigkill_mid_sweep_then_rerun_completes_without_duplicates(tmp_path):
    expected = grid_ids(LONG_GRID)
    proc = _sweep_process(LONG_GRID, tmp_path)
    try:
        done = _wait_for_complete(tmp_path, 3, proc)
        assert proc.poll() is None, "the sweep finished before it could be killed: make LONG_GRID longer"
        _kill_group(proc, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        _kill_group(proc, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    partial = complete_ids(tmp_path)
    assert done <= len(partial) < len(expected)
    assert set(partial) <= expected
    mtimes = manifest_mtimes(tmp_path)
    assert main([*LONG_GRID, "--out", str(tmp_path)]) == 0
    assert_exactly(tmp_path, expected)
    for rid in partial:  # what was complete before the kill was kept, not run again
        assert manifest_mtimes(tmp_path)[rid] == mtimes[rid]


def test_ctrl_c_stops_cleanly_and_the_rerun_finishes(tmp_path):
    expected = grid_ids(LONG_GRID)
    proc = _sweep_process(LONG_GRID, tmp_path)
    try:
        _wait_for_complete(tmp_path, 2, proc)
        assert proc.poll() is None, "the sweep finished before Ctrl-C: make LONG_GRID longer"
        out, err = _ctrl_c(proc)
    finally:
        _kill_group(proc, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert f"sweep: {INTERRUPTED}" in err
    assert "Traceback" not in err
    # runs in flight finished and landed whole: no folder is left half-written
    runs = tirl_logging.open_store(tmp_path).runs()
    assert set(runs["status"].to_list()) == {"complete"}
    assert not list(tmp_path.glob("*/.tmp-*"))
    partial = set(runs["run_id"].to_list())
    assert 2 <= len(partial) < len(expected)
    assert main([*LONG_GRID, "--out", str(tmp_path)]) == 0
    assert_exactly(tmp_path, expected)



def _pool_workers(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` and that run multiprocessing's spawn bootstrap."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            if ppid == pid and b"spawn_main" in (stat.parent / "cmdline").read_bytes():
                found.append(int(stat.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return found


def test_ctrl_c_while_the_workers_start_is_a_clean_interrupt(tmp_path):
    """Ctrl-C in the seconds the spawned workers spend importing (before their initializer can
    ignore it) used to kill them with tracebacks and break the pool; they are born ignoring it
    now, and the sweep stops cleanly, nothing half-written, its sweep document saying so."""
    proc = _sweep_process(LONG_GRID, tmp_path)
    try:
        t0 = time.monotonic()
        while len(_pool_workers(proc.pid)) < 2 and not complete_ids(tmp_path):
            assert proc.poll() is None and time.monotonic() - t0 < 120, "the sweep ended before its workers started"
            time.sleep(0.01)
        assert not complete_ids(tmp_path), "a run landed before the workers were seen: poll faster"
        _kill_group(proc, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        _kill_group(proc, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and f"sweep: {INTERRUPTED}" in err
    assert not list(tmp_path.glob("*/.tmp-*"))
    runs = tirl_logging.open_store(tmp_path).runs()
    assert set(runs["status"].to_list()) <= {"complete"} and len(runs) < len(grid_ids(LONG_GRID))
    assert tirl_logging.live.read_sweeps(tmp_path)[0]["status"] == "interrupted"


def test_a_worker_killed_mid_sweep_fails_the_runs_left_in_one_line_each_and_the_rerun_finishes(tmp_path):
    """A worker killed by the OOM killer (SIGKILL) breaks the pool: the runs it held and those not
    started are failed outcomes with the pool's reason, never a traceback; the rerun does them."""
    expected = grid_ids(LONG_GRID)
    proc = _sweep_process(LONG_GRID, tmp_path)
    try:
        t0 = time.monotonic()
        while len(complete_ids(tmp_path)) < 2 or not _pool_workers(proc.pid):
            assert proc.poll() is None and time.monotonic() - t0 < 120, "the sweep ended first: make LONG_GRID longer"
            time.sleep(0.05)
        os.kill(_pool_workers(proc.pid)[0], signal.SIGKILL)
        out, err = proc.communicate(timeout=120)
    finally:
        _kill_group(proc, signal.SIGKILL)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "worker process failed: BrokenProcessPool" in err, err
    assert 2 <= len(complete_ids(tmp_path)) < len(expected)
    assert main([*LONG_GRID, "--out", str(tmp_path)]) == 0
    assert_exactly(tmp_path, expected)
