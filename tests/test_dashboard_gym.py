"""The dashboard on a store of Gymnasium env runs (FrozenLake 8x8, CliffWalking 4x12, Taxi without a
grid), recorded with the default sinks: Runs, Compare, Teachers, Trust, Query and Replay open without
an error; Trust draws the grid where the env has one, Taxi on its layout's 5x5 taxi cells and as a
per-state chart; Replay offers each run's recording."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from streamlit.testing.v1 import AppTest
from test_dashboard_views import open_view

import tirl_logging
from tirl_core.spec.config import load_config
from tirl_core.env.gym_tasks import for_env
from tirl_core.engine.runner import run

RUNS = {
    "frozen": ("exp3", "FrozenLake-v1", {"map_name": "8x8", "is_slippery": False}, ["train.episodes=30"]),
    "cliff": ("exp2", "CliffWalking-v1", None, ["train.episodes=12", "teachers.0.schedule.1.start_episode=6",
                                                  "env.reward_scale=0.01", "agent.alpha_actor=0.3"]),
    "taxi": ("exp4", "Taxi-v4", None, ["train.episodes=4", "env.reward_scale=0.05"]),
}


@pytest.fixture(scope="module")
def gym_store(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    root = tmp_path_factory.mktemp("gym") / "runs"
    ids = {}
    for name, (preset, env_id, kwargs, sets) in RUNS.items():
        cfg = for_env(load_config(preset, sets=[f'env.id="gym:{env_id}"', *sets], sparsity=0.6), kwargs=kwargs)
        ids[name] = run(cfg, tirl_logging.make_run_sink(root)).run_id
    return root, ids


def _open(root: Path, view: str, run_id: str, monkeypatch) -> AppTest:
    at = open_view(root, view, monkeypatch, query={"run": run_id}, timeout=120)
    assert not at.error, [e.value for e in at.error]
    return at


def _charts(at: AppTest) -> list[dict]:
    return [json.loads(c.proto.spec) for c in at.get("vega_lite_chart")]


@pytest.mark.parametrize("view", ["runs", "compare", "teachers", "trust", "query", "replay"])
@pytest.mark.parametrize("name", sorted(RUNS))
def test_every_view_opens_on_a_gym_run(gym_store, monkeypatch, view, name):
    root, ids = gym_store
    _open(root, view, ids[name], monkeypatch)


def test_trust_draws_frozen_lake_as_a_grid_with_its_player(gym_store, monkeypatch):
    root, ids = gym_store
    at = _open(root, "trust", ids["frozen"], monkeypatch)
    frames = at.get("iframe")
    assert frames, "the trust player animates square grids"
    html = frames[0].proto.srcdoc
    assert '<script id="payload" type="application/json">' in html, "the player's payload is in the page"
    payload = json.loads(html.split('<script id="payload" type="application/json">', 1)[1].split("</script>", 1)[0])
    assert [p["n"] for p in payload["panels"]] == [8], "FrozenLake 8x8: one panel, an 8x8 grid"


def test_trust_draws_cliff_walking_on_its_4x12_grid(gym_store, monkeypatch):
    root, ids = gym_store
    at = _open(root, "trust", ids["cliff"], monkeypatch)
    assert not at.get("iframe") and "No animation" in " ".join(c.value for c in at.caption)
    assert "Dark cells: walls and the layout's cliff" in " ".join(c.value for c in at.caption)
    specs = _charts(at)
    assert specs and all(s["width"] == 3 * s["height"] for s in specs)     # 12 columns, 4 rows


def test_trust_draws_taxi_as_a_value_per_state(gym_store, monkeypatch):
    root, ids = gym_store
    at = _open(root, "trust", ids["taxi"], monkeypatch)
    specs = _charts(at)
    per_state = [s for s in specs if s["layer"][0]["encoding"].get("x", {}).get("field") == "state"]
    assert len(per_state) == 2        # exp4: two teachers, a value per state each
    for spec in per_state:
        encodings = [layer["encoding"] for layer in spec["layer"]]
        assert encodings[0]["x"]["field"] == "state" and encodings[0]["y"]["field"] == "value"
    grids = [s for s in specs if s not in per_state]
    assert grids and all(s["width"] == s["height"] for s in grids), "the 5x5 taxi grid of the layout"
    assert "500 states drawn on a 5x5 grid x passenger (5) x destination (4)" in " ".join(c.value for c in at.caption)


def test_replay_offers_the_recording_of_a_gym_run(gym_store, monkeypatch):
    root, ids = gym_store
    at = _open(root, "replay", ids["frozen"], monkeypatch)
    assert not [w.value for w in at.warning if "has no recording" in w.value]
    assert any("recording.rrd" in c.value for c in at.code), [c.value for c in at.code]
