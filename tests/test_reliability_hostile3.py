"""Hostile input, third round (issue 29): the store root never runs code, its own folders are never
a path out, a launch record is data, a person's session is never lost, Live and Query survive what
the store holds.

Every test here feeds one hostile input (most are parametrised: ``pytest --collect-only -q`` counts
them) and asserts what must happen: a one-line error and a non-zero exit, no planted code run (a
canary file it would write stays absent), nothing written outside the store, the other runs still
listed and read. The damaged tables themselves are cases of ``hostile_support.VICTIM_DAMAGE``, one
test each in ``test_reliability_hostile``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hostile_support import process_alive

import tirl_logging
from dashboard import design as D
from dashboard import launching as LN
from tirl_core.spec.config import load_config
from tirl_core.spec.text import ConfigError
from tirl_logging import StoreError
from tirl_logging import layout as L

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}


def tirl(*argv, cwd=REPO, timeout: float = 120, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tirl", *map(str, argv)], capture_output=True, text=True,
                          env=env or ENV, timeout=timeout, cwd=cwd, stdin=subprocess.DEVNULL)


def one_error_line(proc: subprocess.CompletedProcess, *words: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0, proc
    assert len(lines) == 1 and lines[0].startswith("tirl: error:"), proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def planted_module(folder: Path, name: str, canary: Path) -> None:
    """``<folder>/<name>.py`` that writes ``canary`` the moment anything imports it."""
    (folder / f"{name}.py").write_text(f"open({str(canary)!r}, 'w').write('ran')\n")


def small_design(root: Path):
    config = D.from_preset("exp3")
    config["maze"]["size"] = 12
    config["train"]["episodes"] = 1
    for t in config["teachers"]:
        for z in t["zones"]:
            z["edge"] = 4
    return config, D.save_design(root, config, None, D.preview(config))


# ----------------------------------------------------------------------------- code from the store never runs

# Modules `python -m tirl` imports on its way in (stdlib and dependencies): started with the store
# as its working directory, a same-named file at the store root would run first.
PLANTED = ["argparse", "json", "pathlib", "subprocess", "numpy", "polars", "tirl", "tirl_core", "sitecustomize"]


@pytest.mark.parametrize("name", PLANTED)
def test_a_module_planted_at_the_store_root_never_runs_when_launch_expands_a_grid(tmp_path, monkeypatch, name):
    root, canary = tmp_path / "runs", tmp_path / "canary"
    config, saved = small_design(root)
    planted_module(root, name, canary)
    monkeypatch.setenv("PYTHONPATH", str(root))      # even on PYTHONPATH: the page's processes are isolated (-I)
    grid = LN.dry_run(LN.sweep_argv(saved, LN.Grid(seeds=2), root, config, sweep_id="launch-x"))
    assert len(grid["runs"]) == 2
    assert not canary.exists(), f"{name}.py at the store root ran"


def test_a_launched_sweep_and_a_teaching_process_never_run_the_stores_argparse(tmp_path, monkeypatch):
    from dashboard.teaching import TeachProcess, serve_argv
    root, canary = tmp_path / "runs", tmp_path / "canary"
    config, saved = small_design(root)
    planted_module(root, "argparse", canary)
    monkeypatch.setenv("PYTHONPATH", str(root))
    rec = LN.start_launch(root, saved, LN.Grid(seeds=1, rerun=False), "launch-planted", config=config)
    proc = LN._PROCS["launch-planted"]
    assert proc.wait(240) == 0, LN.log_tail(root, "launch-planted", 40)
    assert proc.args[1] == "-I" and "--out" in rec["command"]
    teach = TeachProcess(serve_argv(root, preset="exp1", sets={"maze.size": 8}))
    try:
        assert teach.hello["run_id"]
    finally:
        teach.abandon()
    assert not canary.exists(), "argparse.py at the store root ran"
    assert (tirl_logging.open_store(root).runs()["status"] == "complete").all()


# env.id never module:Name (gymnasium.make imports the module before the colon)
MODULE_IDS = ["gym:evilmod:Foo-v0", "minigrid:evilmod:Foo-v0", "gym:evilmod:Foo", "gym:ns/evilmod:Foo-v0",
              "gym:evilmod:MiniGrid-Empty-8x8-v0", "minigrid:evilmod:MiniGrid-Empty-8x8-v0"]


@pytest.mark.parametrize("env_id", MODULE_IDS[:3])
def test_cli_env_module_name_is_refused_before_any_import(tmp_path, env_id):
    planted_module(tmp_path, "evilmod", tmp_path / "canary")      # the working directory is on sys.path
    proc = tirl("run", "--env", env_id, "--out", tmp_path / "runs", "--no-rerun", "--quiet", cwd=tmp_path)
    one_error_line(proc, "never module:Name")
    assert not (tmp_path / "canary").exists()
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("run.json"))


@pytest.mark.parametrize("env_id", MODULE_IDS)
def test_config_env_id_module_name_is_refused(tmp_path, env_id, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    planted_module(tmp_path, "evilmod", tmp_path / "canary")
    with pytest.raises(ConfigError, match="never module:Name") as err:
        load_config("exp1", sets=[f"env.id='{env_id}'"])
    assert "\n" not in str(err.value)
    toml = tmp_path / "c.toml"
    toml.write_text(f'experiment = "exp1"\n[env]\nid = "{env_id}"\n')
    with pytest.raises(ConfigError, match="never module:Name"):
        load_config(config_file=str(toml))
    assert not (tmp_path / "canary").exists()


@pytest.mark.parametrize("env_id", MODULE_IDS[:2])
def test_a_launch_axis_of_env_id_module_name_never_starts(tmp_path, env_id):
    root = tmp_path / "runs"
    planted_module(root.parent, "evilmod", tmp_path / "canary")
    config, saved = small_design(root)
    argv = LN.sweep_argv(saved, LN.Grid(axes=(f"env.id={env_id}",)), root, config)
    with pytest.raises(LN.LaunchError, match="never module:Name"):
        LN.dry_run(argv)
    assert not (tmp_path / "canary").exists()


# ----------------------------------------------------------------------------- the store's own folders

def _outside(tmp_path: Path) -> Path:
    out = tmp_path / "outside"
    out.mkdir(exist_ok=True)
    return out


def _link(root: Path, rel: str, target: Path) -> None:
    (root / rel).parent.mkdir(parents=True, exist_ok=True)
    os.symlink(target, root / rel)


def _save_design(root: Path):
    small_design(root)


def _journal(root: Path):
    from tirl_logging.human_signals import write_journal
    write_journal(root, {"run_id": "exp1-human-x", "steps": 0, "signals": []})


def _session_lock(root: Path):
    from tirl_logging.locks import session_lock
    with session_lock(root, "exp1-human-x"):
        pass


def _launch_lock(root: Path):
    with tirl_logging.launch_lock(root):
        pass


def _sweep_doc(root: Path):
    from tirl_logging.live import SweepPublisher
    SweepPublisher(root, "sweep-x", [], argv=[], jobs=1).start([])


FOLDER_WRITERS = [
    (".launches", _save_design, ".launches is a symlink"),
    (".launches/designs", _save_design, "designs is a symlink"),
    (".teach", _journal, ".teach is a symlink"),
    (".locks", _session_lock, ".locks is a symlink"),
    (".locks", _launch_lock, ".locks is a symlink"),
    (".sweeps", _sweep_doc, ".sweeps is a symlink"),
]


@pytest.mark.parametrize("folder, write, reason", FOLDER_WRITERS,
                         ids=[f"{f}-{w.__name__}" for f, w, _ in FOLDER_WRITERS])
def test_a_symlinked_store_folder_is_refused_by_its_writer(tmp_path, folder, write, reason):
    root, outside = tmp_path / "runs", _outside(tmp_path)
    root.mkdir()
    _link(root, folder, outside)
    with pytest.raises(StoreError) as err:
        write(root)
    assert reason in str(err.value) and "\n" not in str(err.value)
    assert not any(outside.iterdir()), "something was written outside the store"


def test_a_sweep_refuses_a_symlinked_sweeps_folder_in_one_line(tmp_path):
    root, outside = tmp_path / "runs", _outside(tmp_path)
    root.mkdir()
    _link(root, ".sweeps", outside)
    one_error_line(tirl("sweep", "--preset", "exp1", "--set", "maze.size=12", "--set", "train.episodes=1",
                        "--seeds", "1", "--no-rerun", "--quiet", "--out", root), ".sweeps is a symlink")
    assert not any(outside.iterdir())


def _planted_launch(outside: Path) -> None:
    (outside / "launch-20260101T000000-1.json").write_text(json.dumps({"launch_id": "launch-20260101T000000-1"}))


def _planted_sweep(outside: Path) -> None:
    (outside / "sweep-x.json").write_text(json.dumps({"sweep_id": "sweep-x", "status": "running", "jobs": 1,
                                                      "points": [["exp1", "r"]], "outcomes": {}}))


def _planted_journal(outside: Path) -> None:
    (outside / "exp1-human-x.json").write_text(json.dumps({"run_id": "exp1-human-x", "pid": 1}))


@pytest.mark.parametrize("folder, plant, read", [
    (".launches", _planted_launch, lambda root: LN.launches(root)),
    (".sweeps", _planted_sweep, lambda root: __import__("tirl_logging.live", fromlist=["x"]).read_sweeps(root)),
    (".teach", _planted_journal, lambda root: __import__("tirl_logging.human_signals", fromlist=["x"]).journals(root)),
], ids=[".launches", ".sweeps", ".teach"])
def test_a_symlinked_store_folder_is_never_read(tmp_path, folder, plant, read):
    root, outside = tmp_path / "runs", _outside(tmp_path)
    root.mkdir()
    plant(outside)
    _link(root, folder, outside)
    assert read(root) == []


@pytest.mark.parametrize("planted", ["config.toml.tmp", "config.toml.part", "maze.txt.tmp", "config.toml"])
def test_a_planted_link_under_a_deterministic_design_id_is_never_written_through(tmp_path, planted):
    root, outside = tmp_path / "runs", _outside(tmp_path)
    victim = outside / "victim.txt"
    victim.write_text("untouched")
    config, saved = small_design(root)                  # the design id is a digest of the design
    shutil.rmtree(saved.folder)
    saved.folder.mkdir()
    os.symlink(victim, saved.folder / planted)
    again = D.save_design(root, config, None, D.preview(config))
    assert again.design_id == saved.design_id
    assert victim.read_text() == "untouched"
    assert again.config_path.is_file() and not again.config_path.is_symlink()
    assert not [p for p in saved.folder.iterdir() if L.TMP_PREFIX[:-1] in p.name and p.name != planted]


@pytest.mark.parametrize("writer", ["write_json", "write_atomic", "write_signals"])
def test_atomic_writers_create_their_temp_file_exclusively(tmp_path, writer):
    from tirl_core.spec.atomic_file import write_atomic
    from tirl_logging.human_signals import write_signals
    victim = tmp_path / "victim.txt"
    victim.write_text("untouched")
    path = tmp_path / "doc.json"
    for name in (f"{path.name}.tmp", f"{path.name}{L.PART_SUFFIX}", f".{path.name}.tmp-{os.getpid()}"):
        os.symlink(victim, tmp_path / name)
    {"write_json": lambda: L.write_json(path, {"a": 1}), "write_atomic": lambda: write_atomic(path, "x"),
     "write_signals": lambda: write_signals(path, "r", [])}[writer]()
    assert victim.read_text() == "untouched" and path.is_file() and not path.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir() if not p.is_symlink()) == ["doc.json", "victim.txt"]


# ----------------------------------------------------------------------------- launch records are data

def genuine_record(root: Path, saved, launch_id: str = "launch-20260101T000000-1") -> dict:
    return {"launch_id": launch_id, "design": saved.design_id, "config": str(saved.config_path),
            "grid": LN.grid_record(LN.Grid(seeds=1)), "log": str(root / D.LAUNCHES / f"{launch_id}.log"),
            "pid": 1, "started": "2026-01-01T00:00:00Z"}


def _set(key, value):
    def forge(rec, root, outside):
        node = rec
        *parents, last = key.split(".")
        for p in parents:
            node = node[p]
        node[last] = value(root, outside) if callable(value) else value
    return forge


FORGED = {
    "an argv to replay": _set("argv", lambda r, o: ["sweep", "--config", "x", "--out", str(o)]),
    "a command shown instead": _set("command", "tirl sweep --preset exp1"),
    "config outside the store": _set("config", lambda r, o: str(o / "config.toml")),
    "config a relative path": _set("config", "config.toml"),
    "config another design's folder": _set("config", lambda r, o: str(r / D.LAUNCHES / "designs" / "design-0" /
                                                                      "config.toml")),
    "config not a string": _set("config", 7),
    "design id with ../": _set("design", "../../etc"),
    "design id with a newline": _set("design", "design-x\nrm -rf"),
    "launch_id not its file name": _set("launch_id", "launch-other"),
    "grid missing a field": lambda rec, r, o: rec["grid"].pop("jobs"),
    "grid with an extra field": _set("grid.out", lambda r, o: str(o)),
    "grid.seeds a string": _set("grid.seeds", "1; rm -rf /"),
    "grid.seeds true": _set("grid.seeds", True),
    "grid.seeds 10**9": _set("grid.seeds", 10**9),
    "grid.jobs 0": _set("grid.jobs", 0),
    "grid.seed_start negative": _set("grid.seed_start", -1),
    "grid.sparsities 2.0": _set("grid.sparsities", [0.5, 2.0]),
    "grid.sparsities strings": _set("grid.sparsities", ["0.5"]),
    "grid.axes an --out flag": _set("grid.axes", ["--out=/tmp/elsewhere"]),
    "grid.axes out=": _set("grid.axes", lambda r, o: [f"out={o}"]),
    "grid.axes a newline": _set("grid.axes", ["train.episodes=1\n--out=/tmp"]),
    "grid.axes 10,000 lines": _set("grid.axes", ["train.episodes=1"] * 10_000),
    "grid a list": _set("grid", [1, 2]),
}


@pytest.mark.parametrize("forge", FORGED.values(), ids=FORGED.keys())
def test_a_forged_launch_record_is_listed_not_resumable_and_never_run(tmp_path, forge):
    root, outside = tmp_path / "runs", _outside(tmp_path)
    config, saved = small_design(root)
    rec = genuine_record(root, saved)
    forge(rec, root, outside)
    path = root / D.LAUNCHES / "launch-20260101T000000-1.json"
    path.write_text(json.dumps(rec))
    before = sorted(p.name for p in (root / D.LAUNCHES).iterdir())
    [listed] = LN.launches(root)
    assert listed["problem"] and "\n" not in listed["problem"] and listed["command"] == "", listed
    with pytest.raises(LN.LaunchError) as err:
        LN.resume_launch(root, json.loads(path.read_text()))
    assert "\n" not in str(err.value)
    assert sorted(p.name for p in (root / D.LAUNCHES).iterdir()) == before, "a process was started"
    assert not any(outside.iterdir())
    assert not LN.starting(root)


def test_a_genuine_record_is_shown_with_the_argv_rebuilt_for_this_store(tmp_path):
    root = tmp_path / "runs"
    config, saved = small_design(root)
    rec = genuine_record(root, saved)
    (root / D.LAUNCHES / f"{rec['launch_id']}.json").write_text(json.dumps(rec))
    [listed] = LN.launches(root)
    assert listed["problem"] is None
    assert listed["command"].startswith(f"tirl sweep --config {saved.config_path}")
    assert f"--out {root.resolve()}" in listed["command"] and "--exclusive" not in listed["command"]


def test_a_planted_launch_log_symlink_is_never_read(tmp_path):
    root, outside = tmp_path / "runs", _outside(tmp_path)
    small_design(root)
    (outside / "secret").write_text("CANARY")
    os.symlink(outside / "secret", root / D.LAUNCHES / "launch-20260101T000000-1.log")
    assert LN.log_tail(root, "launch-20260101T000000-1") == ""
    assert LN.log_tail(root, "../../outside/secret") == ""


# ----------------------------------------------------------------------------- a person's session is never lost

def _teach(root: Path, *argv: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tirl", "teach", "serve", "--out", str(root), *argv],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ENV, cwd=REPO)


def _ask(proc: subprocess.Popen, doc: dict) -> dict:
    proc.stdin.write(json.dumps(doc) + "\n")
    proc.stdin.flush()
    return json.loads(proc.stdout.readline())


@pytest.fixture
def taught(tmp_path):
    """A stored teaching session (exp1 on an 8x8 maze, 6 steps) and its run id."""
    root = tmp_path / "runs"
    proc = _teach(root, "--preset", "exp1", "--set", "maze.size=8")
    run_id = json.loads(proc.stdout.readline())["hello"]["run_id"]
    assert _ask(proc, {"op": "advance", "events": [{"kind": "instruction", "value": 1, "t": 1}], "n": 6})["ok"]
    assert _ask(proc, {"op": "stop"})["ok"]
    assert proc.wait(60) == 0
    return root, run_id


def test_a_second_resume_of_one_run_is_refused_naming_the_holder(taught):
    root, run_id = taught
    first = _teach(root, "--resume", run_id)
    try:
        assert json.loads(first.stdout.readline())["ok"]
        second = _teach(root, "--resume", run_id)
        reply = json.loads(second.stdout.readline())
        assert second.wait(60) != 0
        assert not reply["ok"] and "being taught by another session" in reply["error"]
        assert f"pid {first.pid}" in reply["error"]
        assert second.stderr.read().strip().count("\n") == 0
        assert _ask(first, {"op": "advance", "events": [], "n": 2})["ok"]
        stored = _ask(first, {"op": "stop"})
        assert stored["ok"] and stored["stored"]["total_steps"] == 8
    finally:
        first.kill()
        first.wait(30)
    again = _teach(root, "--resume", run_id)           # the holder gone: the lock is free again
    assert json.loads(again.stdout.readline())["ok"]
    again.stdin.close()
    assert again.wait(60) == 0


def test_a_session_lock_held_by_any_process_refuses_a_resume_naming_it(taught):
    root, run_id = taught
    holder = subprocess.Popen([sys.executable, "-c", f"""import sys, time
from tirl_logging.locks import session_lock
with session_lock({str(root)!r}, {run_id!r}) as held:
    print(held, flush=True); time.sleep(120)
"""], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert holder.stdout.readline().strip() == "None"
        proc = _teach(root, "--resume", run_id)
        reply = json.loads(proc.stdout.readline())
        assert not reply["ok"] and f"pid {holder.pid}" in reply["error"], reply
        assert proc.wait(60) != 0
        assert tirl_logging.open_store(root).manifest(run_id)["total_steps"] == 6     # the stored run intact
    finally:
        holder.kill()
        holder.wait(10)


def _journal_of(root: Path, **changes) -> str:
    from tirl_core.engine.teach_session import TeachSession, teaching_config
    from tirl.teach_cli import journal
    live = TeachSession(teaching_config("exp1", ["maze.size=8"]), 0)
    live.advance([{"kind": "instruction", "value": 1, "t": 1_700_000_000_000},
                  {"kind": "feedback", "value": 1, "t": 1_700_000_000_001}], 5)
    live.advance([{"kind": "feedback", "value": -1, "t": 1_700_000_000_002}], 3)
    journal(root, live)
    from tirl_logging.human_signals import read_journal
    doc = read_journal(root, live.run_id)
    for key, value in changes.items():
        if key.startswith("signal_"):
            doc["signals"][0][key[len("signal_"):]] = value
        elif key == "signals_0":
            doc["signals"][0] = value
        else:
            doc[key] = value
    from tirl_logging.human_signals import journal_path
    L.write_json(journal_path(root, live.run_id), doc)      # the file of this run, whatever it now says
    return live.run_id


BAD_JOURNALS = {"steps -5": {"steps": -5}, "steps 1e10": {"steps": 10**10}, "steps a float": {"steps": 1e10},
                "steps a string": {"steps": "8"}, "steps true": {"steps": True}, "seed -1": {"seed": -1},
                "seed a string": {"seed": "0"}, "signals a string": {"signals": "x"},
                "config a string": {"config": "x"}, "another run's id": {"run_id": "exp1-other"}}


@pytest.mark.parametrize("changes", BAD_JOURNALS.values(), ids=BAD_JOURNALS.keys())
def test_a_hostile_journal_is_one_line_never_a_blocked_resume(tmp_path, changes):
    from tirl.errors import CliError
    from tirl.teach_cli import load_session
    root = tmp_path / "runs"
    run_id = _journal_of(root, **changes)
    started = time.monotonic()
    with pytest.raises((CliError, ConfigError)) as err:
        load_session(root, run_id)
    assert "\n" not in str(err.value) and time.monotonic() - started < 30


BAD_SIGNALS = {"t 1e300": {"signal_pressed_at": 1e300}, "t NaN": {"signal_pressed_at": float("nan")},
               "t negative": {"signal_pressed_at": -1}, "received_at a string": {"signal_received_at": "now"},
               "kind unknown": {"signal_kind": "evil"}, "instruction 99": {"signal_value": 99},
               "step 10**9": {"signal_step": 10**9}, "seq -1": {"signal_seq": -1},
               "applied a string": {"signal_applied": "yes"}, "sitting 10**6": {"signal_sitting": 10**6},
               "source unknown": {"signal_source": "<script>"}, "no kind": {"signals_0": {"seq": 0}},
               "a list for a signal": {"signals_0": [1, 2]}}


@pytest.mark.parametrize("changes", BAD_SIGNALS.values(), ids=BAD_SIGNALS.keys())
def test_a_hostile_signal_is_dropped_and_the_rest_resumes_and_stores(tmp_path, changes):
    from tirl.teach_cli import load_session, store_session
    root = tmp_path / "runs"
    run_id = _journal_of(root, **changes)
    live, source = load_session(root, run_id)
    assert source["dropped"].startswith("dropped 1 of 3 signals"), source
    assert live.session.steps == 8 and len(live.signals) == 2
    stored = store_session(root, live)
    assert stored["status"] and stored["total_steps"] == 8
    assert tirl_logging.open_store(root).manifest(run_id)["total_steps"] == 8


@pytest.mark.parametrize("t", [1e300, float("inf"), float("nan"), -1e300, "soon", None, True, 2**80])
def test_a_live_press_with_a_hostile_time_never_fails_stop(tmp_path, t):
    from tirl.teach_cli import store_session
    from tirl_core.engine.teach_session import TeachSession, teaching_config
    live = TeachSession(teaching_config("exp1", ["maze.size=8"]), 0)
    live.advance([{"kind": "instruction", "value": 2, "t": t}], 3)
    live.advance([{"kind": "feedback", "value": 1, "t": t, "shown": 1e300}], 1)
    stored = store_session(tmp_path, live)
    assert stored["dropped"] is None and stored["total_steps"] == 4
    assert tirl_logging.open_store(tmp_path).manifest(live.run_id)["teaching"]["instructions"] == 1


def test_the_running_rates_equal_the_log_they_count():
    """O(1) bookkeeping (feedback replacement, rates, used) gives what a scan of the log gives."""
    from tirl_core.engine.teach_session import TeachSession, teaching_config
    from tirl_core.spec.signal_log import measured_sparsity, used_signals
    live = TeachSession(teaching_config("exp1", ["maze.size=8"]), 0)
    for r in range(60):
        events = [{"kind": "feedback", "value": 1 if r % 3 else -1, "t": r}] * (1 + r % 3)
        if r % 4 == 0:
            events.append({"kind": "instruction", "value": r % 4, "t": r})
        live.advance(events, 1 + r % 2)
    assert live.rates() == measured_sparsity(live.signals, live.session.steps)
    assert live.used() == used_signals(live.signals)


# ----------------------------------------------------------------------------- Live reads hostile documents

def _progress_doc() -> dict:
    return {"episodes": 3, "episode_budget": 10, "total_steps": 100, "steps_in_episode": 4, "wall_time_s": 1.5,
            "lengths": [40, 30, 30], "trust_in_zone": [[0.5, 0.6, 0.7]], "trust_out_zone": [[0.1, 0.2, None]],
            "shape": [12, 12], "teachers": ["A"], "trust_maps": None, "live": None}


HOSTILE_PROGRESS = {
    "total_steps 10**30": ("total_steps", 10**30), "total_steps -1": ("total_steps", -1),
    "episodes 10**30": ("episodes", 10**30), "episode_budget a string": ("episode_budget", "all"),
    "steps_in_episode 1e300": ("steps_in_episode", 1e300), "wall_time_s Infinity": ("wall_time_s", float("inf")),
    "wall_time_s NaN": ("wall_time_s", float("nan")), "wall_time_s -5": ("wall_time_s", -5),
    "a length 10**30": ("lengths", [10**30, 3]), "a negative length": ("lengths", [-4, 3]),
    "trust 1e300": ("trust_in_zone", [[1e300, 0.5]]), "trust -inf": ("trust_out_zone", [[float("-inf")]]),
}


@pytest.mark.parametrize("key, value", HOSTILE_PROGRESS.values(), ids=HOSTILE_PROGRESS.keys())
def test_a_progress_document_is_ranged_before_arrow_sees_it(key, value):
    import polars as pl

    from tirl_logging.live import ranged_progress
    doc = ranged_progress({**_progress_doc(), key: value})
    for name in ("episodes", "episode_budget", "total_steps", "steps_in_episode"):
        assert doc[name] is None or 0 <= doc[name] <= 10**12
    assert doc["wall_time_s"] is None or 0 <= doc["wall_time_s"] < 1e10
    assert all(v is None or 0 <= v <= 10**12 for v in doc["lengths"])
    assert all(v is None or 0 <= v <= 1 for s in doc["trust_in_zone"] + doc["trust_out_zone"] for v in s)
    pl.DataFrame({"length": doc["lengths"]}, schema={"length": pl.Int64})      # never an ArrowInvalid
    pl.DataFrame([{k: doc[k] for k in ("episodes", "total_steps")}], schema={"episodes": pl.Int64,
                                                                             "total_steps": pl.Int64})


@pytest.mark.parametrize("n", [0, 1, 1999, 2000, 2001, 1_000_000])
def test_a_long_series_is_decimated_for_display_keeping_its_ends(n):
    from tirl_logging.live import DISPLAY_POINTS, decimated
    values = list(range(n))
    pairs = decimated(values)
    assert len(pairs) == min(n, DISPLAY_POINTS)
    assert all(values[i] == v for i, v in pairs)
    if n:
        assert pairs[0] == (0, 0) and pairs[-1] == (n - 1, n - 1)


def _sweep(**outcome) -> dict:
    return {"sweep_id": "sweep-x", "status": "running", "jobs": 2, "points": [["a", "exp1"], ["b", "exp1"]],
            "outcomes": {"a": {"status": "complete", "wall_time_s": 2.0, "total_steps": 10, **outcome}},
            "pid": os.getpid(), "host": os.uname().nodename}


HOSTILE_SWEEPS = {"wall_time_s Infinity": {"wall_time_s": float("inf")},
                  "wall_time_s NaN": {"wall_time_s": float("nan")}, "wall_time_s 1e308": {"wall_time_s": 1e308},
                  "wall_time_s negative": {"wall_time_s": -3.0}, "total_steps 10**30": {"total_steps": 10**30},
                  "total_steps a string": {"total_steps": "many"}}


@pytest.mark.parametrize("outcome", HOSTILE_SWEEPS.values(), ids=HOSTILE_SWEEPS.keys())
def test_a_sweep_document_with_hostile_numbers_is_read_and_counted(tmp_path, outcome):
    from tirl_logging.live import SWEEPS_DIR, read_sweeps, sweep_counts
    (tmp_path / SWEEPS_DIR).mkdir()
    (tmp_path / SWEEPS_DIR / "sweep-x.json").write_text(json.dumps(_sweep(**outcome)))   # Infinity/NaN as JSON allows
    [doc] = read_sweeps(tmp_path)
    o = doc["outcomes"]["a"]
    assert o["wall_time_s"] is None or 0 <= o["wall_time_s"] <= 1e9
    assert o["total_steps"] is None or 0 <= o["total_steps"] <= 10**12
    counts = sweep_counts(doc, {"a": "complete"})
    assert counts["done"] == 1
    json.dumps(counts, allow_nan=False)          # every number a chart can draw


def test_live_view_draws_a_store_of_hostile_progress_and_sweep_documents(tmp_path, monkeypatch):
    """A run in flight whose progress holds 10**30 steps and a million lengths, and a sweep whose
    times are Infinity and NaN: Live draws without an exception box, the chart decimated."""
    from test_dashboard_views import open_view
    from test_live import _run_paused
    from tirl_logging.live import DISPLAY_POINTS, PROGRESS, SWEEPS_DIR
    cfg, _mem, _keep = _run_paused(tmp_path, episodes=2, seed=9)
    [run_dir] = [p for p in tmp_path.glob(f"{cfg.experiment}/.tmp-*") if (p / PROGRESS).exists()] or \
        [p.parent for p in tmp_path.rglob(PROGRESS)]
    doc = json.loads((run_dir / PROGRESS).read_text())
    doc.update(total_steps=10**30, episodes=10**30, wall_time_s=float("nan"), lengths=[10**30] + [7] * 1_000_000)
    (run_dir / PROGRESS).write_text(json.dumps(doc))
    (tmp_path / SWEEPS_DIR).mkdir(exist_ok=True)
    (tmp_path / SWEEPS_DIR / "sweep-x.json").write_text(json.dumps(_sweep(wall_time_s=float("inf"))))
    (tmp_path / SWEEPS_DIR / "sweep-y.json").write_text(json.dumps({**_sweep(wall_time_s=float("nan")),
                                                                    "sweep_id": "sweep-y"}))
    at = open_view(tmp_path, "live", monkeypatch, timeout=120)
    specs = [json.loads(c.proto.spec) for c in at.get("vega_lite_chart")]
    assert not at.exception
    for spec in specs:
        for data in spec.get("datasets", {}).values():
            assert len(data) <= DISPLAY_POINTS * 2


# ----------------------------------------------------------------------------- Query results are capped

@pytest.fixture(scope="module")
def query_store(small_store):
    return small_store.root


BIG_RESULTS = {"10 MB strings x 200 (the shared link)": "select repeat('x', 10000000) as s from range(200)",
               "1 MB strings x 200": "select repeat('x', 1000000) as s from range(200)",
               "one 100 MB string": "select repeat('x', 100000000) as s",
               "wide rows": "select range, repeat('y', 500000) as a, repeat('z', 500000) as b from range(300)"}


@pytest.mark.parametrize("sql_text", BIG_RESULTS.values(), ids=BIG_RESULTS.keys())
def test_an_oversized_query_result_is_capped_in_bytes_with_one_line(query_store, sql_text):
    from dashboard import sql
    from tirl_logging.query import RESULT_MAX_BYTES
    frame, cut = sql.query(query_store, sql_text)
    assert cut is not None and cut.cut == "bytes", cut
    assert frame.estimated_size() <= RESULT_MAX_BYTES * 1.1
    message = cut.message()
    assert "\n" not in message and f"cut after {frame.height:,} rows" in message


def test_a_long_result_is_capped_in_rows_and_says_so(query_store):
    from dashboard import sql
    frame, cut = sql.query(query_store, "select * from range(1000000)", limit=5000)
    assert frame.height == 5000 and cut is not None and cut.message() is None    # the caption says "first 5,000"


def test_the_shared_link_query_stays_within_memory_in_the_cli(query_store):
    """``tirl query`` of the issue's link: the table printed is capped, one line on stderr says so,
    and the process stays far below the 9 GB the page once reached (peak RSS measured)."""
    script = f"""import sys
sys.argv = ["tirl", "query", "select repeat('x', 10000000) as s from range(200)", "--out", {str(query_store)!r}]
from tirl.cli import main
try:
    code = main()
except SystemExit as exc:
    code = exc.code
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over the fork and exec from the parent (pytest, which
# the in-process dashboard tests leave at several GB), VmHWM is this process's own memory's peak.
hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print("RSS", hwm.split()[1], file=sys.stderr)
sys.exit(code or 0)
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=ENV, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [x for x in proc.stderr.splitlines() if not x.startswith("RSS")]
    assert len(lines) == 1 and "The result was cut after" in lines[0], proc.stderr
    rss_kb = int(next(x for x in proc.stderr.splitlines() if x.startswith("RSS")).split()[1])
    assert rss_kb < 3 << 20, f"peak RSS {rss_kb / 2**20:.1f} GB"


# ----------------------------------------------------------------------------- a run folder swapped under a reader

def _copy_of_other(folder: Path, other: Path) -> None:
    shutil.rmtree(folder)
    shutil.copytree(other, folder)


def _symlink_to_copy(folder: Path, other: Path) -> None:
    away = folder.parent.parent.parent / "away"
    shutil.copytree(folder, away)
    shutil.rmtree(folder)
    os.symlink(away, folder)


def _steps_truncated(folder: Path, other: Path) -> None:
    data = (folder / "steps.parquet").read_bytes()
    (folder / "steps.parquet").write_bytes(data[:len(data) // 3])


def _episodes_of_other(folder: Path, other: Path) -> None:
    tmp = folder / ".swap"
    shutil.copy(other / "episodes.parquet", tmp)
    os.replace(tmp, folder / "episodes.parquet")


# Each changes the folder's stamp (catalog.py), so the run's catalog row no longer stands for it.
SWAPS = {"the folder replaced by a copy of another run": _copy_of_other,
         "the folder replaced by a symlink": _symlink_to_copy,
         "steps.parquet truncated in place": _steps_truncated,
         "episodes.parquet renamed over by another run's": _episodes_of_other}


@pytest.mark.parametrize("swap", SWAPS.values(), ids=SWAPS.keys())
def test_a_run_folder_swapped_under_a_reader_is_seen_at_the_next_read(small_store, tmp_path, swap):
    import polars as pl
    root = tmp_path / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    a, b = sorted(small_store.by_preset["exp3"])[:2]
    store = tirl_logging.open_store(root)
    assert store.episodes(a).collect().height > 0                # read once: validated and cached
    tirl_logging.open_store(root).runs()                         # and listed: catalogued as it was
    swap(root / "exp3" / a, root / "exp3" / b)
    with pytest.raises(StoreError) as err:                       # the first read after the swap
        store.episodes(a).collect()
    assert "\n" not in str(err.value) and "corrupt" in str(err.value)
    runs = store.runs()
    row = runs.filter(pl.col("run_id") == a).row(0, named=True)
    assert row["status"] == "corrupt" and "\n" not in row["error"], row
    with pytest.raises(StoreError) as err:
        store.episodes(a).collect()
    assert "\n" not in str(err.value)
    others = runs.filter((pl.col("run_id") != a) & (pl.col("status") == "complete"))
    assert others.height == len(small_store.complete) - 1
    assert set(store.episodes().collect()["run_id"].unique()) == set(others["run_id"])
    proc = tirl("runs", "--out", root)
    assert proc.returncode == 0 and f"corrupt {a}: " in proc.stdout, proc.stdout[-2000:]


# ----------------------------------------------------------------------------- tirl open

def test_tirl_open_starts_the_viewer_with_analytics_off(small_store, tmp_path, monkeypatch):
    """The viewer ``tirl open`` starts (the one beside the interpreter) sees ``CI=1``: Rerun's
    analytics off, as the dashboard starts it."""
    import argparse

    from tirl import cli
    rrd = next(small_store.root.glob("exp2/*/recording.rrd"))
    (tmp_path / "bin").mkdir()
    seen = tmp_path / "seen"
    viewer = tmp_path / "bin" / "rerun"
    viewer.write_text(f"#!/bin/sh\necho \"CI=$CI $1\" > {seen}\n")
    viewer.chmod(0o755)
    monkeypatch.setattr(sys, "executable", str(tmp_path / "bin" / "python"))
    monkeypatch.delenv("CI", raising=False)
    code = cli.cmd_open(argparse.Namespace(out=str(small_store.root), run_id=rrd.parent.name, print_only=False))
    assert code == 0 and seen.read_text().split() == ["CI=1", str(rrd.resolve())]


# ----------------------------------------------------------------------------- a blocked teaching process

def test_a_teaching_process_that_never_replies_is_killed_with_its_children(tmp_path, monkeypatch):
    """The page's wait for a reply ends in one line, and the process and every child it started are
    gone (once, a blocked resume was left at 60 % CPU, ignoring SIGTERM, one per click)."""
    from dashboard import teaching
    pids = tmp_path / "pids"
    blocked = [sys.executable, "-c", f"""import os, signal, subprocess, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
child = subprocess.Popen(["sleep", "300"])
open({str(pids)!r}, "w").write(f"{{os.getpid()}} {{child.pid}}")
while True:
    pass
"""]
    monkeypatch.setattr(teaching, "REPLY_TIMEOUT_S", 3.0)
    started = time.monotonic()
    with pytest.raises(teaching.TeachError, match="no reply within 3 s: it was stopped"):
        teaching.TeachProcess(blocked)
    assert time.monotonic() - started < 30
    for pid in map(int, pids.read_text().split()):
        deadline = time.time() + 10
        while time.time() < deadline and process_alive(pid):
            time.sleep(0.1)
        assert not process_alive(pid), f"process {pid} outlived the refusal"


# ----------------------------------------------------------------------------- generated hostile values

JSON_VALUES = st.recursive(st.none() | st.booleans() | st.integers(-2**100, 2**100) | st.floats() | st.text(max_size=8),
                           lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner,
                                                                                       max_size=3), max_leaves=6)
SIGNAL_ROW_FIELDS = ["seq", "kind", "value", "step", "episode", "episode_step", "shown_step", "source", "sitting",
                     "applied", "pressed_at", "received_at"]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.dictionaries(st.sampled_from(SIGNAL_ROW_FIELDS), JSON_VALUES, max_size=12) | JSON_VALUES,
                max_size=6), st.integers(-5, 10**6))
def test_generated_signal_rows_are_kept_only_when_valid_and_never_raise(rows, steps):
    from tirl_core.spec.signal_log import signal_problem, signals_from_rows, valid_rows
    kept, dropped = valid_rows(rows, steps)
    assert all(signal_problem(r, steps) is None for r in kept)
    assert [r["seq"] for r in kept] == list(range(len(kept)))
    assert (dropped is None) == (len(kept) == len(rows))
    assert dropped is None or "\n" not in dropped
    signals_from_rows(kept)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["episodes", "episode_budget", "total_steps", "steps_in_episode",
                                        "wall_time_s"]), JSON_VALUES),
       st.lists(st.integers(-2**70, 2**70), max_size=5),
       st.lists(st.lists(st.none() | st.floats() | st.integers(-2**70, 2**70), max_size=4), max_size=2))
def test_generated_progress_numbers_are_ranged(numbers, lengths, trust):
    import polars as pl

    from tirl_logging.live import ranged_progress
    doc = ranged_progress({**_progress_doc(), **numbers, "lengths": lengths, "trust_in_zone": trust})
    frame = pl.DataFrame([{k: doc[k] for k in ("episodes", "total_steps")}],
                         schema={"episodes": pl.Int64, "total_steps": pl.Int64})
    assert frame.height == 1
    pl.Series(doc["lengths"], dtype=pl.Int64)
    assert doc["wall_time_s"] is None or 0 <= doc["wall_time_s"] <= 1e9
    assert all(v is None or 0.0 <= v <= 1.0 for s in doc["trust_in_zone"] for v in s)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(["wall_time_s", "total_steps", "error"]), JSON_VALUES), JSON_VALUES)
def test_generated_sweep_outcomes_are_ranged(outcome, jobs):
    from tirl_logging.live import ranged_sweep, sweep_counts
    doc = _sweep()
    doc["outcomes"]["a"].update(outcome)
    if isinstance(jobs, int) and not isinstance(jobs, bool):
        doc["jobs"] = jobs
    if not isinstance(doc["outcomes"]["a"].get("wall_time_s"), (int, float)):
        return                        # read_sweeps skips such a document (``_is_sweep``)
    ranged = ranged_sweep(doc)
    assert 1 <= ranged["jobs"] <= 100_000
    json.dumps(sweep_counts(ranged, {"a": "complete"}), allow_nan=False)


class _CountedPasses(list):
    """A signal log that counts the passes over it (iteration, slices, searches)."""
    passes = 0

    def _pass(self):
        self.passes += 1

    def __iter__(self):
        self._pass()
        return super().__iter__()

    def __reversed__(self):
        self._pass()
        return super().__reversed__()

    def __getitem__(self, index):
        if isinstance(index, slice):
            self._pass()
        return super().__getitem__(index)

    def index(self, *args):
        self._pass()
        return super().index(*args)

    def count(self, value):
        self._pass()
        return super().count(value)

    def __contains__(self, value):
        self._pass()
        return super().__contains__(value)

    def remove(self, value):
        self._pass()
        return super().remove(value)

    def copy(self):
        self._pass()
        return super().copy()


def test_feedback_never_scans_the_earlier_signals():
    """100 requests of 1,000 feedback events (the issue's case: once ~7 s each, every feedback
    scanning every earlier signal): no request passes over the log, and the counts kept as it grows
    give the rates a scan of the whole log gives."""
    from tirl_core.engine.teach_session import TeachSession, teaching_config
    from tirl_core.spec.signal_log import measured_sparsity
    live = TeachSession(teaching_config("exp1", ["maze.size=8"]), 0)
    live.signals = _CountedPasses()
    batch = [{"kind": "feedback", "value": 1, "t": 1}] * 1000
    for _ in range(100):
        shown = live.advance(batch, 1)
    assert live.signals.passes == 0
    assert shown["signals"] == len(live.signals) == 100_000
    assert live.rates() == measured_sparsity(list(live.signals), live.session.steps)   # a pass, after the count
    assert live.rates()["feedback_sparsity"] > 0


# ----------------------------------------------------------------------------- the report folder of the store

@pytest.fixture(scope="module")
def report_store(small_store, tmp_path_factory):
    """A copy of the small store with its report built once (the names the report writes)."""
    from tirl_report.build import build_report
    root = tmp_path_factory.mktemp("report-store") / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    shutil.rmtree(root / "report", ignore_errors=True)
    build_report(root, root / "report", quick=True)
    return root


def test_the_report_never_writes_through_a_planted_temporary_name(report_store, tmp_path):
    from tirl_report.build import build_report
    victim = tmp_path / "victim.txt"
    victim.write_text("untouched")
    names = sorted(p.name for p in (report_store / "report").iterdir() if p.is_file())
    assert "report.md" in names and any(n.endswith(".png") for n in names)
    for name in names:                  # the old fixed temporary names, each a link to the victim
        os.symlink(victim, report_store / "report" / f".{name}.tmp")
    build_report(report_store, report_store / "report", quick=True)
    assert victim.read_text() == "untouched"
    assert all((report_store / "report" / n).is_file() and not (report_store / "report" / n).is_symlink()
               for n in names)


def test_a_symlinked_report_folder_is_refused_in_one_line(report_store, tmp_path):
    from tirl_report.build import build_report
    outside = _outside(tmp_path)
    shutil.move(report_store / "report", tmp_path / "kept")
    os.symlink(outside, report_store / "report")
    try:
        with pytest.raises(StoreError) as err:
            build_report(report_store, report_store / "report", quick=True)
        assert "report is a symlink" in str(err.value) and "\n" not in str(err.value)
        assert not any(outside.iterdir())
    finally:
        os.unlink(report_store / "report")
        shutil.move(tmp_path / "kept", report_store / "report")


@pytest.mark.parametrize("log", [".rerun-viewer.log", ".launches/rerun-live.log"])
def test_a_viewer_log_planted_as_a_symlink_is_never_appended_to(tmp_path, log):
    """``tirl run --live`` logs its viewer to ``<store>/.rerun-viewer.log``, the Launch view to
    ``<store>/.launches/rerun-live.log``: a link planted at either name is refused, never followed."""
    from tirl_logging.viewer import rerun_executable, spawn_viewer
    if rerun_executable() is None:
        pytest.skip("no rerun viewer installed")
    victim = tmp_path / "victim.txt"
    victim.write_text("untouched")
    root = tmp_path / "runs"
    _link(root, log, victim)
    with pytest.raises(StoreError, match="never followed"):
        spawn_viewer(web=True, log=root / log, popen=lambda *a, **k: pytest.fail("a viewer was started"))
    assert victim.read_text() == "untouched"


def test_the_live_viewer_refuses_a_symlinked_launches_folder(tmp_path):
    root, outside = tmp_path / "runs", _outside(tmp_path)
    root.mkdir()
    _link(root, D.LAUNCHES, outside)
    with pytest.raises(StoreError, match=".launches is a symlink"):
        LN.LiveServer().get(root / D.LAUNCHES / "rerun-live.log")
    assert not any(outside.iterdir())


def _counterpart_record(root: Path, run_id: str, config: str, design: str | None = None) -> dict:
    return {"launch_id": "launch-20260101T000000-2", "design": design or run_id, "config": config,
            "grid": LN.grid_record(LN.Grid(seeds=2)), "log": "", "pid": 1, "started": "x"}


def test_a_counterpart_record_names_its_own_runs_counterpart_toml_or_is_refused(taught, tmp_path):
    """The Teach view's "run the simulated counterparts" launch: its record is resumable only when
    it names ``counterpart.toml`` of the run it is named after, in this store."""
    from tirl_logging.human_signals import COUNTERPART_FILE
    root, run_id = taught
    run_dir = tirl_logging.open_store(root).run_dir(run_id).resolve()
    folder = root.resolve() / D.LAUNCHES
    folder.mkdir()
    cases = {"genuine": _counterpart_record(root, run_id, str(run_dir / COUNTERPART_FILE)),
             "another run's name": _counterpart_record(root, run_id, str(run_dir / COUNTERPART_FILE),
                                                       design="exp1-other"),
             "its config.toml": _counterpart_record(root, run_id, str(run_dir / "run.json"))}
    copy = tmp_path / "copy" / run_id
    shutil.copytree(run_dir, copy)
    cases["a copy outside"] = _counterpart_record(root, run_id, str(copy / COUNTERPART_FILE))
    for name, rec in cases.items():
        (folder / f"{rec['launch_id']}.json").write_text(json.dumps(rec))
        [listed] = LN.launches(root)
        if name == "genuine":
            assert listed["problem"] is None and f"--config {run_dir / COUNTERPART_FILE}" in listed["command"]
        else:
            assert listed["problem"] and listed["command"] == "", (name, listed)
            with pytest.raises(LN.LaunchError):
                LN.resume_launch(root, rec)


def test_the_query_view_of_the_shared_link_shows_a_capped_result_and_one_warning(query_store, monkeypatch):
    """``/query?sql=select repeat('x',10000000) from range(200)``: the page shows the rows that fit
    and one line saying how much was cut, never a MessageSizeError or an exception box."""
    from test_dashboard_views import open_view
    from tirl_logging.query import RESULT_MAX_BYTES
    at = open_view(query_store, "query", monkeypatch, query={"sql": "select repeat('x',10000000) from range(200)"},
                   timeout=180)
    [warning] = [w.value for w in at.warning if "cut after" in str(w.value)]
    assert "\n" not in warning and "MB" in warning
    [frame] = [f.value for f in at.dataframe]
    assert 0 < len(frame) < 200 and int(frame.memory_usage(deep=True).sum()) <= RESULT_MAX_BYTES * 1.2
    assert not at.exception and not at.error
