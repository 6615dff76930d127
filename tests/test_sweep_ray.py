"""The Ray executor: same grid, same seeds, identical tables to the local executor; resume after a kill.

A real local Ray cluster (2 CPUs) is started by the test (``ray start --head``) and the sweep
connects to it by address, as on a real cluster.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="the ray extra is not installed (make install installs it)")

import tirl_logging  # noqa: E402
from store_support import store_tables  # noqa: E402
from tirl.cli import main  # noqa: E402

GRID = ["--preset", "exp3,exp4", "--sparsity", "0.2,0.6", "--seeds", "2", "--set", "maze.size=12",
        "--set", "train.max_episodes=150", "--no-rerun", "--quiet"]


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """A 2-CPU Ray head on loopback, stopped at the end (its processes too)."""
    tmp = tmp_path_factory.mktemp("ray")
    # No token auth: another Ray on this machine (a bench, a second test run) may rewrite
    # ~/.ray/auth_token between `ray start` and the sweep's connection.
    os.environ["RAY_AUTH_MODE"] = "disabled"
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "CI": "1"}
    ray_bin = str(Path(sys.executable).with_name("ray"))
    port = "6391"
    subprocess.run([ray_bin, "start", "--head", "--num-cpus=2", f"--port={port}", "--node-ip-address=127.0.0.1",
                    "--include-dashboard=false", f"--temp-dir={tmp}", "--disable-usage-stats"],
                   check=True, env=env, capture_output=True, timeout=120)
    yield f"127.0.0.1:{port}"
    subprocess.run([ray_bin, "stop", "--force"], env=env, capture_output=True, timeout=120)



def test_ray_sweep_matches_local_sweep(tmp_path, ray_cluster, capsys):
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert main(["sweep", *GRID, "--out", str(local), "--jobs", "2"]) == 0
    assert main(["sweep", *GRID, "--out", str(remote), "--executor", "ray", "--address", ray_cluster]) == 0
    a, b = store_tables(local), store_tables(remote)
    assert a["runs"].height == 8 and (a["runs"]["status"] == "complete").all()
    for name in a:
        assert a[name].equals(b[name]), f"{name} differs between the local and the Ray executor"
    # resuming a complete sweep on Ray runs nothing
    capsys.readouterr()
    assert main(["sweep", *GRID, "--out", str(remote), "--executor", "ray", "--address", ray_cluster]) == 0
    assert "8 runs in grid, 8 already complete, 0 run" in capsys.readouterr().out
    assert store_tables(remote)["runs"].height == 8


def test_killed_ray_worker_leaves_run_failed_then_redone(tmp_path, ray_cluster):
    """Kill the worker running a long run; the run is reported failed, not complete; resume redoes it."""
    out = tmp_path / "store"
    # one slow run (no teacher on a 20x20 maze: a few seconds) among fast ones
    grid = ["--preset", "none", "--seeds", "1", "--set", "maze.size=24", "--no-rerun", "--quiet"]
    cmd = [sys.executable, "-m", "tirl", "sweep", *grid, "--out", str(out), "--executor", "ray",
           "--address", ray_cluster]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    worker = _wait_for_worker_writing(out, timeout=60)
    os.kill(worker, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, (stdout, stderr)
    assert "failed" in stderr
    store = tirl_logging.open_store(out)
    assert not (store.runs()["status"] == "complete").any()
    # resume: the same command completes the run
    assert main(["sweep", *grid, "--out", str(out), "--executor", "ray", "--address", ray_cluster]) == 0
    runs = tirl_logging.open_store(out).runs()
    assert (runs["status"] == "complete").sum() == 1


def _wait_for_worker_writing(out: Path, timeout: float) -> int:
    """The pid of the process writing a run folder (its manifest names the writer)."""
    import json
    deadline = time.time() + timeout
    while time.time() < deadline:
        for manifest in out.glob("*/.*/run.json"):
            try:
                data = json.loads(manifest.read_text())
            except (OSError, ValueError):
                continue
            pid = data.get("pid")
            if pid:
                return int(pid)
        time.sleep(0.05)
    shutil.rmtree(out, ignore_errors=True)
    raise AssertionError("no run started writing in time")
