"""The dashboard's story (issue 13) under streamlit.testing (AppTest) over the story store: a trapped
run, a run with cut episodes, a silent teacher, two readings, a report. What each view shows by
default, what it warns about, and that its settings go to the URL and come back from it."""

from __future__ import annotations

import json

import polars as pl
from test_dashboard_views import charts, open_view, player, texts
from test_dashboard_views import table_with as pandas_table

from dashboard import data


def table_with(at, column: str) -> pl.DataFrame:
    return pl.from_pandas(pandas_table(at, column))


def legend_of(spec: dict) -> list[str]:
    """The legend entries of the Compare chart (the colour scale's domain)."""
    found = []

    def walk(node):
        if isinstance(node, dict):
            color = node.get("encoding", {}).get("color", {}) if isinstance(node.get("encoding"), dict) else {}
            if color.get("field") == "series" and color.get("scale", {}).get("domain"):
                found.extend(color["scale"]["domain"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(spec)
    return list(dict.fromkeys(found))


# ----------------------------------------------------------------------------- Compare

def test_compare_defaults_to_the_paper_reading_with_n_in_the_legend(story_store, monkeypatch):
    at = open_view(story_store["root"], "compare", monkeypatch)
    assert at.multiselect(key="compare_readings").value == ["paper", "no-teacher"]
    # the trapped and the cut runs were made with other train limits: those fields join the grouping
    limits = ["train.step_cut_factor", "train.stop_after_cut_episodes"]
    assert at.multiselect(key="compare_group").value == ["experiment", "sparsity", "variant", *limits]
    assert "train.stop_after_cut_episodes" in texts(at, "caption")
    legend = legend_of(charts(at)[0])
    paper = "exp3 · 0.6 · paper · train.step_cut_factor=100 · train.stop_after_cut_episodes=0"
    trapped = "exp3 · 0.6 · paper · train.step_cut_factor=1 · train.stop_after_cut_episodes=3"
    assert f"{paper} (n=2)" in legend and not any("literal" in e for e in legend), legend
    assert f"{trapped} (n = 1, no CI)" in legend
    assert any(e.startswith("exp3 · 0 · paper") and e.endswith("(n = 1, no CI)") for e in legend)   # the silent teacher
    assert any(e.startswith("no-teacher") for e in legend) and not any(e.startswith("none") for e in legend), legend
    summary = table_with(at, "runs with cut episodes")
    label = " · ".join(["experiment", "sparsity", "variant", *limits])
    row = summary.filter(pl.col(label) == trapped)
    assert row["runs"].item() == 1 and row["trapped"].item() == 1
    assert row["total_steps_text"].item().endswith("(n = 1, no CI)")
    assert "had episodes cut at the step limit" in texts(at, "caption")
    spec = json.dumps(charts(at)[0])
    assert '"bind": "legend"' in spec and '"name": "brush"' in spec and "episode cut at the step limit" in spec


def test_compare_warns_when_a_group_mixes_readings_and_tells_them_apart(story_store, monkeypatch):
    at = open_view(story_store["root"], "compare", monkeypatch)
    at.multiselect(key="compare_readings").set_value(["paper", "literal"]).run()
    assert any("literal" in e for e in legend_of(charts(at)[0]))       # the variant is in the grouping
    at.multiselect(key="compare_group").set_value(["experiment", "sparsity"]).run()
    # seed 0 of both readings would count twice in a group: the reading joins the grouping, and the page says so
    assert "`variant` (literal, paper)" in texts(at, "warning") and "join the grouping" in texts(at, "warning")
    assert any("literal" in e for e in legend_of(charts(at)[0]))
    at.multiselect(key="compare_readings").set_value(["paper"]).run()
    at.multiselect(key="compare_group").set_value(["sparsity"]).run()
    assert "pools runs of" in texts(at, "warning") and "experiments" in texts(at, "warning")


def test_compare_settings_round_trip_through_the_url(story_store, monkeypatch):
    query = {"reading": "paper,literal", "group": "experiment,variant", "center": "median", "x": "steps",
             "smooth": "ema0.9", "range": "10,90", "seeds": "1", "exp": "exp2,exp3", "log": "0"}
    at = open_view(story_store["root"], "compare", monkeypatch, query=query)
    assert at.multiselect(key="compare_readings").value == ["paper", "literal"]
    assert at.multiselect(key="compare_group").value[:2] == ["experiment", "variant"]
    assert at.radio(key="compare_estimator").value == "median" and at.slider(key="compare_range").value == (10, 90)
    assert at.multiselect(key="compare_experiments").value == ["exp2", "exp3"]
    # the display controls are the chart's: the URL gives their state when the page opens
    chart = charts(at)[0]
    state = {p["name"]: p["value"] for p in chart["params"] if "bind" in p and "select" not in p}
    assert state == {"logy": False, "smooth": "ema0.9", "xaxis": "steps", "logx": False, "seeds": True, "band": True,
                     "cuts": True}
    assert "median" in json.dumps(chart)
    assert dict(at.query_params) | {} and at.query_params["center"] == "median"
    at.radio(key="compare_estimator").set_value("iqm").run()
    assert at.query_params["center"] == "iqm"
    at.radio(key="compare_estimator").set_value("mean").run()
    assert "center" not in at.query_params                 # a default leaves the URL
    junk = open_view(story_store["root"], "compare", monkeypatch,
                     query={"group": "../../etc,experiment", "center": "rm -rf", "range": "5,1"})
    assert junk.radio(key="compare_estimator").value == "mean" and not junk.exception


def test_the_selection_survives_a_reload_through_the_url(story_store, monkeypatch):
    root = story_store["root"]
    chosen = [story_store["trapped"], story_store["cut"]]
    at = open_view(root, "compare", monkeypatch, session={data.SELECTION_KEY: chosen})
    sel = at.query_params["sel"]
    assert sorted(sel.split(",")) == sorted(r.rsplit("-", 1)[-1] for r in chosen)
    reloaded = open_view(root, "compare", monkeypatch, query={"sel": sel})     # a new session, the same link
    assert sorted(reloaded.session_state[data.SELECTION_KEY]) == sorted(chosen)
    assert reloaded.radio(key="compare_scope").value == "selected runs"
    forged = open_view(root, "runs", monkeypatch, query={"sel": "nothere,../../x"})
    assert forged.session_state[data.SELECTION_KEY] == []


# ----------------------------------------------------------------------------- Runs

def test_runs_shows_the_metrics_and_flags_with_one_column_per_fact(story_store, monkeypatch):
    at = open_view(story_store["root"], "runs", monkeypatch)
    table = table_with(at, "flag")
    for col in ("id", "final10", "final_success", "episodes_to_converge", "traj_own_t0", "traj_out_t0", "cut_episodes",
                "wall_time_s"):
        assert col in table.columns, col
    assert "run_id" not in table.columns and "status" in table.columns     # some runs are not complete here
    flags = dict(zip(table["id"], table["flag"]))
    assert flags[story_store["trapped"].rsplit("-", 1)[-1]] == "trapped"
    assert flags[story_store["cut"].rsplit("-", 1)[-1]].startswith("cut ×")
    at.multiselect(key="runs_filter_status").set_value(["complete"]).run()
    assert "status" not in table_with(at, "flag").columns                   # every row complete: no status column


def test_runs_metric_filter_and_its_url(story_store, monkeypatch):
    root = story_store["root"]
    at = open_view(root, "runs", monkeypatch, query={"where": "trapped"})
    assert at.text_input(key="runs_metric_filter").value == "trapped"
    assert table_with(at, "flag")["flag"].to_list() == ["trapped"]
    at.text_input(key="runs_metric_filter").set_value("trust in zone (trajectory) < 0.99, cut episodes > 0").run()
    rows = table_with(at, "flag")
    assert rows.height >= 1 and (rows["traj_own_t0"] < 0.99).all() and (rows["cut_episodes"] > 0).all()
    assert at.query_params["where"] == "trust in zone (trajectory) < 0.99, cut episodes > 0"
    at.text_input(key="runs_metric_filter").set_value("banana > 3").run()
    assert "Not understood: banana > 3" in texts(at, "caption")
    at = open_view(root, "runs", monkeypatch, query={"experiment": "exp3"})
    assert set(table_with(at, "flag")["experiment"]) == {"exp3"}


# ----------------------------------------------------------------------------- Trust and Teachers

def test_trust_says_a_run_is_trapped_before_it_loads(story_store, monkeypatch):
    monkeypatch.setattr(data, "LARGE_STEPS_BYTES", 1)            # every steps file counts as large here
    at = open_view(story_store["root"], "trust", monkeypatch, query={"run": story_store["trapped"]})
    assert "trapped" in texts(at, "warning")
    assert any(b.label.startswith("Load the trajectories") for b in at.button)
    assert "trajectory" not in player(at)["panels"][0] and player(at)["mode"] == "map"   # maps only, until asked
    next(b for b in at.button if b.label.startswith("Load the trajectories")).click().run()
    assert "trajectory" in player(at)["panels"][0]


def test_teachers_never_opens_on_a_silent_teacher_and_says_when_one_is(story_store, monkeypatch):
    at = open_view(story_store["root"], "teachers", monkeypatch)
    opened = data.run_row(data.key(story_store["root"]), at.selectbox(key="teachers_run").value)
    assert opened["sparsity"] > 0
    assert "H(s, a)" in texts(at, "markdown") and "H > 0" in texts(at, "markdown")
    at = open_view(story_store["root"], "teachers", monkeypatch, query={"run": story_store["silent"]})
    assert "silent" in texts(at, "info") and not charts(at) and "nan" not in texts(at, "caption")


# ----------------------------------------------------------------------------- Query, Overview, Report

def test_query_runs_examples_and_refuses_to_write(story_store, monkeypatch):
    at = open_view(story_store["root"], "query", monkeypatch)
    assert {"sparsity", "seeds", "mean_length"} <= set(table_with(at, "mean_length").columns)   # q1 of docs/queries.sql
    assert {"CSV", "Parquet"} <= {b.proto.label for b in at.get("download_button")}
    at.text_area(key="query_sql").set_value("copy (select 1) to 'x.csv'").run()
    assert "only SELECT statements" in texts(at, "error")
    at.text_area(key="query_sql").set_value("select * from read_csv('/etc/passwd')").run()
    assert "disabled by configuration" in texts(at, "error")
    at.text_area(key="query_sql").set_value("select experiment, count(*) as n from episodes group by 1 order by 1").run()
    assert table_with(at, "n")["experiment"].to_list()[0] == "exp1" and charts(at)       # and a quick chart
    assert at.query_params["sql"].startswith("select experiment")
    again = open_view(story_store["root"], "query", monkeypatch, query={"sql": "select 41 + 1 as answer"})
    assert table_with(again, "answer")["answer"].to_list() == [42]


def test_overview_is_the_front_page_and_counts_the_trapped(story_store, monkeypatch):
    at = open_view(story_store["root"], "overview", monkeypatch)
    metrics = {m.label: m.value for m in at.metric}
    assert metrics["trapped"] == "1" and int(metrics["runs"]) >= 14
    assert table_with(at, "trapped").filter(pl.col("experiment") == "exp3")["trapped"].sum() == 1


def test_report_has_contents_icons_and_figures_under_their_claims(story_store, monkeypatch):
    at = open_view(story_store["root"], "report", monkeypatch)
    md = texts(at, "markdown")
    assert "- [E2.drop — Exp 2\\: performance drops after the swap at episode 120](#e2drop)" in md   # contents
    assert "<a id" not in md and "✅" not in md and "❌" not in md and "◐" not in md
    assert ":material/check_circle: **yes**" in md and ":material/cancel: **no**" in md
    assert "](/report?figure=fig4b_exp2.png)" in md and "](/report?figure=fig4b_exp2.svg)" in md
    anchors = {h.proto.anchor for h in at.subheader}
    assert {"e2drop", "e2trust"} <= anchors
    assert len(at.get("image")) >= 2
    one = open_view(story_store["root"], "report", monkeypatch, query={"figure": "fig5a.png"})
    assert len(one.get("image")) == 1 and not one.subheader
    bad = open_view(story_store["root"], "report", monkeypatch, query={"figure": "../../../../etc/passwd"})
    assert "not a figure of the report" in texts(bad, "warning") and not bad.get("image")
