"""The dashboard and the teachers' error models (AppTest over a real store): the Teachers view draws
the trust map beside the teacher's true correctness and the reliability diagram of the selected run;
Compare groups by error model when the store has several."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest
from streamlit.testing.v1 import AppTest
from test_dashboard_views import open_view, player, texts

import tirl_logging
from conftest import small_config
from tirl.cli import main
from tirl_core.engine.runner import run
from tirl_report import metrics as report_metrics

LEVELS = {"mistake": "{model='mistake', eps=0.3}", "zone": "{model='zone'}"}


@pytest.fixture(scope="module")
def error_store(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("errors") / "runs"
    ids = {}
    for name, level in LEVELS.items():
        for seed in (0, 1):
            cfg = small_config("exp3", seed=seed, sparsity=0.6, sets=[f"teachers.0.error={level}", "train.max_episodes=40"])
            ids.setdefault(name, []).append(run(cfg, tirl_logging.make_run_sink(root, rerun=False)).run_id)
    return {"root": root, "ids": ids}


def titled(at: AppTest, words: str):
    """The chart whose title holds ``words``."""
    for chart in at.get("vega_lite_chart"):
        if words in json.dumps(json.loads(chart.proto.spec).get("title", "")):
            return chart
    raise AssertionError(f"no chart titled {words!r}")


def chart_values(chart, field: str, having: str | None = None) -> list:
    """Every value of ``field`` in the datasets Streamlit sends with the chart (Arrow IPC), from the
    datasets that also have the column ``having``."""
    out = []
    for d in chart.proto.datasets:
        table = pa.ipc.open_stream(d.data.data).read_all()
        if field in table.column_names and (having is None or having in table.column_names):
            out += table.column(field).to_pylist()
    return out


@pytest.mark.parametrize("model, expected", [("mistake", {0.7}), ("zone", {0.0, 1.0})])
def test_teachers_view_shows_true_correctness_and_calibration(error_store, monkeypatch, model, expected):
    rid = error_store["ids"][model][0]
    at = open_view(error_store["root"], "teachers", monkeypatch, query={"run": rid})
    assert at.selectbox(key="teachers_run").value == rid
    correct = titled(at, "true correctness of")
    values = {round(v, 6) for v in chart_values(correct, "value") if v is not None and v == v}
    assert values == expected                        # the stored map, not a recomputation
    trust = {round(v, 6) for v in chart_values(titled(at, "trust in"), "value") if v is not None and v == v}
    assert len(trust) > 2
    diagram = titled(at, "visited states up to episode")
    bins = chart_values(diagram, "correctness", having="states")
    assert bins and {round(b, 6) for b in bins} <= expected
    metrics = {m.label: m.value for m in at.metric}
    auc = metrics["AUC of 1 − T (visited)"]
    if model == "mistake":
        assert float(auc) == pytest.approx(0.5)       # uniformly unreliable: nothing to tell apart
    else:
        assert 0.0 <= float(auc) <= 1.0
    assert np.isfinite(float(metrics["calibration gap"]))


def test_compare_groups_by_error_model(error_store, monkeypatch):
    at = open_view(error_store["root"], "compare", monkeypatch)
    group = at.multiselect(key="compare_group")
    assert "error_setup" in group.value and "error_model" in group.options
    summary = next(f for f in at.dataframe if "runs" in f.value.columns).value
    labels = " ".join(map(str, summary.iloc[:, 0].tolist()))
    assert "mistake(eps=0.3)" in labels and "zone" in labels


# ----------------------------------------------------------------------------- labels from the stored correctness

MISTAKE_RUNS = {   # a mistake teacher on Exp 3's zoned maze: wrong everywhere, or (scope = zones) in its zone only
    "everywhere": ["--set", "teachers.0.error.eps=0.25"],
    "zones": ["--set", "teachers.0.error.eps=0.5", "--set", "teachers.0.error.scope=zones"],
}


@pytest.fixture(scope="module")
def mistake_store(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("mistake") / "runs"
    for sets in MISTAKE_RUNS.values():
        assert main(["run", "--preset", "exp3", "--set", "teachers.0.error.model=mistake", *sets,
                     "--set", "maze.size=12", "--set", "teachers.0.zones.0.edge=4", "--set", "train.max_episodes=40",
                     "--sparsity", "0.6", "--no-rerun", "--quiet", "--out", str(root)]) == 0
    store = tirl_logging.open_store(root)
    by_scope = {row["teachers.0.error.scope"]: row["run_id"] for row in store.runs().iter_rows(named=True)}
    return {"root": root, "store": store, "ids": by_scope}


@pytest.mark.parametrize("scope, label", [
    ("everywhere", "mistake(eps=0.25): wrong in 25 % of states (25 % inside its zone, 25 % outside)"),
    ("zones", "mistake(eps=0.5)@zones: wrong in 6 % of states (50 % inside its zone, 0 % outside)")])
def test_a_mistake_teacher_is_labelled_from_its_correctness_in_trust_and_teachers(mistake_store, monkeypatch,
                                                                                  scope, label):
    """Exp 3's schedule says 'erroneous' and its teacher has a 16-cell zone: the old label read the
    zone cells ("erroneous in its zone (16 cells), correct outside"). The stored correctness says
    otherwise, and the label says what it says: 1 - c(s) = eps in every state, or eps in the 16 zone
    cells of the 144 (0.5 x 16 / 144 = 5.6 %)."""
    rid = mistake_store["ids"][scope]
    ((_, correct),) = mistake_store["store"].maze(rid)["teachers"][0]["correctness"]
    zone = report_metrics.zone_of(mistake_store["store"].maze(rid), 0)
    eps = 0.25 if scope == "everywhere" else 0.5
    np.testing.assert_allclose(1.0 - correct[zone], eps, rtol=1e-6)          # the table the label reads
    np.testing.assert_allclose(1.0 - correct[~zone], eps if scope == "everywhere" else 0.0, atol=1e-6)
    at = open_view(mistake_store["root"], "trust", monkeypatch, query={"run": rid})
    assert at.selectbox(key="trust_run").value == rid
    assert [ph[1:] for ph in player(at)["panels"][0]["phases"]] == [[label, True]]
    at = open_view(mistake_store["root"], "teachers", monkeypatch, query={"run": rid})
    assert at.selectbox(key="teachers_run").value == rid
    shown = texts(at, "caption").replace("\\", "")        # the label is escaped markdown in the page
    assert f"at episode {at.session_state[f'teachers_episode_{rid}']}: {label}" in shown
    assert "erroneous in its zone" not in shown and "correct outside" not in shown
