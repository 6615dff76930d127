"""End to end in a real Chromium: the real Streamlit server over the small store, every view opened,
the trust animation played and its sliders moved, pixels of the heatmap / zone overlay / curves
checked, screenshots saved to test-artifacts/dashboard/ (git-ignored; CI keeps them)."""

from __future__ import annotations

import shutil
import urllib.request
from pathlib import Path

import pytest
from dashboard_support import (ARTIFACTS, CHROMIUM, CHROMIUM_ARGS, drop_recording, free_port, start_server, stop_server,
                               wait_for_script)

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is not installed "
                                 "(apt-get install -y chromium; CI installs it)")]

PLAYER = 'iframe[title="trust map animation over episodes"]'
VIEWPORT = {"width": 1400, "height": 1800}


@pytest.fixture(scope="module")
def served_store(small_store, tmp_path_factory):
    """A copy of the small store (one run without recording) behind a real server on a free port."""
    root = tmp_path_factory.mktemp("browser") / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    unrecorded = next(r for r in small_store.by_preset["exp3"])
    drop_recording(root, unrecorded)
    port = free_port()
    log = tmp_path_factory.mktemp("logs") / "streamlit.log"
    proc = start_server(root, port, log)
    try:
        yield {"url": f"http://127.0.0.1:{port}", "root": root, "unrecorded": unrecorded, "log": log, "proc": proc}
    finally:
        stop_server(proc)


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser, request):
    """A fresh context per test, at the test module's VIEWPORT (modules importing this fixture set theirs)."""
    context = browser.new_context(viewport=getattr(request.module, "VIEWPORT", VIEWPORT))
    pg = context.new_page()
    pg.errors = []
    pg.on("pageerror", lambda exc: pg.errors.append(str(exc)))
    yield pg
    context.close()


def open_view(page, served, path: str, ready: str, timeout: float = 60_000) -> None:
    page.goto(f"{served['url']}/{path}")
    page.wait_for_selector(ready, timeout=timeout)
    settle(page)


def settle(page, timeout: float = 30.0) -> None:
    wait_for_script(page, timeout)


def shot(page, name: str, full_page: bool = True) -> Path:
    path = ARTIFACTS / f"{name}.png"
    size = page.viewport_size
    # Streamlit scrolls inside its own container, so full_page alone captures only the viewport: the
    # page is made as tall as that container's content for the shot (capped), then restored.
    tall = page.evaluate("() => { const m = document.querySelector('[data-testid=\"stMain\"]');"
                         " return m ? m.scrollHeight : 0; }") if full_page and size else 0
    if tall > size["height"]:
        page.set_viewport_size({"width": size["width"], "height": min(tall + 40, 8000)})
        page.wait_for_timeout(300)
    try:
        # The Rerun viewer's software-WebGL canvas can take tens of seconds to capture on a loaded machine.
        page.screenshot(path=str(path), full_page=full_page, timeout=120_000)
    finally:
        if tall > size["height"]:
            page.set_viewport_size(size)
    return path


def player_frame(page):
    handle = page.wait_for_selector(PLAYER, timeout=60_000)
    frame = handle.content_frame()
    frame.wait_for_function("window.tirlPlayer && window.tirlPlayer.framesDrawn > 0", timeout=30_000)
    return frame


COLOR_COUNT_JS = """([selector, rgb, tol]) => {
  const c = document.querySelector(selector); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0; for (let i = 0; i < d.length; i += 4)
    if (Math.abs(d[i]-rgb[0]) <= tol && Math.abs(d[i+1]-rgb[1]) <= tol && Math.abs(d[i+2]-rgb[2]) <= tol) n++;
  return n; }"""
DISTINCT_JS = """(selector) => { const c = document.querySelector(selector);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; const s = new Set();
  for (let i = 0; i < d.length; i += 16) s.add((d[i] << 16) | (d[i+1] << 8) | d[i+2]); return s.size; }"""
HASH_JS = """(selector) => { const c = document.querySelector(selector);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let h = 0;
  for (let i = 0; i < d.length; i += 4) h = (h * 31 + d[i] + 7 * d[i+1] + 13 * d[i+2]) | 0; return h; }"""


def vega_drawn(page) -> int:
    """Vega charts actually rendered (a canvas with painted pixels, or an svg with marks)."""
    return page.evaluate("""() => { let n = 0;
      for (const el of document.querySelectorAll('[data-testid="stVegaLiteChart"]')) {
        const c = el.querySelector('canvas');
        if (c && c.width > 0) { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          for (let i = 3; i < d.length; i += 400) if (d[i] > 0) { n++; break; } }
        else if (el.querySelector('svg .mark-line, svg .mark-rect, svg path')) n++; }
      return n; }""")


def test_runs_and_compare_views_draw_the_table_and_curves(page, served_store):
    open_view(page, served_store, "runs", '[data-testid="stDataFrame"]')
    assert "Page not found" not in page.locator("body").inner_text()
    assert page.get_by_text("Filters (empty = all)").count() == 1
    assert page.locator('[data-testid="stMetric"]').count() >= 4
    # tick the first two rows of the table (the grid is a canvas: click its row-marker column), found
    # where it is at each click: it can still move while the page above it is drawn (a click once
    # missed in make test), so a click the page did not count is made again
    for row in (0, 1):
        for _ in range(3):
            box = page.locator('[data-testid="stDataFrame"]').first.bounding_box()
            page.mouse.click(box["x"] + 18, box["y"] + 35 * (row + 1) + 17)
            settle(page)
            if f"{row + 1} selected" in page.locator("body").inner_text():
                break
    page.wait_for_function("() => document.body.innerText.includes('2 selected')", timeout=30_000)
    shot(page, "runs")
    open_view(page, served_store, "compare", '[data-testid="stVegaLiteChart"]')
    page.wait_for_function("document.querySelectorAll('[data-testid=stVegaLiteChart] canvas, [data-testid=stVegaLiteChart] svg .role-mark').length > 0")
    settle(page)
    assert vega_drawn(page) >= 1, "the curves are not drawn"
    assert page.get_by_text("Summary per group").count() == 1
    assert page.get_by_text("teacher swap at episode 120", exact=False).count() >= 1
    assert _swap_labels_in_their_panels(page)
    shot(page, "compare")
    # a zoom (a drag on the strip under the chart) to episodes ~80-125 puts the swap at the right edge:
    # its label is then written left of the rule, in the panel (it ran past it, widening the chart)
    zoom_on_episodes(page, 80, 125)
    page.wait_for_timeout(1000)
    labels = _swap_labels_in_their_panels(page)
    assert labels and all(label["right_of_rule"] is False for label in labels), labels
    shot(page, "compare_zoomed_on_the_swap")
    assert not page.errors


# The zoom strip under the Compare chart: its lines together span episodes 0 to the longest run's last.
STRIP_BOX_JS = """() => { const rs = [...document.querySelectorAll('[data-testid=stVegaLiteChart] svg g.curves_strip_marks')]
    .map(g => g.getBoundingClientRect()); const l = Math.min(...rs.map(r => r.left)), r = Math.max(...rs.map(r => r.right));
    const t = Math.min(...rs.map(r => r.top)), b = Math.max(...rs.map(r => r.bottom));
    return [l, t, r - l, b - t]; }"""


def zoom_on_episodes(page, first: float, last: float, strip_last: int = 239) -> None:
    """Drag on the Compare chart's strip from episode ``first`` to ``last`` (the strip spans 0 to
    ``strip_last``, Exp 2's last episode in the test stores)."""
    x0, y0, w, h = page.evaluate(STRIP_BOX_JS)
    page.mouse.move(x0 + w * first / strip_last, y0 + h / 2)
    page.mouse.down()
    page.mouse.move(x0 + w * last / strip_last, y0 + h / 2, steps=10)
    page.mouse.up()


SWAP_LABELS_JS = """() => [...document.querySelectorAll('[data-testid=stVegaLiteChart] svg text')]
  .filter(t => t.textContent.startsWith('teacher swap (episode')).map(t => {
    const panel = t.closest('g.role-scope').querySelector('path.background').getBoundingClientRect();
    const label = t.getBoundingClientRect();
    return {label: [label.left, label.right], panel: [panel.left, panel.right],
            right_of_rule: t.getAttribute('text-anchor') !== 'end'};
  })"""


def _swap_labels_in_their_panels(page) -> list[dict]:
    """The swap labels drawn, each asserted to lie inside its panel's plot area."""
    page.wait_for_function(f"({SWAP_LABELS_JS})().length > 0", timeout=30_000)
    labels = page.evaluate(SWAP_LABELS_JS)
    for label in labels:
        (left, right), (panel_left, panel_right) = label["label"], label["panel"]
        assert panel_left - 1 <= left and right <= panel_right + 1, label
    return labels


TRAJ, MAP = 'canvas.trustmap[data-view="primary"]', 'canvas.trustmap[data-view="secondary"]'
# every canvas (maps, sparklines, legend) lies inside the player's frame: nothing cut off or wrapped away
ALL_VISIBLE_JS = """() => { const W = document.documentElement.clientWidth, H = document.documentElement.clientHeight;
  return [...document.querySelectorAll('canvas')].every(c => { const r = c.getBoundingClientRect();
    return r.width > 0 && r.right <= W + 1 && r.bottom <= H + 1; }); }"""
UNVISITED = [0xcf, 0xcf, 0xcf]
MAGENTA = [0xd6, 0x24, 0x9f]


def test_trust_player_draws_heatmap_zone_path_and_animates(page, served_store):
    open_view(page, served_store, "trust", PLAYER)
    frame = player_frame(page)
    stats = frame.evaluate("window.tirlPlayer")
    assert stats["episode"] == 120                                  # opens on the Exp 2 swap
    assert "swap" in frame.inner_text("#label")
    assert frame.evaluate("document.getElementById('mode').value") == "both"   # the paper's view beside the map
    for canvas in (TRAJ, MAP):
        zone_px = frame.evaluate(COLOR_COUNT_JS, [canvas, [0xff, 0x7f, 0x0e], 30])   # teacher 0's zone outline
        path_px = frame.evaluate(COLOR_COUNT_JS, [canvas, MAGENTA, 40])               # optimal path outline
        wall_px = frame.evaluate(COLOR_COUNT_JS, [canvas, [0x2b, 0x2b, 0x2b], 4])
        assert zone_px > 50 and path_px > 50 and wall_px > 1000, (canvas, zone_px, path_px, wall_px)
    assert frame.evaluate(DISTINCT_JS, TRAJ) > 5, "the trajectory view has no colour variation"
    assert frame.evaluate(ALL_VISIBLE_JS), "a canvas of the player is cut off by its frame"
    # the teacher at 120, from its stored correctness: wrong in its 16 zone cells of 144
    assert "zone: wrong in 11 % of states (100 % inside its zone, 0 % outside)" in frame.inner_text(".phase")
    assert "trust map in zone (visited cells)" in frame.inner_text(".numbers")
    shot(page, "trust_swap_episode_120")

    # one control: the player's slider moves both views and the numbers; the page has no other slider
    assert page.locator('[data-testid="stMain"] [data-testid="stSlider"]').count() == 0
    before = [frame.evaluate(HASH_JS, c) for c in (TRAJ, MAP)] + [frame.inner_text(".numbers")]
    frame.evaluate("""() => { const s = document.getElementById('slider'); s.value = 239;
                              s.dispatchEvent(new Event('input')); }""")
    assert frame.evaluate("window.tirlPlayer.episode") == 239
    after = [frame.evaluate(HASH_JS, c) for c in (TRAJ, MAP)] + [frame.inner_text(".numbers")]
    assert all(a != b for a, b in zip(before, after)), (before, after)

    # play: frames advance in the browser at the chosen rate
    frame.select_option("#speed", "30")
    frame.click("#play")
    page.wait_for_timeout(2500)
    stats = frame.evaluate("window.tirlPlayer")
    frame.click("#play")
    assert stats["playing"] and stats["framesDrawn"] > 40 and stats["fps"] > 20, stats
    frame.select_option("#mode", "trajectory")
    assert frame.evaluate(DISTINCT_JS, TRAJ) > 3
    assert frame.locator(MAP).evaluate("c => c.parentElement.style.display") == "none"

    # the episode and the view in the URL: a shared link opens the same picture
    run_id = page.url.split("run=")[1].split("&")[0]
    open_view(page, served_store, f"trust?run={run_id}&episode=125&view=map", PLAYER)
    frame = player_frame(page)
    assert frame.evaluate("window.tirlPlayer.episode") == 125
    assert frame.evaluate("document.getElementById('mode').value") == "map"
    shot(page, "trust_episode_125_map")
    assert not page.errors


def test_trust_map_hatches_never_visited_cells_and_keeps_path_cells_readable(page, served_store, small_store):
    """Never-visited cells are grey + hatched in the map (not the green of trusted cells), fewer as
    the agent explores; the optimal path is an outline: the centre of a path cell keeps its colour."""
    import tirl_logging
    exp2 = next(r for r in small_store.by_preset["exp2"] if "-sp0.6-s0-" in r)
    doc = tirl_logging.open_store(served_store["root"]).maze(exp2)
    open_view(page, served_store, f"trust?run={exp2}&episode=0", PLAYER)
    frame = player_frame(page)
    first = frame.evaluate(COLOR_COUNT_JS, [MAP, UNVISITED, 3])
    hatch = frame.evaluate(COLOR_COUNT_JS, [MAP, [255, 255, 255], 0])
    frame.evaluate("""() => { const s = document.getElementById('slider'); s.value = 239; s.dispatchEvent(new Event('input')); }""")
    last = frame.evaluate(COLOR_COUNT_JS, [MAP, UNVISITED, 3])
    assert first > 0 and hatch > 0 and last < first, (first, hatch, last)
    # the trajectory view greys nothing as never-visited (a few anti-aliased line pixels at most)
    assert frame.evaluate(COLOR_COUNT_JS, [TRAJ, UNVISITED, 3]) < first / 20
    cell = frame.evaluate(f"document.querySelector('{TRAJ}').width") // int(doc["walls"].shape[0])
    centres = [[int((c + 0.5) * cell), int((r + 0.5) * cell)] for r, c in doc["optimal_path"][1:-1]]
    colours = frame.evaluate(PIXEL_JS, [MAP, centres])
    magenta = [rgb for rgb in colours if all(abs(a - b) < 40 for a, b in zip(rgb, MAGENTA))]
    assert not magenta, f"{len(magenta)} path cells painted over by the path"
    # the sparkline has a y axis (its line, #888) and the Tthr line
    spark = frame.evaluate(COLOR_COUNT_JS, ["canvas.spark", [0x88, 0x88, 0x88], 6])
    assert spark > 60, spark
    shot(page, "trust_map_hatched")


PIXEL_JS = """([selector, points]) => { const c = document.querySelector(selector);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  return points.map(([x, y]) => { const i = (y * c.width + x) * 4; return [d[i], d[i + 1], d[i + 2]]; }); }"""


def _dark(rgb) -> bool:
    return max(rgb) < 80        # the wall colour (#2b2b2b), not a trust colour, the grey of "no value" or an overlay


def test_trust_player_draws_thin_walls_as_lines_and_every_cell_as_a_state(page, served_store):
    """The default maze is thin-walled: every cell carries a colour, walls are lines on the cell edges."""
    from conftest import small_config

    from tirl_core.env.maze_generators import build_maze
    from tirl_core.env.tabular import TabularEnv
    from tirl_core.teachers.behaviours import build_teachers
    cfg = small_config("exp2")
    maze = build_maze(cfg.maze)
    assert maze.model == "thin" and not maze.walls.any()
    n = maze.size
    open_view(page, served_store, "trust", PLAYER)
    frame = player_frame(page)
    width = frame.evaluate("document.querySelector('canvas.trustmap').width")
    cell = width // n
    # A quarter cell off the centre: clear of the optimal path, the start/goal dots and the walls.
    centres = [[int((c + 0.25) * cell), int((r + 0.3) * cell)] for r in range(n) for c in range(n)]
    colours = frame.evaluate(PIXEL_JS, ["canvas.trustmap", centres])
    colours += frame.evaluate(PIXEL_JS, [MAP, centres])
    assert not any(_dark(rgb) for rgb in colours), "a cell is painted as a wall: every cell is a state"
    # Edge midpoints off the zone outlines (drawn over the walls) and the border.
    zone = build_teachers(cfg.teachers, TabularEnv.from_maze(maze, cfg.train.step_cut_factor), cfg.seed).geometries[0][0]
    zx, zy = {zone["col"], zone["col"] + zone["edge"]}, {zone["row"], zone["row"] + zone["edge"]}
    walled, opened = [], []
    for r in range(n):
        for c in range(n - 1):       # the edge between (r, c) and (r, c + 1): x = c + 1
            if c + 1 not in zx:
                (walled if maze.east[r, c] else opened).append([(c + 1) * cell - 1, int((r + 0.5) * cell)])
    for r in range(n - 1):
        for c in range(n):           # between (r, c) and (r + 1, c): y = r + 1
            if r + 1 not in zy:
                (walled if maze.south[r, c] else opened).append([int((c + 0.5) * cell), (r + 1) * cell - 1])
    assert len(walled) > 20 and len(opened) > 20
    on_walls = frame.evaluate(PIXEL_JS, ["canvas.trustmap", walled]) + frame.evaluate(PIXEL_JS, [MAP, walled])
    on_open = frame.evaluate(PIXEL_JS, ["canvas.trustmap", opened]) + frame.evaluate(PIXEL_JS, [MAP, opened])
    assert all(_dark(rgb) for rgb in on_walls), "a wall between two cells is not drawn as a line"
    assert not any(_dark(rgb) for rgb in on_open), "a line is drawn where the two cells are joined"
    assert not page.errors


def test_trust_two_teachers_side_by_side(page, served_store, small_store):
    exp4 = small_store.by_preset["exp4"][0]
    open_view(page, served_store, f"trust?run={exp4}", PLAYER)
    frame = player_frame(page)
    assert frame.locator(TRAJ).count() == 2 and frame.locator(MAP).count() == 2   # two teachers, both views each
    assert frame.evaluate(ALL_VISIBLE_JS), "a canvas of the player is cut off by its frame"
    second = f'.panel:nth-child(2) {TRAJ}'                                             # teacher B's panel
    teal = frame.evaluate(COLOR_COUNT_JS, [second, [0x17, 0xbe, 0xcf], 30])   # teacher B's zone, solid there
    assert teal > 20
    shot(page, "trust_exp4_two_teachers")


def test_teachers_view_draws_h_policies_and_signals(page, served_store, small_store):
    exp4 = small_store.by_preset["exp4"][0]
    open_view(page, served_store, f"teachers?run={exp4}", '[data-testid="stVegaLiteChart"]')
    page.wait_for_function("document.querySelectorAll('[data-testid=stVegaLiteChart]').length >= 5", timeout=30_000)
    settle(page)
    assert vega_drawn(page) >= 5
    assert page.get_by_text("The H-derived policy vs the actor's policy").count() == 1
    shot(page, "teachers")
    assert not page.errors


def test_replay_embeds_the_rerun_web_viewer(page, served_store, small_store):
    recorded = small_store.by_preset["exp2"][0]
    open_view(page, served_store, f"replay?run={recorded}", '[data-testid="stMain"] [data-testid="stCode"]')
    assert "rerun " in page.locator('[data-testid="stMain"] [data-testid="stCode"]').first.inner_text()
    page.get_by_role("button", name="Show in the embedded viewer").click()
    viewer = page.wait_for_selector('iframe[title^="Rerun web viewer"]', timeout=60_000)
    src = viewer.get_attribute("src")
    assert viewer.bounding_box()["height"] >= 1000          # tall enough for the maze to be usable
    assert src.startswith("http://127.0.0.1:") and "url=rerun%2Bhttp%3A%2F%2F127.0.0.1" in src
    with urllib.request.urlopen(src.split("?")[0], timeout=10) as r:
        assert r.status == 200
    # No screenshot of the viewer: the capture waits until the viewer, loading the recording in
    # software WebGL, lets the page's renderer draw a frame (30-40 s of the test on 2 cores, measured),
    # and showed it half-drawn even then. The iframe's address and the viewer's answer above are what is checked.
    # The same recording again: the viewer process is reused, not started once more. (The running
    # viewer's software WebGL holds the page's renderer: a reload beside the other test worker took
    # over 30 s to reach even DOMContentLoaded twice: it gets 120 s.)
    page.reload(wait_until="domcontentloaded", timeout=120_000)
    page.wait_for_selector('iframe[title^="Rerun web viewer"]', timeout=60_000)
    assert page.wait_for_selector('iframe[title^="Rerun web viewer"]').get_attribute("src") == src
    # (a click waits on that renderer too: it took over 30 s once in make test)
    page.get_by_role("button", name="Stop the viewer").click(timeout=120_000)
    settle(page)
    assert page.locator('iframe[title^="Rerun web viewer"]').count() == 0
    # the buttons follow the stopped viewer at once: no "Restart", no "Stop", the start button again
    assert page.get_by_role("button", name="Show in the embedded viewer").count() == 1
    assert page.get_by_role("button", name="Stop the viewer").count() == 0
    assert page.get_by_role("button", name="Restart the viewer").count() == 0
    assert "The viewer is stopped" in page.locator('[data-testid="stMain"]').inner_text()

    open_view(page, served_store, f"replay?run={served_store['unrecorded']}", '[data-testid="stAlert"]')
    assert "has no recording" in page.locator('[data-testid="stAlert"]').first.inner_text()
    shot(page, "replay_missing_recording")


def test_report_view_explains_how_to_make_the_report(page, served_store):
    open_view(page, served_store, "report", '[data-testid="stAlert"]')
    assert "tirl reproduce --quick" in page.locator('[data-testid="stAlert"]').first.inner_text()
    shot(page, "report_missing")
