"""Crashes and concurrency: a store is never half-written and converges to the uninterrupted result.

- A sweep killed with SIGKILL at several moments, then resumed, ends with every run complete, none
  duplicated, each run's tables identical to an uninterrupted sweep with the same seeds.
- Two sweeps started at once on one store run every run exactly once.
- A write that fails (read-only folder) leaves the store as it was and says what failed.
"""

from __future__ import annotations

import os
import random
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest

import tirl_logging
from store_support import store_tables
from tirl.cli import main

REPO = Path(__file__).resolve().parents[1]
# A dozen small runs, some of a few seconds (sparsity 0 is slow), so kills land mid-run and mid-write.
GRID = ["--preset", "exp3,exp4", "--sparsity", "0,0.2,0.6", "--seeds", "2", "--set", "maze.size=16",
        "--no-rerun", "--quiet"]
N_RUNS = 12


def _sweep_cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "tirl", "sweep", *GRID, "--out", str(out), *extra]



def _complete_ids(root: Path) -> list[str]:
    runs = tirl_logging.open_store(root).runs()
    return sorted(runs.filter(pl.col("status") == "complete")["run_id"].to_list())


@pytest.fixture(scope="module")
def reference_store(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference")
    assert main(["sweep", *GRID, "--out", str(out), "--jobs", "2"]) == 0
    assert len(_complete_ids(out)) == N_RUNS
    return out


def _wait_for_run_in_flight(out: Path, proc: subprocess.Popen, timeout: float = 60) -> bool:
    """True once some run folder is being written (hidden .tmp- folder), False if the sweep ended."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if any(out.glob("*/.tmp-*")):
            return True
        time.sleep(0.02)
    return False


def test_sigkill_then_resume_equals_uninterrupted(tmp_path, reference_store):
    out = tmp_path / "store"
    rng = random.Random(7)
    kills = 0
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for _ in range(6):
        proc = subprocess.Popen(_sweep_cmd(out, "--jobs", "2"), env=env, start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        # kill while a run is in flight, at a random point of its life (start, steps, finalize)
        if _wait_for_run_in_flight(out, proc):
            time.sleep(rng.uniform(0.0, 0.4))
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, at once
            kills += 1
        proc.wait()
        # whatever the moment, every run reported complete reads back whole
        store = tirl_logging.open_store(out)
        for run_id in _complete_ids(out):
            store.episodes(run_id).collect()
        if kills >= 3 and len(_complete_ids(out)) < N_RUNS:
            break
    assert kills >= 3, f"only {kills} kills landed before the sweep finished"
    assert len(_complete_ids(out)) < N_RUNS, "the kills left nothing to resume"
    assert main(["sweep", *GRID, "--out", str(out), "--jobs", "2"]) == 0
    complete = _complete_ids(out)
    assert complete == _complete_ids(reference_store)
    assert len(complete) == len(set(complete)) == N_RUNS
    # the killed attempts are gone once their run is stored: the same listing as uninterrupted
    assert tirl_logging.open_store(out).runs().height == N_RUNS
    assert not list(out.glob("*/.tmp-*"))
    ours, ref = store_tables(out), store_tables(reference_store)
    for name in ref:
        assert ours[name].equals(ref[name]), f"{name} differs from the uninterrupted sweep"


def test_two_sweeps_at_once_run_each_run_once(tmp_path, reference_store):
    out = tmp_path / "store"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [subprocess.Popen(_sweep_cmd(out, "--jobs", "1"), env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    ran = [int(o[0].split(" run (")[0].rsplit(", ", 1)[1]) for o in outputs]
    assert sum(ran) == N_RUNS, outputs  # nobody ran a run twice, nobody skipped one
    assert _complete_ids(out) == _complete_ids(reference_store)
    ours, ref = store_tables(out), store_tables(reference_store)
    for name in ref:
        assert ours[name].equals(ref[name])


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions")
def test_unwritable_store_leaves_it_intact(tmp_path, capsys):
    _unwritable_case(tmp_path, capsys)


def test_unwritable_experiment_folder_leaves_store_intact(tmp_path, capsys):
    """As root, permissions do not stop writes; a file where the experiment folder should be does."""
    out = tmp_path / "store"
    assert main(["run", "--preset", "exp3", "--set", "maze.size=10", "--out", str(out), "--quiet", "--no-rerun"]) == 0
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    (out / "exp1").write_text("not a folder")
    code = main(["run", "--preset", "exp1", "--set", "maze.size=10", "--out", str(out), "--quiet", "--no-rerun"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and err[0].startswith("tirl: error:"), err
    assert "exp1" in err[0]
    after = sorted(p.relative_to(out) for p in out.rglob("*"))
    assert after == sorted(before + [Path("exp1")])
    assert len(_complete_ids(out)) == 1


def _unwritable_case(tmp_path, capsys):
    out = tmp_path / "store"
    assert main(["run", "--preset", "exp3", "--set", "maze.size=10", "--out", str(out), "--quiet", "--no-rerun"]) == 0
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    exp = out / "exp3"
    exp.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        code = main(["run", "--preset", "exp3", "--seed", "1", "--set", "maze.size=10", "--out", str(out),
                     "--quiet", "--no-rerun"])
    finally:
        exp.chmod(stat.S_IRWXU)
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "tirl: error:" in err[0]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before
