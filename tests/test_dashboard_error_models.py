"""The dashboard and the teachers' error models (AppTest over a real store): the Teachers view draws
the trust map beside the teacher's true correctness and the reliability diagram of the selected run;
Compare groups by error model when the store has several."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest
from streamlit.testing.v1 import AppTest
from test_dashboard_views import open_view

import tirl_logging
from conftest import small_config
from tirl_core.engine.runner import run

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
