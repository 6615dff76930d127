"""A stored teaching session in the dashboard's views (AppTest over a real store): Runs lists it as
teacher kind human, Compare puts it beside its simulated counterparts (``tirl sweep --config
counterpart.toml``) at the same measured sparsity, Trust, Teachers and Replay open it, and Teach
offers to resume it."""

from __future__ import annotations

import json

from pathlib import Path

import pytest
from test_dashboard_views import open_view, player, texts

import tirl_logging
from tirl.cli import main
from tirl.teach_cli import _view, store_session
from tirl_core.engine.teach_session import TeachSession, teaching_config
from tirl_core.spec.signal_log import FEEDBACK, INSTRUCTION


@pytest.fixture(scope="module")
def human_store(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("teach-views") / "runs"
    live = TeachSession(teaching_config("exp1", ["maze.size=8"]), seed=3)
    for r in range(40):
        ev = [{"kind": INSTRUCTION, "value": [1, 2][r % 2], "shown": live.last_step, "t": 0}] if r % 2 == 0 else []
        if r % 5 == 1:
            ev.append({"kind": FEEDBACK, "value": 1, "shown": live.last_step, "t": 0})
        live.advance(ev, 2)
        if r == 7:        # a press replaced before the step it was meant for, and feedback replaced at one step
            live.advance([{"kind": INSTRUCTION, "value": 0, "shown": live.last_step, "t": 0},
                          {"kind": INSTRUCTION, "value": 3, "shown": live.last_step, "t": 0}], 1)
            live.advance([{"kind": FEEDBACK, "value": 1, "shown": live.last_step, "t": 0},
                          {"kind": FEEDBACK, "value": -1, "shown": live.last_step, "t": 0}], 0)
    live.stop()
    stored = store_session(root, live)
    counterpart = Path(stored["run_dir"]) / "counterpart.toml"
    assert main(["sweep", "--config", str(counterpart), "--seeds", "2", "--out", str(root), "--quiet",
                 "--jobs", "1", "--no-rerun"]) == 0
    return {"root": root, "run_id": live.run_id, "view": _view(live, live.view([])), "presses": len(live.signals)}


def test_the_counterparts_teach_as_often_as_the_person(human_store):
    runs = tirl_logging.open_store(human_store["root"]).runs()
    assert runs.height == 3 and set(runs["experiment"]) == {"exp1-human"}
    assert runs["teachers.0.kind"].sort().to_list() == ["human", "simulated", "simulated"]
    assert runs["sparsity"].n_unique() == 1 and runs["teachers.0.instruction_sparsity"].n_unique() == 1


def test_runs_compare_trust_teachers_replay_show_the_human_run(human_store, monkeypatch):
    root, run_id = human_store["root"], human_store["run_id"]
    at = open_view(root, "runs", monkeypatch)
    assert any(run_id in str(frame.value) for frame in at.dataframe) or run_id in texts(at, "markdown")
    at = open_view(root, "compare", monkeypatch)
    assert at.get("vega_lite_chart"), "Compare draws no curve"
    group_by = [m for m in at.multiselect if m.label.startswith("group by")]
    assert group_by and "teachers.0.kind" in group_by[0].options     # you vs the simulated counterparts
    assert "teachers.0.kind" in group_by[0].value, "by default a person is never pooled with the simulated teachers"
    legend = " ".join(json.dumps(spec) for spec in (c.proto.spec for c in at.get("vega_lite_chart")))
    assert "human" in legend and "simulated" in legend
    group_by[0].set_value(["teachers.0.kind"]).run()
    assert not at.exception and at.get("vega_lite_chart")
    for view in ("trust", "teachers", "replay"):
        at = open_view(root, view, monkeypatch, query={"run": run_id})
        assert "Traceback" not in texts(at, "error")
        if view == "trust":      # the engine stored an expert's correctness for the person: not a claim to repeat
            assert {ph[1] for ph in player(at)["panels"][0]["phases"]} == {"a person (correctness unknown)"}
        if view == "teachers":
            assert "a person (correctness unknown)" in texts(at, "caption").replace("\\", "")
            assert "a person (correctness unknown)" in texts(at, "info")


def test_teach_view_offers_to_resume_the_stored_session(human_store, monkeypatch):
    at = open_view(human_store["root"], "teach", monkeypatch)
    boxes = [s for s in at.selectbox if s.label == "session"]
    assert boxes and human_store["run_id"] in boxes[0].options
    assert "Start teaching" in [b.label for b in at.button]


def test_teach_view_on_an_empty_store(tmp_path, monkeypatch):
    (tmp_path / "runs").mkdir()
    at = open_view(tmp_path / "runs", "teach", monkeypatch)
    assert "No stopped teaching session" in texts(at, "caption")


def test_the_teach_counter_is_the_stored_runs_count(human_store):
    store = tirl_logging.open_store(human_store["root"])
    episodes = store.episodes(human_store["run_id"]).collect()
    stored = sum(int(episodes[c].sum()) for c in ("instructions_t0", "feedback_pos_t0", "feedback_neg_t0"))
    assert human_store["view"]["used"] == stored
    assert human_store["presses"] > stored          # replaced presses and the stop are not signals


def test_a_persons_run_is_labelled_as_theirs(human_store, monkeypatch):
    root, run_id = human_store["root"], human_store["run_id"]
    sparsity = tirl_logging.open_store(root).runs(run_id=run_id)["sparsity"][0]
    at = open_view(root, "runs", monkeypatch)
    table = next(f.value for f in at.dataframe if "flag" in f.value.columns)
    row = table[table["id"] == run_id.rsplit("-", 1)[-1]].iloc[0]
    assert row["flag"] == "stopped by you" and row["cut_episodes"] == 0      # the stop is not a cut
    at = open_view(root, "compare", monkeypatch)
    legend = " ".join(c.proto.spec for c in at.get("vega_lite_chart"))
    assert f"{sparsity:g}" not in legend                   # never the six stored digits
    assert "episode cut at the step limit" not in legend      # the person's last episode ended where they stopped
    at = open_view(root, "trust", monkeypatch, query={"run": run_id})
    assert f"measured sparsity {sparsity:.2f}" in " ".join(player(at)["panels"][0]["title"].split())
