"""Runs and sweeps in flight: progress.json while a run trains (read whole, atomically, by the store
and `tirl runs`), the sweep state file, the launch lock, `tirl sweep --dry-run`, a jobs=1 sweep's
Ctrl-C, and the live Rerun stream (`--connect`, `--live`) against real Rerun servers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import tirl_logging
from tirl.cli import main
from tirl_core.engine.runner import MemorySink, MultiSink, run, run_id_for
from tirl_logging.layout import decode_map, encode_map
from tirl_logging.live import SweepPublisher, progress_trust_maps, progress_visited, read_sweeps, sweep_counts
from tirl_logging.viewer import free_port, listening, rerun_executable

from conftest import StopHere, _Abandon, small_config
from test_logging_rerun import read_recording

REPO = Path(__file__).resolve().parents[1]
SMALL = ["--set", "maze.size=8", "--set", "teachers.0.zones.0.edge=3"]


def _run_paused(root: Path, episodes: int, seed: int = 3):
    """A run of this process stopped after ``episodes`` episodes and never ended: its writer is
    alive (this process), so the store lists it ``running``."""
    cfg = small_config("exp3", seed=seed)
    mem = MemorySink()
    sink = _Abandon(MultiSink(mem, tirl_logging.make_run_sink(root, progress_options={"interval_s": 0.0})), episodes)
    with pytest.raises(StopHere):
        run(cfg, sink)
    return cfg, mem, sink


def test_a_run_in_flight_publishes_its_progress_and_the_store_lists_it_running(tmp_path, capsys):
    cfg, mem, _keep = _run_paused(tmp_path, episodes=4)
    rid = run_id_for(cfg)
    store = tirl_logging.open_store(tmp_path)
    row = store.runs(run_id=rid).row(0, named=True)
    assert row["status"] == "running" and row["episodes"] == 4
    assert row["total_steps"] == sum(e.length for e in mem.episodes)
    doc = store.progress(rid)
    assert doc["lengths"] == [e.length for e in mem.episodes]
    assert doc["trust_in_zone"][0] == pytest.approx([float(e.trust_in_zone[0]) for e in mem.episodes], abs=1e-5)
    assert doc["trust_out_zone"][0] == pytest.approx([float(e.trust_out_zone[0]) for e in mem.episodes], abs=1e-5)
    trust = progress_trust_maps(doc)[0]
    np.testing.assert_array_equal(trust.ravel(), mem.episodes[-1].trust[0].astype(np.float32))   # as maze.json's maps
    # the cells visited up to that map's episode, which Live hatches as the Trust view does
    steps = mem.steps
    seen = np.zeros(trust.size, dtype=bool)
    seen[steps["state"][steps["episode"] <= doc["trust_episode"]]] = True
    np.testing.assert_array_equal(progress_visited(doc).ravel(), seen)
    assert 0 < seen.sum() < trust.size
    assert doc["trust_episode"] == 3 and doc["status"] == "running"
    assert main(["runs", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "running" in out and f"running {rid}: episode 4/3000" in out


def test_progress_is_always_whole_while_the_run_writes_it(tmp_path):
    """A reader hammering progress.json during a run that rewrites it after every episode never sees
    half a file (write, then rename), and the run's final progress is in its stored folder."""
    cfg = small_config("exp3", seed=11, sets=["train.episodes=150"])
    seen, errors, stop = [], [], threading.Event()

    def reader():
        while not stop.is_set():
            for path in tmp_path.glob("exp3/*/progress.json"):
                try:
                    seen.append(json.loads(path.read_text())["episodes"])
                except FileNotFoundError:
                    pass  # renamed into place between the glob and the read
                except (json.JSONDecodeError, KeyError) as exc:
                    errors.append(repr(exc))

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        run(cfg, tirl_logging.make_run_sink(tmp_path, progress_options={"interval_s": 0.0}))
    finally:
        stop.set()
        thread.join()
    assert not errors and len(seen) > 10 and seen == sorted(seen)
    final = tirl_logging.open_store(tmp_path).progress(run_id_for(cfg))
    assert final["status"] == "complete" and final["episodes"] == 150 and len(final["lengths"]) == 150


def test_progress_trust_maps_are_maze_json_maps_and_checked():
    """One map encoding for the store's documents (layout.encode_map): a progress trust map keeps
    every float32 and its cells without a value; one that does not fit the grid, or holds a trust
    outside [0, 1], is a StoreError."""
    square = np.array([[0.0, 0.25], [np.nan, 1.0]])
    doc = {"shape": [2, 2], "trust_maps": [encode_map(square)]}
    back = progress_trust_maps(doc)[0]
    assert np.isnan(back[1, 0]) and back[~np.isnan(back)].tolist() == [0.0, 0.25, 1.0]
    with pytest.raises(tirl_logging.StoreError, match="expected 36 for a 3x3 map"):
        decode_map(encode_map(square), (3, 3), "progress trust map 0")
    with pytest.raises(tirl_logging.StoreError, match="a trust outside"):
        progress_trust_maps({"shape": [2, 2], "trust_maps": [encode_map(square * 2)]})


def test_a_sweep_publishes_its_grid_and_outcomes(tmp_path):
    grid = ["sweep", "--preset", "exp3", "--sparsity", "0.6", "--seeds", "2", *SMALL, "--out", str(tmp_path),
            "--jobs", "1", "--sweep-id", "my-sweep"]
    assert main(grid) == 0
    (doc,) = read_sweeps(tmp_path)
    assert doc["sweep_id"] == "my-sweep" and doc["status"] == "complete" and doc["finished"]
    assert doc["argv"][:2] == ["tirl", "sweep"] and len(doc["points"]) == 2
    assert {o["status"] for o in doc["outcomes"].values()} == {"converged"}
    status = dict(tirl_logging.open_store(tmp_path).runs().select("run_id", "status").iter_rows())
    counts = sweep_counts(doc, status)
    assert counts == {"total": 2, "done": 2, "running": 0, "failed": 0, "to_go": 0, "eta_s": None}
    # A sweep killed without a word is 'stopped'; a running one has an ETA from its own runs' speed.
    dead = SweepPublisher(tmp_path, "dead-sweep", [], argv=["tirl"], jobs=2)
    dead.doc.update({"pid": 2**22 + 12345, "points": [["a", "exp3"], ["b", "exp3"], ["c", "exp3"]],
                     "outcomes": {"a": {"status": "converged", "wall_time_s": 4.0}}})
    dead.start([])
    by_id = {d["sweep_id"]: d for d in read_sweeps(tmp_path)}
    assert by_id["dead-sweep"]["status"] == "stopped"
    alive = dict(by_id["dead-sweep"], status="running")
    counts = sweep_counts(alive, {"a": "complete", "b": "running"})
    assert (counts["done"], counts["running"], counts["to_go"]) == (1, 1, 1) and counts["eta_s"] == pytest.approx(4.0)


def test_dry_run_prints_the_grid_the_sweep_runs(tmp_path, capsys):
    grid = ["sweep", "--preset", "exp3", "--sparsity", "0.2,0.6", "--seeds", "2", *SMALL, "--out", str(tmp_path)]
    assert main(grid + ["--dry-run"]) == 0
    planned = json.loads(capsys.readouterr().out)
    assert planned["total"] == 4 and planned["complete"] == 0 and not (tmp_path / "exp3").exists()
    assert main(grid + ["--jobs", "1", "--quiet"]) == 0
    capsys.readouterr()
    assert main(grid + ["--dry-run"]) == 0
    again = json.loads(capsys.readouterr().out)
    ids = set(tirl_logging.open_store(tmp_path).runs()["run_id"].to_list())
    assert {r["run_id"] for r in planned["runs"]} == ids and again["complete"] == 4


def test_one_exclusive_sweep_at_a_time_per_store(tmp_path, capsys):
    grid = ["sweep", "--preset", "exp3", "--seeds", "1", *SMALL, "--out", str(tmp_path), "--jobs", "1", "--exclusive"]
    tmp_path.mkdir(exist_ok=True)
    with tirl_logging.launch_lock(tmp_path) as held:
        assert held and tirl_logging.launch_running(tmp_path)
        assert main(grid) == 2
        assert "another exclusive sweep is running" in capsys.readouterr().err
    assert not tirl_logging.launch_running(tmp_path)
    assert main(grid) == 0


def test_ctrl_c_in_a_one_process_sweep_lets_the_run_in_flight_land(tmp_path):
    """jobs=1 runs in the sweep's own process: the first SIGINT lets the run in flight finish and
    land, no further run starts (what the Launch view's Cancel sends)."""
    cmd = [sys.executable, "-m", "tirl", "sweep", "--preset", "exp3", "--seeds", "30", *SMALL,
           "--set", "train.episodes=600", "--out", str(tmp_path), "--jobs", "1", "--no-rerun"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "CI": "1"})
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not list(tmp_path.glob("exp3/exp3-*/run.json")):
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "Traceback" not in err, err
    runs = tirl_logging.open_store(tmp_path).runs()
    assert set(runs["status"].to_list()) == {"complete"} and 1 <= runs.height < 30
    assert not list(tmp_path.glob("exp3/.tmp-*"))
    assert read_sweeps(tmp_path)[0]["status"] == "interrupted"


# ----------------------------------------------------------------------------- the live stream

@pytest.fixture
def rerun_server(tmp_path):
    """A real Rerun gRPC server bound to 127.0.0.1 that saves what it receives."""
    port, saved = free_port(), tmp_path / "received.rrd"
    proc = subprocess.Popen([rerun_executable(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
                             "--save", str(saved)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "CI": "1"}, start_new_session=True)
    deadline = time.time() + 20
    while not listening(port) and time.time() < deadline:
        time.sleep(0.1)
    yield {"url": f"rerun+http://127.0.0.1:{port}/proxy", "saved": saved, "proc": proc}
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the server's file is a stream, not a stored run
def test_connect_streams_the_same_entities_and_blueprint_and_still_writes_the_file(tmp_path, rerun_server, capsys):
    out = tmp_path / "runs"
    assert main(["run", "--preset", "exp3", "--seed", "4", *SMALL, "--out", str(out),
                 "--connect", rerun_server["url"]]) == 0
    assert f"live       {rerun_server['url']}" in capsys.readouterr().out
    store = tirl_logging.open_store(out)
    rid = store.runs()["run_id"][0]
    stored = read_recording(store.recording_path(rid))
    deadline, live = time.time() + 30, None
    while time.time() < deadline:   # the server writes what it received on its own schedule
        try:
            live = read_recording(rerun_server["saved"])
            if live["rows"] == stored["rows"] and live["static"] == stored["static"]:
                break
        except Exception:  # noqa: BLE001 - not written yet
            pass
        time.sleep(0.3)
    assert live["recordings"] == stored["recordings"] == [("tirl", rid)]
    assert live["rows"] == stored["rows"] and live["static"] == stored["static"] and live["timelines"] == stored["timelines"]
    assert live["blueprints"] == stored["blueprints"] == 1
    manifest = store.manifest(rid)
    assert manifest["writers"]["rerun"]["live"] == rerun_server["url"] and not manifest["writers"]["rerun"]["live_lost"]
    assert store.progress(rid)["live"] == {"grpc": rerun_server["url"], "web": None}


def test_connect_to_nothing_is_one_line_and_a_lost_viewer_keeps_the_file(tmp_path, capsys):
    nobody = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    assert main(["run", "--preset", "exp3", *SMALL, "--out", str(tmp_path), "--connect", nobody]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tirl: error: --connect") and "no Rerun viewer" in err and len(err.splitlines()) == 1
    assert main(["run", "--preset", "exp3", *SMALL, "--out", str(tmp_path), "--connect", "http://x/"]) == 2
    assert "expected rerun+http://HOST:PORT/proxy" in capsys.readouterr().err


@pytest.mark.slow
def test_a_viewer_gone_mid_run_costs_the_live_stream_not_the_run(tmp_path):
    """The Rerun SDK gives up on an unreachable viewer after ~10 s; the run is still complete and its
    recording whole, the manifest says the stream was lost."""
    nobody = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    cfg = small_config("exp3", seed=5)
    run(cfg, tirl_logging.make_run_sink(tmp_path, live={"grpc": nobody, "web": None}))
    store = tirl_logging.open_store(tmp_path)
    rid = run_id_for(cfg)
    summary = store.manifest(rid)["writers"]["rerun"]
    assert store.runs(run_id=rid)["status"][0] == "complete" and "lost" in summary["live_lost"]
    assert read_recording(store.recording_path(rid))["rows"]["/maze/agent"] > 0


def test_live_spawns_a_web_viewer_bound_to_localhost(tmp_path, capsys):
    env_display = {k: os.environ.pop(k) for k in ("DISPLAY", "WAYLAND_DISPLAY") if k in os.environ}
    try:
        assert main(["run", "--preset", "exp3", *SMALL, "--out", str(tmp_path), "--live"]) == 0
    finally:
        os.environ.update(env_display)
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("live "))
    pid = int(line.rsplit("kill ", 1)[1].strip(")"))
    try:
        assert "http://127.0.0.1:" in line
        web_port = int(line.split("http://127.0.0.1:")[1].split("/")[0])
        assert listening(web_port)
        listen = subprocess.run(["ss", "-ltnp"], capture_output=True, text=True).stdout
        mine = [ln for ln in listen.splitlines() if f"pid={pid}," in ln]
        assert mine and all("127.0.0.1:" in ln.split()[3] for ln in mine), mine
    finally:
        os.killpg(pid, signal.SIGTERM)
    rid = tirl_logging.open_store(tmp_path).runs()["run_id"][0]
    assert tirl_logging.open_store(tmp_path).progress(rid)["live"]["web"].startswith("http://127.0.0.1:")


def test_live_shows_the_runs_in_flight_and_the_last_finished_with_visits_hatched(tmp_path, monkeypatch):
    """Live over a store holding one run in flight and four finished: the run in flight, at most the
    chosen number of finished ones, one curve per run coloured by its sparsity, and the run's trust
    map so far with the never-visited cells hatched (as the Trust view draws them)."""
    from streamlit.testing.v1 import AppTest

    from dashboard import data
    from tirl_core.spec.records import group_color
    for seed in range(4):
        run(small_config("exp3", seed=seed, sparsity=0.6), tirl_logging.make_run_sink(tmp_path, rerun=False))
    cfg, _mem, _keep = _run_paused(tmp_path, episodes=3, seed=9)
    monkeypatch.setenv(data.RUNS_ENV, str(tmp_path))
    at = AppTest.from_file(str(Path(__file__).resolve().parent.parent / "dashboard" / "app.py"), default_timeout=90)
    at.switch_page("views/live.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    at.number_input(key="live_finished").set_value(2).run()
    table = at.table[0].value
    assert list(table["status"]) == ["running", "complete", "complete"]
    assert table["run"].iloc[0] == run_id_for(cfg)
    specs = [json.loads(c.proto.spec) for c in at.get("vega_lite_chart")]
    curves = next(s for s in specs if "episode length" in json.dumps(s.get("title", "")))
    colors = json.dumps(curves["encoding"]["color"]["scale"])
    assert group_color(0.6) in colors and len(curves["encoding"]["color"]["scale"]["domain"]) == 1
    assert "labelOverlap" in json.dumps(curves["encoding"]["y"])
    trust = next(s for s in specs if "never visited" in json.dumps(s))
    assert "hatched: never visited" in json.dumps(trust)
