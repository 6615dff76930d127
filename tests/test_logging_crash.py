"""A run that fails or is killed is never reported complete; a failure never replaces a result."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import tirl_logging
from tirl.cli import main as tirl_main
from tirl_core.engine.runner import run, run_id_for
from tirl_logging import StoreError

from conftest import StopHere, small_config

ROOT = Path(__file__).resolve().parent.parent


def _folders(root: Path) -> list[str]:
    return sorted(p.name for p in root.glob("*/*") if p.is_dir())


def test_a_run_killed_with_sigkill_leaves_no_complete_folder(tmp_path):
    """A real `tirl run` in a child process, killed mid-run: its folder stays hidden, its status
    becomes 'stale' (the writer is gone) and no reader returns its data."""
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        import tirl_logging
        from tirl_core.engine.runner import run
        sys.path.insert(0, {str(ROOT / 'tests')!r})
        from conftest import small_config
        def hold(episode, steps, streak):
            if episode == 5:
                print("mid-run", flush=True)
                time.sleep(60)
        run(small_config("exp3", seed=11), tirl_logging.make_run_sink({str(tmp_path)!r}), progress=hold)
    """)
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "mid-run"
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    rid = run_id_for(small_config("exp3", seed=11))
    (folder,) = _folders(tmp_path)
    assert folder.startswith(f".tmp-{rid}-")
    store = tirl_logging.open_store(tmp_path)
    runs = store.runs()
    assert runs["status"].to_list() == ["stale"]
    assert store.episodes().collect().height == 0 and store.steps().collect().height == 0
    with pytest.raises(StoreError, match="is stale, not a complete result"):
        store.episodes(rid)
    # the tables of a killed writer are never named like results
    assert not list(tmp_path.glob("*/*/*.parquet"))


class _Explode:
    def __init__(self, where: str, after: int) -> None:
        self.where, self.after, self.calls = where, after, 0

    def start(self, meta): ...
    def episode(self, summary): self._tick("episode")
    def chunk(self, columns): self._tick("chunk")
    def end(self, status, info): ...

    def _tick(self, where):
        if where == self.where:
            self.calls += 1
            if self.calls > self.after:
                raise StopHere(f"boom in {where}")


@pytest.mark.parametrize("where", ["chunk", "episode"])
def test_an_exception_inside_a_sink_marks_the_run_failed(tmp_path, where):
    from tirl_core.engine.runner import MultiSink
    cfg = small_config("exp4", seed=12)
    sink = tirl_logging.make_run_sink(tmp_path)
    with pytest.raises(StopHere):
        run(cfg, MultiSink(sink, _Explode(where, 4)))
    rid = run_id_for(cfg)
    store = tirl_logging.open_store(tmp_path)
    row = store.runs().row(0, named=True)
    assert (row["run_id"], row["status"]) == (rid, "failed")
    assert f"boom in {where}" in row["error"]
    folder = store.run_dir(rid)
    assert folder.name == rid
    # partial tables stay readable for a post-mortem but never match a result glob
    assert sorted(p.name for p in folder.glob("*.parquet*")) == [
        "episodes.parquet.partial", "maps.parquet.partial", "steps.parquet.partial"]
    import polars as pl
    assert pl.read_parquet(folder / "steps.parquet.partial").height > 0
    with pytest.raises(StoreError, match="is failed"):
        store.trust_maps(rid, 0)


def test_a_failed_rerun_never_replaces_a_stored_result(tmp_path):
    cfg = small_config("exp1", seed=13)
    rid = run_id_for(cfg)
    run(cfg, tirl_logging.make_run_sink(tmp_path))
    store = tirl_logging.open_store(tmp_path)
    before = store.episodes(rid).collect()

    def explode(episode, steps, streak):
        if episode == 2:
            raise StopHere("second attempt fails")
    with pytest.raises(StopHere):
        run(cfg, tirl_logging.make_run_sink(tmp_path), progress=explode)
    statuses = sorted(store.runs()["status"])
    assert statuses == ["complete", "failed"]
    assert store.episodes(rid).collect().equals(before)
    assert store.run_dir(rid).name == rid  # the complete one is preferred


def test_a_complete_rerun_replaces_the_previous_result(tmp_path):
    cfg = small_config("exp1", seed=14)
    rid = run_id_for(cfg)
    for _ in range(2):
        run(cfg, tirl_logging.make_run_sink(tmp_path, rerun=False))
    assert _folders(tmp_path) == [rid]
    assert tirl_logging.open_store(tmp_path).runs()["status"].to_list() == ["complete"]


@pytest.mark.parametrize("table", ["maps", "episodes"])
def test_a_disk_error_in_the_writer_fails_the_run(tmp_path, monkeypatch, table):
    """Maps are written during the run (the error stops it); the episodes table only at the end
    (the engine finished, but the run is still not stored)."""
    from tirl_logging import parquet_sink
    cfg = small_config("exp3", seed=15)
    write = parquet_sink.ParquetSink._write

    def broken(self, name, arrow_table):
        if name == table:
            raise OSError(28, "No space left on device")
        write(self, name, arrow_table)
    monkeypatch.setattr(parquet_sink.ParquetSink, "_write", broken)
    # a full disk: one line, the attempt's files removed (they keep the disk full), the run marked failed
    with pytest.raises(StoreError, match="no space left on device under .*its files were removed, marked failed"):
        run(cfg, tirl_logging.make_run_sink(tmp_path))
    row = tirl_logging.open_store(tmp_path).runs().row(0, named=True)
    assert row["status"] == "failed" and "No space left" in row["error"]
    assert [p.name for p in tmp_path.glob("*/*/*")] == ["run.json"]


@pytest.mark.parametrize("experiment", ["../escape", "a/b", ".hidden", "with space"])
def test_unsafe_experiment_names_are_refused_before_anything_is_written(tmp_path, experiment):
    cfg = small_config("exp1", seed=16)
    cfg.experiment = experiment
    with pytest.raises(StoreError, match="cannot name a store folder"):
        run(cfg, tirl_logging.make_run_sink(tmp_path / "runs"))
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("*"))
    assert not (tmp_path / "escape").exists()


def test_cli_run_runs_and_open(tmp_path, capsys):
    out = str(tmp_path / "runs")
    assert tirl_main(["run", "--preset", "exp3", "--set", "maze.size=12", "--set", "teachers.0.zones.0.edge=4",
                      "--seed", "3", "--out", out, "--quiet"]) == 0
    rid = run_id_for(small_config("exp3", seed=3))
    assert tirl_main(["runs", "--out", out]) == 0
    listing = capsys.readouterr().out
    assert rid in listing and "complete" in listing
    assert tirl_main(["open", rid, "--out", out, "--print-only"]) == 0
    printed = capsys.readouterr().out.split()
    assert printed[0].endswith("rerun") and printed[1].endswith(f"{rid}/recording.rrd")
    assert tirl_main(["run", "--preset", "exp1", "--set", "maze.size=12", "--seed", "4", "--out", out,
                      "--quiet", "--no-rerun"]) == 0
    rid_no_rrd = run_id_for(small_config("exp1", seed=4))
    assert tirl_main(["open", rid_no_rrd, "--out", out, "--print-only"]) == 2
    assert "has no recording.rrd" in capsys.readouterr().err
    assert tirl_main(["open", "../../etc", "--out", out, "--print-only"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot name a store folder" in err
    assert tirl_main(["runs", "--out", str(tmp_path / "nowhere")]) == 2
    assert "does not exist" in capsys.readouterr().err
