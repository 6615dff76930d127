"""A Gymnasium run in a real Chromium over the real Streamlit server: FrozenLake 8x8 (recorded with the
default sinks, Parquet and Rerun) opened in Runs, Trust, Teachers, Compare, Query and Replay. Nothing
crashes; Trust animates the run with FrozenLake's holes drawn in their colour (the run's layout),
Replay offers its recording."""

from __future__ import annotations

import pytest
from dashboard_support import (ARTIFACTS, CHROMIUM, free_port, module_page, start_server, stop_server,
                               wait_for_script)

import tirl_logging
from tirl_core.engine.runner import run
from tirl_core.env.gym_tasks import for_env
from tirl_core.spec.config import load_config
from tirl_core.spec.records import rgb
from tirl_core.spec.state_layout import CELL_KINDS

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is not installed")]

VIEWPORT = {"width": 1400, "height": 1800}
PLAYER = 'iframe[title="trust map animation over episodes"]'
MAP = 'canvas.trustmap[data-view="secondary"]'
COLOR_COUNT_JS = """([selector, rgb, tol]) => {
  const c = document.querySelector(selector); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0; for (let i = 0; i < d.length; i += 4)
    if (Math.abs(d[i]-rgb[0]) <= tol && Math.abs(d[i+1]-rgb[1]) <= tol && Math.abs(d[i+2]-rgb[2]) <= tol) n++;
  return n; }"""


@pytest.fixture(scope="module")
def frozen_store(tmp_path_factory):
    """Two FrozenLake 8x8 runs (seeds 0, 1: a Compare group) behind a real server."""
    root = tmp_path_factory.mktemp("gymbrowser") / "runs"
    ids = []
    for seed in (0, 1):
        cfg = for_env(load_config("exp3", sets=['env.id="gym:FrozenLake-v1"', "train.episodes=20"], sparsity=0.6,
                                  seed=seed), kwargs={"map_name": "8x8", "is_slippery": False})
        ids.append(run(cfg, tirl_logging.make_run_sink(root, progress=False)).run_id)
    port = free_port()
    proc = start_server(root, port, tmp_path_factory.mktemp("logs") / "streamlit.log")
    try:
        yield {"url": f"http://127.0.0.1:{port}", "root": root, "ids": ids, "experiment": cfg.experiment}
    finally:
        stop_server(proc)


@pytest.fixture(scope="module")
def page():
    yield from module_page(VIEWPORT)


def _open(page, store, path: str, ready: str) -> None:
    page.errors.clear()
    page.goto(f"{store['url']}/{path}")
    page.wait_for_selector(ready, timeout=120_000)
    wait_for_script(page)


def test_runs_lists_the_frozen_lake_runs(frozen_store, page):
    _open(page, frozen_store, "runs", '[data-testid="stDataFrame"]')
    cells = " ".join(page.locator('[data-testid="stDataFrame"] [role="gridcell"]').all_inner_texts())
    assert frozen_store["experiment"] in page.inner_text("body") + cells
    assert not page.errors


def test_trust_animates_frozen_lake_with_its_holes_drawn(frozen_store, page):
    rid = frozen_store["ids"][0]
    _open(page, frozen_store, f"trust?run={rid}", PLAYER)
    frame = page.wait_for_selector(PLAYER, timeout=60_000).content_frame()
    frame.wait_for_function("window.tirlPlayer && window.tirlPlayer.framesDrawn > 0", timeout=30_000)
    doc = tirl_logging.open_store(frozen_store["root"]).maze(rid)
    holes = int((doc["layout"].kinds == list(CELL_KINDS).index("hole")).sum())
    width = frame.evaluate(f"document.querySelector('{MAP}').width")
    cell = width // 8
    painted = frame.evaluate(COLOR_COUNT_JS, [MAP, list(rgb(CELL_KINDS["hole"][1])), 2])
    # every hole cell is filled in the hole colour (less the grid's lines at most)
    assert holes == 10 and painted >= holes * cell * cell * 0.6, (painted, holes, cell)
    assert f"hole {CELL_KINDS['hole'][1]}" in page.inner_text("body"), "the page names what the dark cells are"
    before = frame.evaluate("window.tirlPlayer.framesDrawn")
    frame.click("#play")
    page.wait_for_timeout(1500)
    frame.click("#play")
    assert frame.evaluate("window.tirlPlayer.framesDrawn") > before, "the player animates the episodes"
    page.screenshot(path=str(ARTIFACTS / "gym_trust_frozen_lake.png"), full_page=True)
    assert not page.errors


def test_teachers_and_compare_draw_their_charts(frozen_store, page):
    rid = frozen_store["ids"][0]
    _open(page, frozen_store, f"teachers?run={rid}", '[data-testid="stVegaLiteChart"]')
    assert not page.errors
    _open(page, frozen_store, f"compare?exp={frozen_store['experiment']}", '[data-testid="stVegaLiteChart"] svg')
    assert "(n=2)" in " ".join(page.locator('[data-testid="stVegaLiteChart"] svg text').evaluate_all(
        "els => els.map(e => e.textContent)"))
    assert not page.errors


def test_query_answers_over_the_gym_runs(frozen_store, page):
    _open(page, frozen_store, "query", '[data-testid="stDataFrame"]')
    assert "Could not open the store" not in page.inner_text("body")
    assert not page.errors


def test_replay_offers_the_frozen_lake_recording(frozen_store, page):
    rid = frozen_store["ids"][0]
    _open(page, frozen_store, f"replay?run={rid}", '[data-testid="stMain"] [data-testid="stCode"]')
    code = page.locator('[data-testid="stMain"] [data-testid="stCode"]').first.inner_text()
    assert code.startswith("rerun ") and rid in code and "recording.rrd" in code
    assert "has no recording" not in page.inner_text("body")
    assert not page.errors
