"""Compare in a real Chromium over a store that mixes what must not be pooled: one experiment run on a
60x60 and a 12x12 maze, and an Exp 2 condition with a single run.

Compare's groups hold runs whose configs are equal except for the seed: the 12x12 and the 60x60
runs are two groups (``maze.size`` named on the page), the single Exp 2 run has no CI, and Exp 2's
episodes to convergence read "fixed 240 episodes" (a fixed-length run never converges early).
"""

from __future__ import annotations

import pytest
from dashboard_support import ARTIFACTS, CHROMIUM, free_port, module_page, start_server, stop_server, wait_for_script

import tirl_logging
from conftest import small_config
from tirl_core.engine.runner import run
from tirl_core.spec.config import load_config
from tirl_report import registry

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is not installed")]

VIEWPORT = {"width": 1400, "height": 2200}


@pytest.fixture(scope="module")
def mixed_store(tmp_path_factory):
    """exp3 at sparsity 0.6 on the paper's 60x60 maze (seeds 0, 1) and on a 12x12 one (seeds 0, 1),
    exp2 at sparsity 0.6 with one seed, behind a real server."""
    root = tmp_path_factory.mktemp("mixed") / "runs"
    configs = [load_config("exp3", sparsity=0.6, seed=s) for s in (0, 1)]
    configs += [small_config("exp3", s, 0.6) for s in (0, 1)]
    configs += [load_config("exp2", sparsity=0.6, seed=0)]
    for cfg in configs:
        run(cfg, tirl_logging.make_run_sink(root, rerun=False, progress=False))
    port = free_port()
    proc = start_server(root, port, tmp_path_factory.mktemp("logs") / "streamlit.log")
    try:
        yield {"url": f"http://127.0.0.1:{port}", "root": root}
    finally:
        stop_server(proc)


@pytest.fixture(scope="module")
def page():
    yield from module_page(VIEWPORT)


def svg_texts(page, selector: str = "svg text") -> str:
    """The text of the charts' SVG elements (SVG text has no inner text: its text content)."""
    return " ".join(page.locator(f'[data-testid="stVegaLiteChart"] {selector}').evaluate_all(
        "els => els.map(e => e.textContent)"))


def page_text(page) -> str:
    """Everything the page shows as text: the script's elements and the charts' legends and titles."""
    return page.inner_text("body") + " " + svg_texts(page)


def grid_text(page) -> str:
    """The cells of the page's dataframes (Glide draws them on a canvas and lists them for screen readers,
    a frame or more after the script run ends: waited for)."""
    page.wait_for_selector('[data-testid="stDataFrame"] [role="gridcell"]', state="attached", timeout=60_000)
    return " ".join(page.locator('[data-testid="stDataFrame"] [role="gridcell"]').all_inner_texts())


def test_a_12x12_and_a_60x60_sweep_of_one_experiment_are_two_groups(mixed_store, page):
    page.goto(f"{mixed_store['url']}/compare?exp=exp3")
    page.wait_for_selector('[data-testid="stVegaLiteChart"] svg', timeout=120_000)
    wait_for_script(page)
    text = page_text(page)
    assert "maze.size" in text
    legend = svg_texts(page, "svg .role-legend text")
    assert "12" in legend and "60" in legend and legend.count("(n=2)") == 2, legend
    page.screenshot(path=str(ARTIFACTS / "compare_mixed_sizes.png"), full_page=True)


def test_a_group_of_one_run_has_no_ci_and_exp2_is_a_fixed_length_run(mixed_store, page):
    page.goto(f"{mixed_store['url']}/compare?exp=exp2")
    page.wait_for_selector('[data-testid="stVegaLiteChart"] svg', timeout=120_000)
    wait_for_script(page)
    legend = svg_texts(page, "svg .role-legend text")
    assert registry.NO_CI in legend, legend
    cells = grid_text(page)
    assert "fixed 240 episodes" in cells, cells
    assert registry.NO_CI in cells, cells          # the total steps of one run: a number, no interval
    page.screenshot(path=str(ARTIFACTS / "compare_one_run.png"), full_page=True)


def chart_state(page) -> dict:
    """What the Compare chart draws now: its y and x axis labels and the path of its first group's line."""
    svg = '[data-testid="stVegaLiteChart"] svg'
    return {"y": svg_texts(page, "svg .role-axis[aria-label^='Y-axis'] .role-axis-label text"),
            "x": svg_texts(page, "svg .role-axis[aria-label^='X-axis'] .role-axis-label text"),
            "line": page.locator(f"{svg} .role-mark path").first.get_attribute("d")}


def test_display_controls_answer_in_the_browser_without_a_rerun(mixed_store, page):
    page.goto(f"{mixed_store['url']}/compare?exp=exp3")
    page.wait_for_selector('[data-testid="stVegaLiteChart"] svg', timeout=120_000)
    wait_for_script(page)
    # A script rerun shows Streamlit's status widget; record every time it appears from here on.
    page.evaluate("""() => { window.__reruns = 0;
        new MutationObserver(() => { if (document.querySelector('[data-testid="stStatusWidget"]')) window.__reruns++; })
          .observe(document.body, {childList: true, subtree: true}); }""")
    bindings = page.locator('[data-testid="stVegaLiteChart"] .vega-bindings')
    before = chart_state(page)
    # the axes keep their ARIA labels (chart_state finds them by it); no drawn point carries one
    # (rebuilt for every point at every control: a quarter of a control's time over 480 runs)
    assert before["y"] and before["x"]
    assert page.locator('[data-testid="stVegaLiteChart"] svg .role-mark [aria-label]').count() == 0
    bindings.locator("input[type=checkbox]").first.uncheck()                       # log y off
    page.wait_for_timeout(400)
    linear = chart_state(page)
    assert linear["y"] != before["y"] and linear["line"] != before["line"]
    bindings.locator("select").select_option("ema0.9")                           # smoothing
    page.wait_for_timeout(400)
    smoothed = chart_state(page)
    assert smoothed["line"] != linear["line"] and smoothed["y"]
    bindings.locator("input[type=radio][value=steps]").check()                   # x: environment steps
    page.wait_for_timeout(400)
    steps = chart_state(page)
    assert steps["x"] != smoothed["x"] and "environment steps" in svg_texts(page)
    page.wait_for_timeout(500)
    assert page.evaluate("window.__reruns") == 0, "a display control reran the script"
    assert page.locator('[data-testid="stStatusWidget"]').count() == 0
    page.screenshot(path=str(ARTIFACTS / "compare_display_controls.png"), full_page=True)


def test_per_seed_lines_are_drawn_only_when_asked(mixed_store, page):
    """Over few runs every run's own line comes with the chart, hidden until its input asks for it."""
    page.goto(f"{mixed_store['url']}/compare?exp=exp3")
    page.wait_for_selector('[data-testid="stVegaLiteChart"] svg', timeout=120_000)
    wait_for_script(page)
    # the runs layer's marks (Altair may suffix the layer's name with its view index: curves_runs_0_marks)
    lines = page.locator('[data-testid="stVegaLiteChart"] svg g[class*="curves_runs"][class*="_marks"] path')
    assert lines.count() == 0
    seeds = page.locator('[data-testid="stVegaLiteChart"] .vega-bindings .vega-bind', has_text="per-seed lines")
    seeds.locator("input").check()
    page.wait_for_timeout(400)
    assert lines.count() == 4, lines.count()            # exp3's four runs, one thin line each
    seeds.locator("input").uncheck()
    page.wait_for_timeout(400)
    assert lines.count() == 0
    assert page.locator('[data-testid="stStatusWidget"]').count() == 0   # answered in the browser
