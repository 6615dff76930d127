"""The dashboard and the advice models (agent.advice; AppTest over a real store): Compare groups by
advice model, the Teachers view shows each model's per-state trust (Advise's max_a P(a | s), Bayes'
posterior mean) beside the true correctness and says COACH holds none, and every view renders a run
of each."""

from __future__ import annotations

import numpy as np
import pytest
from test_dashboard_error_models import chart_values, titled
from test_dashboard_views import VIEWS, open_view, texts

import tirl_logging
from conftest import small_config
from tirl_core.engine.runner import run

ADVICE = ("tirl", "advise", "bayes", "coach")


@pytest.fixture(scope="module")
def advice_store(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("advice") / "runs"
    ids = {}
    for advice in ADVICE:
        for seed in (0, 1):
            sets = ["train.max_episodes=30"] + ([] if advice == "tirl" else [f"agent.advice={advice}"])
            cfg = small_config("exp3", seed=seed, sparsity=0.6, sets=sets)
            ids.setdefault(advice, []).append(run(cfg, tirl_logging.make_run_sink(root, rerun=False)).run_id)
    return {"root": root, "ids": ids}


def test_compare_groups_by_advice_model(advice_store, monkeypatch):
    at = open_view(advice_store["root"], "compare", monkeypatch)
    group = at.multiselect(key="compare_group")
    assert "agent.advice" in group.value
    summary = next(f for f in at.dataframe if "runs" in f.value.columns).value
    labels = summary.iloc[:, 0].astype(str).tolist()
    assert len(labels) == len(ADVICE)                                 # one group per model, two seeds each
    for advice in ADVICE:
        assert sum(advice in label.split() or advice in label for label in labels) >= 1, (advice, labels)


@pytest.mark.parametrize("advice, low, what", [("advise", 0.25, "max_a P(a | s)"),
                                               ("bayes", 0.0, "posterior mean")])
def test_teachers_view_shows_the_models_trust_beside_the_true_correctness(advice_store, monkeypatch, advice,
                                                                         low, what):
    rid = advice_store["ids"][advice][0]
    at = open_view(advice_store["root"], "teachers", monkeypatch, query={"run": rid})
    assert at.selectbox(key="teachers_run").value == rid
    trust_chart = titled(at, "trust in")
    assert what in trust_chart.proto.spec
    trust = np.array([v for v in chart_values(trust_chart, "value") if v is not None and v == v])
    stored = tirl_logging.open_store(advice_store["root"]).trust_maps(rid, 0)[1][-1]
    # the map drawn is the stored one: Advise's starts at 1/|A| and rises where labels agree
    assert trust.min() >= low - 1e-6 and trust.max() <= 1.0 and len(np.unique(trust)) > 1
    assert np.isclose(np.nanmax(stored), trust.max(), atol=1e-6)
    titled(at, "true correctness of")
    assert f"Advice model **{advice}**" in texts(at, "caption")
    assert {m.label for m in at.metric} >= {"AUC of 1 − T (visited)", "calibration gap"}


def test_teachers_view_says_coach_holds_no_per_state_trust(advice_store, monkeypatch):
    rid = advice_store["ids"]["coach"][0]
    at = open_view(advice_store["root"], "teachers", monkeypatch, query={"run": rid})
    assert "holds no per-state trust" in texts(at, "info")
    titled(at, "true correctness of")
    with pytest.raises(AssertionError, match="no chart titled"):
        titled(at, "trust in")                                            # no blank map
    assert {m.label: m.value for m in at.metric}["trust at s"] == "no per-state trust"


def test_trust_view_names_the_models_map_and_says_coach_holds_none(advice_store, monkeypatch):
    at = open_view(advice_store["root"], "trust", monkeypatch, query={"run": advice_store["ids"]["coach"][0]})
    assert "advice model **coach** holds no per-state trust" in texts(at, "info")
    at = open_view(advice_store["root"], "trust", monkeypatch, query={"run": advice_store["ids"]["advise"][0]})
    assert "advice model **advise**, the map holds the max_a P(a | s)" in texts(at, "caption")


@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("advice", ("advise", "coach"))
def test_every_view_renders_an_advice_run(advice_store, monkeypatch, view, advice):
    rid = advice_store["ids"][advice][0]
    at = open_view(advice_store["root"], view, monkeypatch, query={"run": rid})
    assert not at.exception
