"""The dashboard's chart caches over the small real store: a chart is sent as ``st.altair_chart``
sends it, a new session on a warm server builds none of the Teachers view's charts again, and a
change of Compare's centre recomputes the bands only (calls counted on the real functions)."""

from __future__ import annotations

import functools
import json
import shutil
import threading
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import streamlit as st
from streamlit.elements.vega_charts import _convert_altair_to_vega_lite_spec
from streamlit.testing.v1 import AppTest

from dashboard import charts, comparisons, data
from tirl_report import figures, stats
from tirl_report.curves import curves_spec, named_tables

APP = Path(__file__).resolve().parent.parent / "dashboard" / "app.py"


@pytest.fixture(scope="module")
def settled_root(store_root, tmp_path_factory) -> Path:
    """The session store without its run still being written (a hidden working folder): a store with
    one is read anew every ``data.LIVE_REFRESH_S`` (its signature changes), so two script runs
    astride that tick would recompute what these tests count as cached."""
    root = tmp_path_factory.mktemp("settled") / "runs"
    shutil.copytree(store_root, root, symlinks=True, ignore=shutil.ignore_patterns(".tmp-*"))
    return root


def fresh() -> None:
    """A server's caches emptied (the Reload button's)."""
    st.cache_data.clear()
    data.forget_store()


def composed_ahead() -> None:
    """Wait for the threads composing Compare's other layout (comparisons.compose_ahead)."""
    for thread in threading.enumerate():
        if thread.name == "tirl-compose-ahead":
            thread.join(60)


def counted(monkeypatch, owner, name: str) -> list:
    """Replace ``owner.name`` by itself counting its calls (the real function still runs)."""
    real, calls = getattr(owner, name), []

    @functools.wraps(real)
    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)
    monkeypatch.setattr(owner, name, counting)
    return calls


def session(root: Path, view: str, monkeypatch, query: dict | None = None) -> AppTest:
    """A new session (a page load) on the server's caches, after its first script run."""
    monkeypatch.setenv(data.RUNS_ENV, str(root))
    at = AppTest.from_file(str(APP), default_timeout=90)
    for key, value in (query or {}).items():
        at.query_params[key] = value
    at.switch_page(f"views/{view}.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    return at


def sent(at: AppTest) -> list[tuple[str, list]]:
    """Every chart of the page as sent: its spec and its datasets."""
    return [(c.proto.spec, sorted((d.name, d.data.data) for d in c.proto.datasets)) for c in at.get("vega_lite_chart")]


def test_a_chart_is_sent_as_st_altair_chart_sends_it():
    walls = np.zeros((4, 4), dtype=bool)
    walls[1, 2] = True
    values = np.where(walls, np.nan, np.linspace(0, 1, 16).reshape(4, 4))
    chart = figures.trust_map_chart(walls, values=values, path=[(0, 0), (0, 1)], title="trust", cell=10)
    assert charts.vega_lite_spec(chart) == _convert_altair_to_vega_lite_spec(chart)
    assert charts.vega_lite_spec(chart)["datasets"], "the tables travel as Arrow datasets"
    bars = figures.action_values_chart({"H": np.array([0.5, -1.0, 0.0, 2.0])}, np.array([True, False, False, True]))
    assert charts.vega_lite_spec(bars) == _convert_altair_to_vega_lite_spec(bars)


def test_a_new_teachers_session_builds_no_chart_again(settled_root, small_store, monkeypatch):
    exp4 = next(r for r in small_store.by_preset["exp4"] if "-s0-" in r)
    fresh()
    built = {name: counted(monkeypatch, figures, name)
             for name in ("policy_chart", "trust_map_chart", "signals_chart", "action_values_chart")}
    first = session(settled_root, "teachers", monkeypatch, {"run": exp4})
    assert len(built["policy_chart"]) == 2 and built["trust_map_chart"] and built["signals_chart"], \
        {name: len(c) for name, c in built.items()}
    before = {name: len(c) for name, c in built.items()}
    second = session(settled_root, "teachers", monkeypatch, {"run": exp4})
    assert {name: len(c) for name, c in built.items()} == before      # every chart from the cache
    assert sent(second) == sent(first) and len(sent(first)) >= 6
    # another episode: its charts are built for it (the cache keys on the inputs, not the page)
    key = f"teachers_episode_{exp4}"
    widget = next(w for w in list(second.slider) + list(second.select_slider) if w.key == key)
    first_episode = widget.options[0] if type(widget).__name__ == "SelectSlider" else widget.min
    widget.set_value(type(widget.value)(first_episode)).run()
    assert not second.exception
    assert len(built["policy_chart"]) == before["policy_chart"] + 2

def test_a_change_of_centre_recomputes_the_bands_only(settled_root, monkeypatch):
    fresh()
    lines = counted(monkeypatch, comparisons, "group_mean_x")      # run_lines: once per read of the lines
    bands = counted(monkeypatch, stats, "group_curves_fast")
    composed = counted(monkeypatch, comparisons, "curves_spec")
    at = session(settled_root, "compare", monkeypatch)
    composed_ahead()
    assert lines and bands and composed
    n_lines, n_bands, n_composed = len(lines), len(bands), len(composed)
    title = json.loads(at.get("vega_lite_chart")[0].proto.spec)["title"]
    at.radio(key="compare_estimator").set_value("median").run()
    composed_ahead()
    assert not at.exception
    assert len(lines) == n_lines and len(composed) == n_composed      # the run lines and the chart's spec kept
    assert len(bands) == n_bands + 1                                  # the median's bands computed
    median_title = json.loads(at.get("vega_lite_chart")[0].proto.spec)["title"]
    assert "(mean," in title and median_title == title.replace("(mean,", "(median,")


LOOK = dict(title="steps to complete the episode (IQM, 95% bootstrap band over seeds)", y_title="steps",
            width=640, height=360, columns=2, legend_title="sparsity", interactive=True, overview=True, controls=True,
            unbound=(), x="episode", log_y=True, smooth="off", per_seed=False, show_cuts=True)
SERIES = {   # series -> colour (None: the series' own, records.group_color)
    "one": {"all (n=20)": None},
    "two sharing a colour": {"0.2 (n=3)": "#1f77b4", "0.6 (n=3)": "#1f77b4"},
    "five, paths in names": {"maze.size=12 · 0.6 (n=5)": "#d62728", "a[0] (n=5)": None, "b\\c (n=5)": "#d62728",
                             "0.2 (n=5)": None, "x.y (n=5)": "#d62728"},
    "long labels": {f"exp{i} · sparsity 0.{i} · paper reading (n=20)": None for i in range(3)},
}


def direct(series: tuple, kinds: tuple, panels: tuple, look: dict) -> dict:
    return curves_spec(named_tables(comparisons.CHART_DATA, kinds, len(panels)), "series", list(series), kinds,
                       n_runs=True, panels=panels, **look).to_dict(validate=False)


@pytest.mark.parametrize("panels", [(), ("exp1", "exp2 · a.b [0]", "exp3")])
@pytest.mark.parametrize("kinds", [("curve", "swap"), ("curve", "run", "flagged", "cut")])
def test_the_composed_spec_with_the_series_put_back_is_the_direct_one(panels, kinds):
    """One composed spec serves every grouping: with its series, colours, dashes, texts and panel
    titles put back it is the spec Altair composes for them."""
    fresh()
    for name, colored in SERIES.items():
        series = tuple(colored)
        look = {**LOOK, "colors": {s: c for s, c in colored.items() if c}, "title": f"{name} (median, 95%)"}
        assert comparisons.chart_spec("series", series, kinds, True, panels, look) == direct(series, kinds, panels, look), name
    other = {**LOOK, "y_title": "return"}
    series = ("0.2 (n=3)", "0.6 (n=3)")
    assert comparisons.chart_spec("series", series, kinds, True, panels, other) == direct(series, kinds, panels, other)
    assert "\\u0000" not in json.dumps(comparisons.chart_spec("series", series, kinds, True, panels, other))


def test_a_new_grouping_composes_no_chart_again(monkeypatch):
    fresh()
    composed = counted(monkeypatch, comparisons, "curves_spec")
    for colored in SERIES.values():
        if not any(len(s) > 24 for s in colored):
            comparisons.chart_spec("series", tuple(colored), ("curve",), True, (), {**LOOK, "colors": {}})
    assert len(composed) == 1


def test_differing_fields_over_several_groupings():
    runs = pl.DataFrame({"run_id": list("abcdef"), "sparsity": [0.2, 0.2, 0.6, 0.6, 0.2, 0.6],
                         "variant": ["paper"] * 6, "seed": [0, 1, 0, 1, 0, 0],
                         "maze.size": [12, 12, 12, 12, 60, 60], "maze.zone_edge": [4, 4, 4, 4, 20, 20],
                         "agent.lr": [0.1] * 6})
    assert comparisons.differing_fields(runs, ["sparsity"]) == {"maze.size": [12, 60]}
    assert comparisons.differing_fields(runs, ["sparsity", "maze.size"]) == {}
    assert comparisons.differing_fields(runs, []) == {"sparsity": [0.2, 0.6], "maze.size": [12, 60]}


def test_the_other_layout_is_composed_ahead(settled_root, monkeypatch):
    """Over several experiments the page composes the other layout (one panel per experiment, or one
    chart) in a thread of its own: the toggle that switches to it composes nothing."""
    fresh()
    composed = counted(monkeypatch, comparisons, "curves_spec")
    at = session(settled_root, "compare", monkeypatch)
    assert "experiment" in at.multiselect(key="compare_group").value
    composed_ahead()
    facet = at.toggle(key="compare_facet")
    n, spec_before = len(composed), json.loads(at.get("vega_lite_chart")[0].proto.spec)
    facet.set_value(not facet.value).run()
    composed_ahead()
    assert not at.exception
    spec = json.loads(at.get("vega_lite_chart")[0].proto.spec)
    assert len(composed) == n and ("concat" in spec["vconcat"][0]) != ("concat" in spec_before["vconcat"][0])
