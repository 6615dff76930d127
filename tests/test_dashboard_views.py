"""Every dashboard view under streamlit.testing (AppTest) over the small real store (conftest).

Each test checks that the view runs without exception, shows the widgets and charts it promises,
and that changing a filter / slider / choice changes what is shown. Damaged stores (corrupt
Parquet, missing recording, empty or missing root) must give a message, never a traceback.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest
from dashboard_support import corrupt_parquet, damage_pages, drop_recording, spec_views, write_report
from streamlit.testing.v1 import AppTest

from dashboard import data

APP = Path(__file__).resolve().parent.parent / "dashboard" / "app.py"
VIEWS = ("overview", "runs", "compare", "trust", "teachers", "query", "replay", "report")


def open_view(root: Path, view: str, monkeypatch, *, session: dict | None = None, query: dict | None = None,
              timeout: float = 90) -> AppTest:
    """The app on ``root`` opened at ``view`` (AppTest), after its first script run without an exception."""
    monkeypatch.setenv(data.RUNS_ENV, str(root))
    at = AppTest.from_file(str(APP), default_timeout=timeout)
    for key, value in (session or {}).items():
        at.session_state[key] = value
    for key, value in (query or {}).items():
        at.query_params[key] = value
    if view != "overview":
        at.switch_page(f"views/{view}.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    return at


def texts(at: AppTest, kind: str) -> str:
    return " | ".join(str(e.value) for e in getattr(at, kind))


def charts(at: AppTest) -> list[dict]:
    return [json.loads(c.proto.spec) for c in at.get("vega_lite_chart")]


def iframe_html(at: AppTest) -> list[str]:
    return [f.proto.srcdoc for f in at.get("iframe") if f.proto.srcdoc]


def player(at: AppTest) -> dict:
    """The payload of the trust player embedded in the page."""
    html = iframe_html(at)
    assert html, "no trust player in the page"
    start = html[0].index('<script id="payload" type="application/json">') + len('<script id="payload" type="application/json">')
    return json.loads(html[0][start:html[0].index("</script>", start)].replace("<\\/", "</"))


def table_with(at: AppTest, column: str):
    """The first st.dataframe of the page that has ``column`` (plain dataframes carry no key here)."""
    for frame in at.dataframe:
        if column in frame.value.columns:
            return frame.value
    raise AssertionError(f"no table with a {column!r} column")


def by_preset(small_store, preset: str, seed: int = 0) -> str:
    return next(r for r in small_store.by_preset[preset] if f"-s{seed}-" in r)


@pytest.fixture(scope="module")
def damaged_store(small_store, tmp_path_factory) -> dict:
    """A copy of the small store with a truncated episodes.parquet (the run is listed corrupt), data
    pages damaged behind a whole footer in three tables (found only when read) and a run without
    recording."""
    root = tmp_path_factory.mktemp("damaged") / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    corrupt = by_preset(small_store, "exp3", 1)
    corrupt_parquet(root, corrupt, "episodes")
    unreadable = by_preset(small_store, "exp1", 1)
    damage_pages(root, unreadable, "episodes")
    unrecorded = by_preset(small_store, "exp4", 0)
    drop_recording(root, unrecorded)
    no_steps = by_preset(small_store, "exp2", 1)
    damage_pages(root, no_steps, "steps")
    no_maps = by_preset(small_store, "exp4", 1)
    damage_pages(root, no_maps, "maps")
    return {"root": root, "corrupt": corrupt, "unreadable": unreadable, "unrecorded": unrecorded,
            "no_steps": no_steps, "no_maps": no_maps}


# ----------------------------------------------------------------------------- Runs

def test_runs_view_counts_filters_and_selection(store_root, small_store, monkeypatch):
    at = open_view(store_root, "runs", monkeypatch)
    metrics = {m.label: m.value for m in at.metric}
    assert metrics["complete"] == str(len(small_store.complete))
    assert metrics["failed"] == "1" and metrics["running"] == "1"
    total = int(metrics["runs"])
    assert f"{total} of {total} runs" in texts(at, "subheader")
    for col in ("experiment", "sparsity", "seed", "variant", "teacher_setup", "status"):
        assert at.multiselect(key=f"runs_filter_{col}") is not None
    # the failed run's error and the running run are explained
    problems = dict(zip(*(table_with(at, "reason")[c].tolist() for c in ("run_id", "reason"))))
    assert "stopped on purpose" in problems[small_store.failed_id]
    assert problems[small_store.running_id] == "still running"

    at.multiselect(key="runs_filter_experiment").select("exp2").run()
    exp2 = small_store.by_preset["exp2"]
    assert f"{len(exp2)} of {total} runs" in texts(at, "subheader")
    at.button(key="select_filtered").click().run()
    assert sorted(at.session_state[data.SELECTION_KEY]) == sorted(exp2)
    assert sorted(at.multiselect(key="runs_selection_widget").value) == sorted(exp2)
    # status filter narrows to the failed run
    at.multiselect(key="runs_filter_experiment").set_value([]).run()
    at.multiselect(key="runs_filter_status").select("failed").run()
    assert f"1 of {total} runs" in texts(at, "subheader")
    at.button(key="clear_selection").click().run()
    assert at.session_state[data.SELECTION_KEY] == []


def settled_copy(root: Path, tmp_path: Path) -> Path:
    """A store of its own (the kept metrics are per store root) without the session store's run still
    being written: a store with one changes its signature every ``data.LIVE_REFRESH_S``, and these
    tests count what one signature computes."""
    copy = tmp_path / "runs"
    shutil.copytree(root, copy, symlinks=True, ignore=shutil.ignore_patterns(".tmp-*"))
    return copy


def test_runs_view_draws_its_table_at_once_while_many_runs_metrics_are_computed(small_store, tmp_path, monkeypatch):
    """Over many runs to compute, the first script run draws the table (the listing's columns) and
    says how many runs' metrics are to come, while a thread computes them a batch at a time; the
    reruns after it show the values ``run_table`` gives."""
    import threading
    import tirl_logging
    from tirl_report import metrics as report_metrics, registry
    root = settled_copy(small_store.root, tmp_path)
    monkeypatch.setattr(data, "METRICS_IN_BACKGROUND_FROM", 3)
    monkeypatch.setattr(data, "METRICS_BATCH", 4)
    go, batches, real = threading.Event(), [], registry.kept_run_table

    def held(*args, **kwargs):            # the thread's batches wait until the first page is drawn
        assert go.wait(60)
        batches.append(args[1].height)
        return real(*args, **kwargs)

    monkeypatch.setattr(registry, "kept_run_table", held)
    at = open_view(root, "runs", monkeypatch)
    n = len(small_store.complete)
    assert f"Computing the per-run metrics of {n} runs: {n} to go" in texts(at, "info")
    assert "final10" not in table_with(at, "id").columns and table_with(at, "id").shape[0] == int(
        {m.label: m.value for m in at.metric}["runs"])
    go.set()
    for _ in range(120):
        at.run()
        if not at.info:
            break
        time.sleep(0.5)
    assert not at.info and not at.error and not at.exception
    # the thread's batches, each 4 more runs than those kept; then the page's own call, every row kept
    assert batches == [*range(4, n, 4), n, n]
    store = tirl_logging.open_store(root)
    want = registry.run_table(store, report_metrics.load_runs(store), greedy=False)
    main = table_with(at, "final10")
    shown = dict(zip(main["id"], main["final10"]))
    from dashboard import url
    for run_id, value in want.select("run_id", "final10").iter_rows():
        assert shown[url.short_id(run_id)] == pytest.approx(value), run_id


def test_runs_view_says_in_one_line_why_the_background_metrics_stopped_and_does_not_retry_each_rerun(
        small_store, tmp_path, monkeypatch):
    import tirl_logging
    from tirl_report import registry
    root = settled_copy(small_store.root, tmp_path)
    monkeypatch.setattr(data, "METRICS_IN_BACKGROUND_FROM", 3)
    calls = []

    def broken(*args, **kwargs):
        calls.append(1)
        raise tirl_logging.StoreError("a table\nthat broke")

    monkeypatch.setattr(registry, "kept_run_table", broken)
    at = open_view(root, "runs", monkeypatch)
    for _ in range(60):
        at.run()
        if at.error:
            break
        time.sleep(0.5)
    assert "The per-run metrics stopped: StoreError\\: a table that broke" in texts(at, "error")   # (markdown-escaped)
    at.run()
    assert calls == [1] and not at.exception


def test_runs_views_every_column_table_shows_each_column_once(store_root, monkeypatch):
    """The expander's table: every registry metric and config column; a config field that repeats its
    key column (``reading.td_gate`` / ``reading_td_gate``, ``maze.size`` / ``maze_size``) once, two
    fields that only hold equal values (``agent.ifr``, ``agent.trust_threshold``: 0.6) both."""
    at = open_view(store_root, "runs", monkeypatch)
    every = next(f.value for f in at.dataframe if "run_id" in f.value.columns and "final10" in f.value.columns)
    assert {"maze_size", "reading_td_gate", "agent.ifr", "agent.trust_threshold", "agent.tau"} <= set(every.columns)
    assert not {"maze.size", "reading.td_gate"} & set(every.columns)


def test_selection_persists_into_the_other_views(store_root, small_store, monkeypatch):
    chosen = small_store.by_preset["exp4"]
    at = open_view(store_root, "compare", monkeypatch, session={data.SELECTION_KEY: chosen})
    scope = at.radio(key="compare_scope")
    assert scope.value == "selected runs" and f"({len(chosen)})" in scope.format_func(scope.value)
    assert table_with(at, "total_steps_text")["runs"].sum() == len(chosen)
    at.switch_page("views/trust.py").run()
    assert not at.exception
    assert at.selectbox(key="trust_run").value in chosen


# ----------------------------------------------------------------------------- Compare

def test_compare_view_curves_bands_summary_and_controls(store_root, small_store, monkeypatch):
    at = open_view(store_root, "compare", monkeypatch)
    specs = charts(at)
    assert specs, "no chart"
    curve = json.dumps(specs[0])
    display = {p["name"]: p for p in specs[0]["params"] if "bind" in p and "select" not in p}
    assert display["logy"]["value"] is True and '"type": "rule"' in curve    # log y, Exp 2 swap marked
    assert "teacher swap at episode 120 (exp2)" in texts(at, "caption")
    summary = table_with(at, "total_steps_text")
    assert {"total_steps_text", "episodes_to_converge_text", "final_success_text"} <= set(summary.columns)
    assert summary["runs"].sum() == len(small_store.complete)
    assert {"Figure PNG", "Figure SVG", "Table CSV"} <= {b.proto.label for b in at.get("download_button")}

    assert {"logy", "smooth", "xaxis", "seeds", "band", "cuts"} <= set(display)   # answered in the browser
    runs = spec_views(specs[0])["curves_runs"]   # every run's thin line, drawn when seeds is on
    assert runs["encoding"]["detail"]["field"] == "run_id" and any("seeds" in t.get("filter", "") for t in runs["transform"])
    at.multiselect(key="compare_group").set_value(["teacher_setup"]).run()
    assert not at.exception
    grouped = table_with(at, "total_steps_text")
    # seeds of several sparsities would count twice under the teacher set-up alone: the sparsity joins it
    assert "teacher_setup · sparsity" in grouped.columns and "expert · 0.6" in set(grouped["teacher_setup · sparsity"])
    at.radio(key="compare_estimator").set_value("iqm").run()
    assert "IQM" in json.dumps(charts(at)[0])
    at.slider(key="compare_range").set_value((10, 60)).run()
    assert not at.exception
    at.multiselect(key="compare_experiments").set_value(["exp1"]).run()
    assert "teacher swap" not in json.dumps(charts(at)[0])   # no swap in Exp 1


def test_compare_leaves_out_a_corrupt_run_and_says_so(damaged_store, monkeypatch):
    at = open_view(damaged_store["root"], "compare", monkeypatch)
    errors = texts(at, "error") + texts(at, "markdown")
    assert "unreadable episode tables" in errors
    assert table_with(at, "reason")["run_id"].tolist() == [damaged_store["unreadable"]]
    assert "1 run(s) of the store are corrupt" in texts(at, "caption")   # listed in Runs, not compared
    assert damaged_store["corrupt"] not in errors
    assert charts(at), "the other runs are still compared"


# ----------------------------------------------------------------------------- Trust

def test_trust_view_opens_on_exp2_swap_with_the_papers_view_and_one_episode_control(store_root, small_store,
                                                                                     monkeypatch):
    at = open_view(store_root, "trust", monkeypatch)
    run_id = at.selectbox(key="trust_run").value
    assert run_id.startswith("exp2-sp0.6-s0")
    assert not at.slider and not charts(at)          # one episode control: the player's; no second slider
    assert "swap at episode 120" in texts(at, "caption")
    p = player(at)
    assert p["start_episode"] == 120 and p["mode"] == "both" and len(p["panels"]) == 1
    panel = p["panels"][0]
    assert panel["swaps"] == [120] and panel["zones"] and panel["outline"] and len(panel["episodes"]) == 240
    assert "trajectory" in panel and "first_visit" in panel and panel["tthr"] == 0.6
    inside = panel["series"]["trust map in zone (visited cells)"]["values"]
    assert inside[0] is None or inside[0] <= 1.0
    assert [ph[1:] for ph in panel["phases"]] == [   # from the stored correctness: 16 zone cells of 144
        ["correct everywhere", False], ["zone: wrong in 11 % of states (100 % inside its zone, 0 % outside)", True]]
    # the episode and the view come from the URL (a shared link opens the same picture)
    at = open_view(store_root, "trust", monkeypatch, query={"run": run_id, "episode": "200", "view": "map"})
    assert player(at)["start_episode"] == 200 and player(at)["mode"] == "map"
    assert at.query_params["episode"] == "200" and at.query_params["view"] == "map"


def test_trust_labels_follow_what_the_teacher_does(store_root, small_store, monkeypatch):
    exp1 = by_preset(small_store, "exp1")        # its schedule says "erroneous", its zone is empty
    at = open_view(store_root, "trust", monkeypatch, query={"run": exp1})
    phases = player(at)["panels"][0]["phases"]
    assert phases and all(not wrong for _, _, wrong in phases)
    assert all("erroneous in its zone" not in label and "correct everywhere" in label for _, label, _ in phases)


def test_trust_side_by_side_two_teachers_and_two_runs(store_root, small_store, monkeypatch):
    exp4 = by_preset(small_store, "exp4")
    at = open_view(store_root, "trust", monkeypatch, query={"run": exp4})
    assert at.selectbox(key="trust_run").value == exp4
    assert at.radio(key=f"trust_layout_{exp4}").value == "two teachers"
    panels = player(at)["panels"]
    assert len(panels) == 2 and "teacher A" in panels[0]["title"] and "teacher B" in panels[1]["title"]
    assert [z["own"] for z in panels[0]["zones"]] == [True, False]   # each panel outlines its own zone solid
    at.radio(key=f"trust_layout_{exp4}").set_value("two runs").run()
    assert not at.exception
    partner = at.selectbox(key=f"trust_partner_{exp4}").value
    panels = player(at)["panels"]
    assert len(panels) == 2 and partner != exp4
    assert at.query_params["layout"] == "two runs" and at.query_params["partner"] == partner


def test_trust_and_teachers_survive_corrupt_steps_and_maps(damaged_store, monkeypatch):
    at = open_view(damaged_store["root"], "trust", monkeypatch, query={"run": damaged_store["no_steps"]})
    assert at.selectbox(key="trust_run").value == damaged_store["no_steps"]
    panel = player(at)["panels"][0]
    assert "no trajectories" in panel["note"] and "trajectory" not in panel   # the maps still animate, it says why
    assert player(at)["mode"] == "map"
    for view in ("trust", "teachers"):
        at = open_view(damaged_store["root"], view, monkeypatch, query={"run": damaged_store["no_maps"]})
        assert "cannot read maps" in texts(at, "error")
    at.selectbox(key="teachers_run").set_value(damaged_store["unrecorded"]).run()   # another run still works
    assert not at.exception and len(charts(at)) >= 5


def test_trust_query_param_cannot_name_a_path(store_root, monkeypatch):
    at = open_view(store_root, "trust", monkeypatch, query={"run": "../../../../etc/passwd"})
    assert at.selectbox(key="trust_run").value.startswith("exp2-")
    assert not at.error


# ----------------------------------------------------------------------------- Teachers

def test_teachers_view_h_policy_and_signals(store_root, small_store, monkeypatch):
    exp4 = by_preset(small_store, "exp4")
    at = open_view(store_root, "teachers", monkeypatch, query={"run": exp4})
    assert at.selectbox(key="teachers_run").value == exp4
    assert len(charts(at)) >= 5   # H/pi bars, two policy maps, signals, signals in/out of zone
    state_spec = json.dumps(charts(at)[0])
    assert "H of teacher A and the actor" in state_spec
    table = table_with(at, "H(s, a)")
    assert list(table["action"].str.slice(2)) == ["up", "right", "down", "left"]
    policies = table_with(at, "optimal inside the zone")
    assert "optimal inside the zone" in policies.columns
    totals = table_with(at, "inside the zone")
    assert {"inside the zone", "outside the zone"} <= set(totals.columns)

    row = at.number_input(key=f"teachers_row_{exp4}_0")
    col = at.number_input(key=f"teachers_col_{exp4}_0")
    before = json.dumps(charts(at)[0])
    start = small_store.memory[exp4].meta.env.maze.start
    row.set_value(int(start[0])).run()
    at.number_input(key=f"teachers_col_{exp4}_0").set_value(int(start[1])).run()
    assert not at.exception
    assert json.dumps(charts(at)[0]) != before and f"state ({start[0]}, {start[1]})" in json.dumps(charts(at)[0])
    at.selectbox(key=f"teachers_teacher_{exp4}").set_value(1).run()
    assert "H of teacher B" in json.dumps(charts(at)[0])
    assert any("per step spent there" in json.dumps(s) for s in charts(at))   # rates per step by default
    at.toggle(key="teachers_rate").set_value(False).run()
    assert not at.exception and not any("per step spent there" in json.dumps(s) for s in charts(at))
    assert col is not None


# ----------------------------------------------------------------------------- Replay

def test_replay_view_command_and_missing_recording(damaged_store, small_store, monkeypatch):
    recorded = by_preset(small_store, "exp2")
    at = open_view(damaged_store["root"], "replay", monkeypatch, query={"run": recorded})
    assert at.selectbox(key="replay_run").value == recorded
    code = " ".join(c.value for c in at.code)
    assert code.startswith("rerun ") or "rerun /" in code or "rerun '" in code
    assert "recording.rrd" in code
    assert at.button(key="replay_start").label.startswith("Show in the embedded viewer")

    at = open_view(damaged_store["root"], "replay", monkeypatch, query={"run": damaged_store["unrecorded"]})
    assert "has no recording" in texts(at, "warning")


# ----------------------------------------------------------------------------- Report

def test_report_view_missing_then_present(small_store, tmp_path, monkeypatch):
    root = tmp_path / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    at = open_view(root, "report", monkeypatch)
    assert "tirl reproduce --quick" in texts(at, "info")
    write_report(root)
    at = open_view(root, "report", monkeypatch)
    assert "Reproduction report" in texts(at, "header")
    assert len(at.get("image")) == 1   # the real figure; the missing one and the escape are captions
    captions = texts(at, "caption")
    assert "figures/missing.png" in captions and "etc/passwd" in captions and "outside the report folder" in captions


# ----------------------------------------------------------------------------- empty / missing store

@pytest.mark.parametrize("view", VIEWS)
def test_every_view_on_an_empty_store(view, tmp_path, monkeypatch):
    (tmp_path / "runs").mkdir()
    at = open_view(tmp_path / "runs", view, monkeypatch)
    said = texts(at, "info") + texts(at, "warning") + texts(at, "error")
    assert said, f"{view}: nothing tells the user the store is empty"
    assert "Traceback" not in said


def test_missing_store_root_says_so(tmp_path, monkeypatch):
    at = open_view(tmp_path / "nowhere", "runs", monkeypatch)
    assert "does not exist" in texts(at, "warning") + texts(at, "error")
    at.switch_page("views/trust.py").run()
    assert not at.exception
