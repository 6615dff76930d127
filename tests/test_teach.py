"""Teaching sessions without a browser: the signal log and its table, when signals apply, resume by
replay (bitwise), the stored run (a replay of the stored signals gives its tables bit for bit), and
the ``tirl teach serve`` protocol over a real process."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

import tirl_logging
from tirl.cli import main
from tirl.teach_cli import load_session, store_session
from tirl_core.spec.config import HUMAN, from_dict, RunConfig
from tirl_core.engine.session import Session
from tirl_core.engine.teach_session import TeachSession, teaching_config
from tirl_core.spec.signal_log import FEEDBACK, INSTRUCTION, STOP, SIGNALS_FILE, measured_sparsity, signals_from_rows
from tirl_logging.human_signals import differing_tables, read_signals, write_signals
from tirl_logging.errors import StoreError

SETS = ["maze.size=8"]


def events(*pairs, shown=-1):
    return [{"kind": INSTRUCTION if kind == "i" else FEEDBACK, "value": v, "shown": shown, "t": 1_700_000_000_000 + i}
            for i, (kind, v) in enumerate(pairs)]


def scripted(live: TeachSession, rounds: int = 30) -> None:
    """A fixed teaching script: instructions toward the goal side, praise and blame, batches of 1-4."""
    for r in range(rounds):
        ev = []
        if r % 3 == 0:
            ev += events(("i", [1, 2][r % 2]))
        if r % 4 == 1:
            ev += events(("f", 1 if r % 8 == 1 else -1), shown=live.last_step)
        if r % 7 == 3:
            ev += events(("i", 3), ("i", 2))        # the first is replaced before any step takes it
        live.advance(ev, 1 + r % 4)


@pytest.fixture
def live():
    s = TeachSession(teaching_config("exp1", SETS), seed=3)
    scripted(s)
    return s


def test_teaching_config_puts_the_person_first_and_keeps_chosen_teachers():
    cfg = teaching_config("exp4", SETS + ["teachers.0.zones.0.edge=3", "teachers.1.zones.0.edge=3"], keep=[1])
    assert [t.kind for t in cfg.teachers] == [HUMAN, "simulated"]
    assert cfg.teachers[1].name == "teacher B" or cfg.teachers[1].zones        # the preset's teacher 1
    assert cfg.experiment == "exp4-human"
    assert cfg.teachers[0].p_instruction == 0.0 and cfg.teachers[0].p_feedback == 0.0
    cfg.teachers[0].sparsity = 0.7                     # measured values never make the engine speak
    assert cfg.teachers[0].p_instruction == 0.0


def test_instruction_applies_to_the_next_step_and_feedback_to_the_last(live):
    s = TeachSession(teaching_config("exp1", SETS), seed=1)
    s.advance([], 2)
    view = s.advance(events(("f", -1), ("i", 1)), 3)
    fb, ins = s.signals[0], s.signals[1]
    assert (fb.kind, fb.step, fb.applied) == (FEEDBACK, 1, True)        # judged step 1, the last played
    assert (ins.kind, ins.step, ins.applied) == (INSTRUCTION, 2, True)  # played with step 2, the next one
    rows = s.session._rows
    assert rows["feedback"][0, 1] == -1 and rows["instruction"][0, 2] == 1
    assert rows["instruction"][0, 3] == -1 and rows["instruction"][0, 4] == -1   # one press, one step
    assert [st["g"] for st in view["steps"]] == [2, 3, 4]
    assert view["steps"][0]["instruction"] == 1 and view["steps"][0]["why"]
    s.advance(events(("i", 3), ("i", 0)), 1)
    assert [(x.value, x.applied) for x in s.signals[2:]] == [(3, False), (0, True)]
    s.advance(events(("f", 1), ("f", -1)), 0)
    assert [(x.value, x.applied, x.step) for x in s.signals[4:]] == [(1, False, 5), (-1, True, 5)]
    assert s.session._rows["feedback"][0, 5] == -1


def test_why_names_the_reason():
    from tirl_core.spec.signal_log import explain
    kw = dict(k=0, trust_threshold=0.6, ifr=0.6, n_teachers=1)
    assert explain(1, 1, 0, 0.8, **kw).startswith("followed")
    assert "< Tthr" in explain(1, 2, -1, 0.4, **kw)
    assert "ifr coin" in explain(1, 2, -1, 0.9, **kw)
    assert "ifr coin" in explain(1, 2, -1, 0.6, **kw)              # trust at Tthr is trusted (follow_rule)
    assert explain(-1, 2, -1, 0.9, **kw) == ""
    # the trust the step used decides under the oracle too; zero trust never passes, even at Tthr 0
    assert "< Tthr" in explain(1, 2, -1, 0.0, **kw, trust_mode="oracle")
    assert explain(1, 2, -1, 0.0, **{**kw, "trust_threshold": 0.0}, trust_mode="oracle") == "ignored: zero trust"
    assert "ifr coin" in explain(1, 2, -1, 0.2, **kw, trust_mode="off")


def test_replay_of_the_log_gives_the_live_session_bitwise(live):
    live.stop()
    live.advance(events(("i", 2)), 5)           # the stop cut the episode; the session carries on
    again = TeachSession.replayed(live.cfg, 3, live.run_id, live.signals, live.session.steps)
    assert again.fingerprints() == live.fingerprints()
    assert np.array_equal(again.session.trust, live.session.trust)
    assert np.array_equal(again.session.h, live.session.h)


def test_trust_and_h_equal_a_plain_session_driven_by_the_same_signals(live):
    """Independent of TeachSession's replay: the Session API itself, step by step."""
    plain = Session(live.cfg, seed=3)
    by_step = {}
    for sig in live.signals:
        by_step.setdefault(sig.step, []).append(sig)
    for g in range(live.session.steps):
        ins = [x.value for x in by_step.get(g, []) if x.kind == INSTRUCTION and x.applied]
        plain.step(instruction={0: ins[-1]} if ins else None)
        for x in by_step.get(g, []):
            if x.kind == FEEDBACK and x.applied:
                plain.give_feedback({0: x.value})
    assert np.array_equal(plain.trust, live.session.trust) and np.array_equal(plain.h, live.session.h)
    assert np.array_equal(plain.v, live.session.v) and np.array_equal(plain.policy, live.session.policy)
    assert not np.array_equal(plain.h[0], Session(live.cfg, seed=3).h[0])     # the signals moved H


def test_signal_table_round_trip_and_checks(tmp_path, live):
    rows = [s.row() for s in live.signals]
    run_dir = tmp_path / "x" / "r"
    run_dir.mkdir(parents=True)
    write_signals(run_dir / SIGNALS_FILE, "r", rows)
    assert not list(run_dir.glob("*.part"))
    assert read_signals(tmp_path, run_dir) == rows
    table = pq.read_table(run_dir / SIGNALS_FILE)
    assert table.column("run_id").to_pylist() == ["r"] * len(rows)
    (run_dir / SIGNALS_FILE).write_bytes(b"PAR1 not parquet")
    with pytest.raises(StoreError, match="unreadable Parquet"):
        read_signals(tmp_path, run_dir)
    with pytest.raises(StoreError, match="not a teaching session"):
        read_signals(tmp_path, tmp_path)


def test_stored_session_is_a_run_and_replays_bit_for_bit(tmp_path, live, capsys):
    root = tmp_path / "runs"
    live.stop()
    stored = store_session(root, live)
    store = tirl_logging.open_store(root)
    m = store.manifest(live.run_id)
    assert m["status"] == "complete" and m["teaching"]["kind"] == HUMAN
    rates = measured_sparsity(live.signals, live.session.steps)
    assert m["config"]["teachers"][0]["kind"] == HUMAN
    assert m["config"]["teachers"][0]["instruction_sparsity"] == rates["instruction_sparsity"]
    assert m["key"]["sparsity"] == rates["sparsity"] and m["key"]["teacher_setup"] == "human"
    assert read_signals(root, store.run_dir(live.run_id)) == [s.row() for s in live.signals]
    steps = store.steps(live.run_id).collect().sort("global_step")
    played = {s.step: s.value for s in live.signals if s.kind == INSTRUCTION and s.applied}
    got = {g: a for g, a in zip(steps["global_step"].to_list(), steps["instruction_t0"].to_list()) if a >= 0}
    assert got == played
    assert stored["fingerprints"] == live.fingerprints()
    assert main(["teach", "verify", live.run_id, "--out", str(root)]) == 0
    assert "bit for bit" in capsys.readouterr().out


def test_resume_from_the_store_replays_then_appends(tmp_path, live):
    root = tmp_path / "runs"
    live.stop()
    store_session(root, live)
    first = tirl_logging.open_store(root).steps(live.run_id).collect().sort("global_step")
    resumed, source = load_session(root, live.run_id)
    assert source == {"from": "run"} and resumed.sitting == 1
    assert resumed.fingerprints() == live.fingerprints()
    resumed.advance(events(("i", 1), ("f", 1)), 6)
    resumed.stop()
    store_session(root, resumed)
    store = tirl_logging.open_store(root)
    after = store.steps(live.run_id).collect().sort("global_step")
    assert after.height == first.height + 6
    # the first sitting unchanged (the key's measured sparsity is the whole session's)
    assert after.head(first.height).drop("sparsity").equals(first.drop("sparsity"))
    assert after["sparsity"][0] == store.manifest(live.run_id)["key"]["sparsity"] != first["sparsity"][0]
    rows = read_signals(root, store.run_dir(live.run_id))
    assert rows[-1]["kind"] == STOP and rows[-1]["sitting"] == 1
    assert store.manifest(live.run_id)["teaching"]["sittings"] == 2
    # a replay of the stored signals into another store gives the same tables
    other = tmp_path / "other"
    sigs = signals_from_rows(rows)
    cfg = from_dict(RunConfig, store.manifest(live.run_id)["config"])
    again = TeachSession.replayed(cfg, 3, live.run_id, sigs, after.height,
                                  sink=tirl_logging.make_run_sink(other, progress=False, rerun=False))
    again.session.close()
    assert differing_tables(root, other, live.run_id) == []


def test_serve_protocol_over_a_real_process(tmp_path):
    root = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "tirl", "teach", "serve", "--preset", "exp1",
                             "--set", "maze.size=8", "--seed", "2", "--out", str(root)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    hello = json.loads(proc.stdout.readline())
    assert hello["ok"] and hello["hello"]["teachers"] == ["human"]

    def ask(doc):
        proc.stdin.write(json.dumps(doc) + "\n")
        proc.stdin.flush()
        return json.loads(proc.stdout.readline())

    assert ask({"op": "advance", "events": events(("i", 1)), "n": 3})["view"]["global"] == 3
    bad = ask({"op": "advance", "events": [{"kind": "instruction", "value": 9}], "n": 1})
    assert not bad["ok"] and "not an action" in bad["error"]
    assert ask({"op": "nonsense"})["ok"] is False
    reply = ask({"op": "stop"})
    assert reply["ok"] and reply["stored"]["total_steps"] == 3
    assert proc.wait(30) == 0
    assert tirl_logging.open_store(root).manifest(reply["stored"]["run_id"])["teaching"]["instructions"] == 1


def test_serve_stores_the_session_when_its_input_ends(tmp_path):
    root = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "tirl", "teach", "serve", "--preset", "exp1",
                             "--set", "maze.size=8", "--out", str(root)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    run_id = json.loads(proc.stdout.readline())["hello"]["run_id"]
    proc.stdin.write(json.dumps({"op": "advance", "events": [], "n": 4}) + "\n")
    proc.stdin.flush()
    proc.stdout.readline()
    proc.stdin.close()                       # the dashboard went away
    assert proc.wait(60) == 0
    assert tirl_logging.open_store(root).manifest(run_id)["total_steps"] == 4


def test_serve_refuses_a_bad_start_in_one_line(tmp_path):
    done = subprocess.run([sys.executable, "-m", "tirl", "teach", "serve", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert json.loads(done.stdout) == {"ok": False, "error": "teach serve: give --preset (a new session) or "
                                                              "--resume RUN_ID"}
    assert done.stderr.startswith("tirl: error: teach serve: give --preset") and done.stderr.count("\n") == 1


def test_serve_stores_the_session_on_sigterm_and_a_dead_one_resumes_from_its_journal(tmp_path):
    import signal
    import time
    root = tmp_path / "runs"
    argv = [sys.executable, "-m", "tirl", "teach", "serve", "--preset", "exp1", "--set", "maze.size=8",
            "--blind", "--out", str(root)]
    proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    run_id = json.loads(proc.stdout.readline())["hello"]["run_id"]
    proc.stdin.write(json.dumps({"op": "advance", "events": events(("i", 2)), "n": 5}) + "\n")
    proc.stdin.flush()
    proc.stdout.readline()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(60) == 0
    m = tirl_logging.open_store(root).manifest(run_id)
    assert m["total_steps"] == 5 and m["teaching"]["blind"] is True
    # a second session killed outright: its journal (written every few seconds) is what is left
    proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    run_id = json.loads(proc.stdout.readline())["hello"]["run_id"]
    for n in (3, 4):
        proc.stdin.write(json.dumps({"op": "advance", "events": events(("i", 1)), "n": n}) + "\n")
        proc.stdin.flush()
        proc.stdout.readline()
        time.sleep(3.2)               # past the journal's interval (no timing is asserted)
    proc.kill()
    proc.wait(30)
    from tirl_logging.human_signals import journals
    assert run_id in journals(root)
    resumed, source = load_session(root, run_id)
    assert source == {"from": "journal"} and resumed.session.steps in (3, 7) and resumed.blind


def test_a_person_beside_simulated_teachers_mtis_replays_too():
    sets = SETS + ["teachers.0.zones.0.edge=3", "teachers.1.zones.0.edge=3"]
    live = TeachSession(teaching_config("exp4", sets, keep=[0, 1]), seed=5)
    assert live.session.names[0] == "human" and len(live.session.names) == 3
    whys = []
    for r in range(120):
        view = live.advance(events(("i", r % 4)) if r % 2 == 0 else [], 3)
        whys += [st["why"] for st in view["steps"] if st["why"]]
    choosers = set(live.session._rows["chooser"][: live.session._fill].tolist())
    assert {-1, 1, 2} <= choosers or {-1, 1} <= choosers            # the simulated teachers were followed too
    assert any(w.startswith("followed") for w in whys) and any(w.startswith("ignored") for w in whys)
    again = TeachSession.replayed(live.cfg, 5, live.run_id, live.signals, live.session.steps)
    assert again.fingerprints() == live.fingerprints()


def test_a_session_stopped_before_any_step_stores_nothing(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "tirl", "teach", "serve", "--preset", "exp1",
                             "--set", "maze.size=8", "--out", str(tmp_path / "runs")],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    json.loads(proc.stdout.readline())
    proc.stdin.write(json.dumps({"op": "stop"}) + "\n")
    proc.stdin.flush()
    assert json.loads(proc.stdout.readline()) == {"ok": True, "stored": None}
    assert proc.wait(30) == 0
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").glob("*/*/run.json"))


def test_the_person_can_play_where_a_simulated_teacher_errs():
    cfg = teaching_config("exp3", SETS + ["teachers.0.zones.0.edge=3"], zones_of=0)
    assert cfg.teachers[0].kind == HUMAN and len(cfg.teachers) == 1 and cfg.teachers[0].zones[0].edge == 3
    live = TeachSession(cfg, seed=0)
    live.advance([], 60)
    rows = live.session._rows
    n = live.session._fill
    assert rows["in_zone"][0, :n].any() or live.session.engine.teachers.zone[0].any()
    with pytest.raises(Exception, match="no teacher 4"):
        teaching_config("exp3", SETS, zones_of=4)


def test_tirl_run_refuses_a_config_with_a_person_in_one_line(tmp_path, live):
    from tirl_core.spec.toml_file import config_toml
    path = tmp_path / "human.toml"
    path.write_text(config_toml(live.stored_config()))
    done = subprocess.run([sys.executable, "-m", "tirl", "run", "--config", str(path), "--out",
                           str(tmp_path / "runs")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "teachers.0 is a person (kind human)" in done.stderr
