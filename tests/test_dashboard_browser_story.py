"""The dashboard's story (issue 13) in a real Chromium over the story store (a trapped run, a run with
cut episodes, a silent teacher, two readings, a report): what is drawn (legend entries, opacities,
tooltips, axis labels, pixels), what a click changes, and that the URL brings a view back.
Screenshots go to test-artifacts/dashboard/."""

from __future__ import annotations

import shutil

import pytest
from dashboard_support import CHROMIUM, free_port, start_server, stop_server
from test_dashboard_browser import PLAYER, browser, open_view, page, player_frame, settle, shot, zoom_on_episodes  # noqa: F401 (fixtures)

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is not installed")]

VIEWPORT = {"width": 1500, "height": 1700}
CHART = '[data-testid="stVegaLiteChart"]'
LEGEND_LABELS = f"() => [...document.querySelectorAll('{CHART} svg .role-legend-label text')].map(t => t.textContent)"
CENTER_LINES = f"""() => [...document.querySelectorAll('{CHART} svg g.curves_center_0_marks path')]
    .map(p => Number(p.getAttribute('stroke-opacity') || p.getAttribute('opacity') || 1))"""
# visible tick labels of each axis of the curves chart: [text, left, right, top, bottom]
AXIS_LABELS = f"""() => [...document.querySelectorAll('{CHART} svg g.concat_0_group .role-axis')].map(a =>
    [...a.querySelectorAll('.role-axis-label text')].filter(t => Number(t.getAttribute('opacity') ?? 1) > 0 &&
      t.textContent).map(t => {{ const r = t.getBoundingClientRect();
        return [t.textContent, r.left, r.right, r.top, r.bottom]; }}))"""


@pytest.fixture(scope="module")
def served(story_store, tmp_path_factory):
    root = tmp_path_factory.mktemp("browser-story") / "runs"
    shutil.copytree(story_store["root"], root, symlinks=True)
    port = free_port()
    proc = start_server(root, port, tmp_path_factory.mktemp("logs") / "streamlit.log")
    try:
        yield {"url": f"http://127.0.0.1:{port}", "root": root, **{k: v for k, v in story_store.items() if k != "root"}}
    finally:
        stop_server(proc)


def curves_ready(page) -> None:
    page.wait_for_selector(f"{CHART} svg g.curves_center_0_marks path", timeout=60_000)
    settle(page)


def overlapping(labels: list) -> list:
    """Pairs of tick labels on one axis whose boxes overlap (the "100102" of the issue)."""
    boxes = sorted(labels, key=lambda b: (b[1], b[3]))
    return [(a[0], b[0]) for a, b in zip(boxes, boxes[1:])
            if a[2] > b[1] + 0.5 and a[4] > b[3] + 0.5 and b[4] > a[3] + 0.5]


def test_every_view_has_a_stable_url(page, served):
    for path, title in (("", "TIRL workbench"), ("runs", "Runs"), ("compare", "Compare"), ("trust", "Trust"),
                        ("teachers", "Teachers"), ("query", "Query"), ("replay", "Replay"), ("report", "Report")):
        open_view(page, served, path, "h1")
        text = page.locator('[data-testid="stMain"]').inner_text()
        assert "Page not found" not in text and page.locator("h1").first.inner_text().startswith(title), path
    shot(page, "story_report_top")
    assert not page.errors


EXP3_PAPER = "exp3 · 0.6 · paper · train.step_cut_factor=100 · train.stop_after_cut_episodes=0 (n=2)"


def test_compare_legend_isolates_a_group_crosshair_zoom_and_readable_labels(page, served):
    open_view(page, served, "compare", CHART)
    curves_ready(page)
    legend = page.evaluate(LEGEND_LABELS)
    # the trapped and the cut runs had other train limits: the paper runs' group holds the other two
    assert EXP3_PAPER in legend and "episode cut at the step limit" in legend, legend
    assert not any("literal" in e for e in legend)                       # the paper reading by default
    strokes = page.evaluate(f"""() => [...document.querySelectorAll('{CHART} svg .role-legend-symbol path')]
        .map(p => p.getAttribute('stroke')).filter(s => s && s !== 'transparent')""")
    assert len(set(strokes)) >= 7, strokes                               # every group its own colour
    cut_marks = page.locator(f"{CHART} svg g.curves_cuts_0_marks path").count()
    assert cut_marks >= 3, "the cut episodes are marked"
    for axis in page.evaluate(AXIS_LABELS):
        assert not overlapping(axis), overlapping(axis)
    shot(page, "story_compare", full_page=False)

    # a click on a legend entry isolates its group
    page.locator(f"{CHART} svg .role-legend-label text", has_text=EXP3_PAPER).click()
    page.wait_for_timeout(600)
    opacities = page.evaluate(CENTER_LINES)
    assert sum(o > 0.9 for o in opacities) == 1 and sum(o < 0.2 for o in opacities) == len(opacities) - 1
    shot(page, "story_compare_isolated", full_page=False)
    page.keyboard.press("Escape")

    # the crosshair: a vertical rule and every group's value at the pointer
    box = page.evaluate(f"""() => {{ const r = document.querySelector('{CHART} svg g.curves_band_0_pathgroup')
        .getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; }}""")
    page.mouse.move(box[0] + box[2] * 0.1, box[1] + box[3] * 0.5)
    page.wait_for_timeout(700)
    tip = page.locator("#vg-tooltip-element")
    from tirl_report.registry import NO_CI
    groups = tip.inner_text().count("(n=") + tip.inner_text().count(f"({NO_CI})")   # a one-run group says so
    assert tip.is_visible() and groups >= 5, tip.inner_text()

    # brush zoom: a drag on the strip narrows the episode axis to 100-160, the y axis follows
    y_before = page.evaluate(AXIS_LABELS)[-1]
    zoom_on_episodes(page, 100, 160)
    page.wait_for_timeout(1200)
    axes = page.evaluate(AXIS_LABELS)
    x_ticks = [float(t[0].replace(",", "")) for t in axes[-2]]
    assert x_ticks and 95 <= min(x_ticks) and max(x_ticks) <= 165, x_ticks
    assert len(axes[-1]) >= 2 and [t[0] for t in axes[-1]] != [t[0] for t in y_before], axes[-1]   # labelled, anew
    for axis in axes:
        assert not overlapping(axis), overlapping(axis)
    shot(page, "story_compare_zoomed", full_page=False)
    assert not page.errors


def test_compare_settings_and_selection_survive_a_reload(page, served):
    open_view(page, served, "compare", CHART)
    curves_ready(page)
    page.locator('[data-testid="stRadio"] label', has_text="median").click()
    settle(page)
    page.wait_for_function("() => location.search.includes('center=median')", timeout=30_000)
    page.reload()
    curves_ready(page)
    assert page.locator('[data-testid="stRadio"] label:has(input:checked)', has_text="median").count() == 1
    assert "median, 95% bootstrap band" in page.locator(f"{CHART} svg").first.inner_html()

    open_view(page, served, "compare?x=steps", CHART)
    curves_ready(page)
    # the x title follows the chart's x parameter: a text under the axis (an axis title cannot follow one)
    titles = page.evaluate(f"() => [...document.querySelectorAll('{CHART} svg text')].map(t => t.textContent)")
    assert any(t.startswith("environment steps") for t in titles), titles

    # the selection: made in Runs, carried by the URL, back after a reload, used by Compare
    open_view(page, served, "runs?experiment=exp3", '[data-testid="stDataFrame"]')
    n = int(page.get_by_role("button", name="Select these").inner_text().split()[-1])
    page.get_by_role("button", name="Select these").click()
    settle(page)
    page.wait_for_function("() => location.search.includes('sel=')", timeout=30_000)
    page.reload()
    page.wait_for_selector('[data-testid="stDataFrame"]', timeout=60_000)
    settle(page)
    assert f"{n} selected" in page.locator('[data-testid="stMain"]').inner_text()
    page.locator('[data-testid="stSidebarNav"] a', has_text="Compare").click()
    curves_ready(page)
    text = page.locator('[data-testid="stMain"]').inner_text()   # exp3 has a failed run: selected, not compared
    assert f"selected runs ({n - 1})" in text and "1 selected run(s) are not complete" in text
    assert "sel=" in page.url
    shot(page, "story_compare_selected", full_page=False)
    assert not page.errors


def test_runs_metric_filter_flags_the_trapped_run(page, served):
    open_view(page, served, "runs?where=trapped", '[data-testid="stDataFrame"]')
    text = page.locator('[data-testid="stMain"]').inner_text()
    assert "1 of" in text and page.locator('input[aria-label="metric filter"]').input_value() == "trapped"
    shot(page, "story_runs_trapped", full_page=False)


def test_trust_says_a_trapped_run_is_trapped_before_the_player(page, served):
    open_view(page, served, f"trust?run={served['trapped']}", PLAYER)
    warning = page.locator('[data-testid="stAlert"]', has_text="trapped").first
    assert warning.is_visible()
    assert warning.bounding_box()["y"] < page.locator(PLAYER).bounding_box()["y"]
    frame = player_frame(page)
    assert frame.evaluate("window.tirlPlayer.framesDrawn") > 0
    shot(page, "story_trust_trapped", full_page=False)


def test_teachers_state_is_picked_by_clicking_the_map(page, served, small_store):
    exp4 = next(r for r in small_store.by_preset["exp4"] if "-s0-" in r)
    open_view(page, served, f"teachers?run={exp4}", f"{CHART} svg g.view_1_marks")
    n = int(small_store.memory[exp4].meta.env.maze.size)
    box = page.evaluate(f"""() => {{ const g = [...document.querySelectorAll('{CHART}')]
        .map(c => c.querySelector('g.view_1_marks')).filter(Boolean)[0].getBoundingClientRect();
        return [g.x, g.y, g.width, g.height]; }}""")
    cell = box[2] / n
    page.mouse.click(box[0] + 7.5 * cell, box[1] + 2.5 * cell)
    settle(page)
    page.wait_for_function("() => location.search.includes('row=2') && location.search.includes('col=7')",
                           timeout=30_000)
    values = [page.locator('[data-testid="stNumberInput"] input').nth(i).input_value() for i in range(2)]
    assert values == ["2", "7"]
    text = page.locator('[data-testid="stMain"]').inner_text()
    assert "at state (2, 7)" in text and "one y scale" in text
    assert "H > 0: the teacher's feedback favours action a in s; H < 0: it disapproves" in text   # H in one line
    assert "per step spent there" in text                                   # rates per step by default
    arrows = page.locator(f"{CHART} svg g.layer_2_marks path").count()
    assert arrows > n, "the greedy-policy maps draw arrows"
    shot(page, "story_teachers_clicked")
    open_view(page, served, f"teachers?run={served['silent']}", '[data-testid="stAlert"]')
    assert "silent" in page.locator('[data-testid="stAlert"]').first.inner_text()


def test_query_examples_run_in_one_click_and_writes_are_refused(page, served):
    open_view(page, served, "query", '[data-testid="stDataFrame"]')
    page.locator('[data-testid="stButtonGroup"] button', has_text="trapped runs").click()   # the dashboard's own
    settle(page)
    assert "outcome = 'trapped'" in page.locator("textarea").input_value()
    assert page.locator('[data-testid="stDataFrame"]').count() >= 1
    area = page.locator("textarea")
    area.fill("select experiment, count(*) as runs from runs group by all order by experiment")
    area.press("Control+Enter")
    settle(page)
    with page.expect_download() as download:                       # the whole result as CSV
        page.get_by_role("button", name="CSV", exact=True).click()
    csv = open(download.value.path()).read().splitlines()
    assert csv[0] == "experiment,runs" and any(line.startswith("exp3,") for line in csv[1:]), csv
    marks = page.evaluate(f"() => document.querySelectorAll('{CHART} svg .role-mark path, {CHART} svg .role-mark rect').length")
    canvas = page.locator(f"{CHART} canvas").count()
    assert marks > 0 or canvas > 0, "the quick chart is drawn"
    area = page.locator("textarea")
    area.fill("copy (select 1) to 'x.csv'")
    area.press("Control+Enter")
    settle(page)
    assert "only SELECT statements" in page.locator('[data-testid="stAlert"]').first.inner_text()
    shot(page, "story_query_refused", full_page=False)


def test_report_contents_icons_and_figure_links(page, served):
    open_view(page, served, "report", '[data-testid="stExpander"]')
    main = page.locator('[data-testid="stMain"]')
    text = main.inner_text()
    assert "<a id" not in text and "✅" not in text and "❌" not in text and "◐" not in text
    assert main.locator('[data-testid="stIconMaterial"]').count() >= 4     # the verdict marks, in the app's font
    main.locator("img").nth(1).wait_for(state="attached", timeout=30_000)   # two figures (drawn after the text)
    main.get_by_role("link", name="E2.trust — Exp 2: trust is low in the zone at the end").first.click()
    page.wait_for_timeout(800)
    heading = main.locator("h3", has_text="E2.trust").first
    top = heading.bounding_box()["y"]
    assert 0 <= top < 1700, top                                            # scrolled to the claim
    shot(page, "story_report_claim", full_page=False)
    with page.expect_navigation():
        page.goto(page.url.split("/report")[0] + "/report?figure=fig5a.png")
    page.wait_for_selector('[data-testid="stMain"] img', timeout=60_000)
    assert page.evaluate("() => document.querySelector('[data-testid=\"stMain\"] img').naturalWidth") > 100
    assert "Page not found" not in page.locator('[data-testid="stMain"]').inner_text()
    shot(page, "story_report_figure", full_page=False)


def test_trust_labels_exp1s_expert_by_what_it_does(page, served, small_store):
    """Exp 1's teacher has an 'erroneous' schedule with an empty zone: the page must not call it
    erroneous (nor draw its label in the warning red)."""
    exp1 = next(r for r in small_store.by_preset["exp1"] if "-s0-" in r)
    open_view(page, served, f"trust?run={exp1}", PLAYER)
    text = page.locator('[data-testid="stMain"]').inner_text() + player_frame(page).inner_text("body")
    assert "correct everywhere" in text
    assert "erroneous in its zone" not in text and "teacher erroneous" not in text
