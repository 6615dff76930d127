"""Time the Compare view over a big store, server side (AppTest) and in a real browser.

    PYTHONPATH=.:tests .venv/bin/python tests/dashboard_support.py /tmp/store500 20   # 500 real runs, ~1 min
    .venv/bin/python bench/bench_dashboard.py /tmp/store500 [--browser]
    .venv/bin/tirl run --preset exp2 --seed 0 --out /tmp/exp2-60      # a 60x60 Exp 2 run (python -m tirl.cli)
    .venv/bin/python bench/bench_dashboard.py /tmp/exp2-60 --trust    # the trust animation's frame rate
    .venv/bin/python bench/bench_dashboard.py /work/store-quick-readonly --first   # each view's first picture
    .venv/bin/python bench/bench_dashboard.py /tmp/store500 --runs-view   # Runs: first visit, its metrics, a new run

Server side: one AppTest session; the first run of Compare reads the store, later runs hit the
caches (st.cache_data) or recompute only what a changed control needs. Browser: the real server and
Chromium; time from navigation (or from a control change) until the script run is over and the
chart is painted, beside the script's own time (its "computed in" caption) and the bytes the
server sent over the websocket (the chart's data is most of them): what is left is the browser
parsing and drawing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]


def server_side(root: Path, repeats: int) -> None:
    from streamlit.testing.v1 import AppTest
    os.environ["TIRL_RUNS"] = str(root)
    at = AppTest.from_file(str(REPO / "dashboard" / "app.py"), default_timeout=600)
    at.switch_page("views/compare.py")

    def view_time() -> str:
        """The view's own figure: the script run from its first line to the summary table."""
        return next((c.value.split("computed in ")[1].split(" s")[0] for c in at.caption if "computed in" in c.value), "?")

    def timed(label: str, action) -> float:
        t = time.perf_counter()
        action()
        dt = time.perf_counter() - t
        assert not at.exception, [e.value for e in at.exception]
        print(f"  {label:48s} {dt:6.2f} s   (view: {view_time()} s)")
        return dt

    print(f"Compare over {root} (AppTest, server side: the rerun's wall time, and the view's own timer)")
    timed("first load (cold caches)", at.run)
    caption = next(c.value for c in at.caption if "runs in" in c.value)
    runs = caption.split(" runs in")[0]
    warm = [timed(f"rerun, warm ({i + 1})", at.run) for i in range(repeats)]
    # the data controls (a rerun each); the display controls are the chart's own (``browser``)
    changes = [
        ("center: median", lambda: at.radio(key="compare_estimator").set_value("median").run()),
        ("center: IQM", lambda: at.radio(key="compare_estimator").set_value("iqm").run()),
        ("every reading (variant joins the groups)", lambda: at.multiselect(key="compare_readings").set_value([]).run()),
        ("group by variant (curves + summary)", lambda: at.multiselect(key="compare_group").set_value(["variant"]).run()),
        ("group by experiment, sparsity, variant",
         lambda: at.multiselect(key="compare_group").set_value(["experiment", "sparsity", "variant"]).run()),
        ("one panel per experiment", lambda: at.toggle(key="compare_facet").set_value(True).run()),
        ("episode range 100-160", lambda: at.slider(key="compare_range").set_value((100, 160)).run()),
        ("experiment = exp2 only", lambda: at.multiselect(key="compare_experiments").set_value(["exp2"]).run()),
    ]
    changed = [timed(label, action) for label, action in changes]
    # The server's first page for a new visitor after "Reload store": modules loaded, caches empty.
    import streamlit as st

    from dashboard import data
    st.cache_data.clear()
    data.forget_store()
    at = AppTest.from_file(str(REPO / "dashboard" / "app.py"), default_timeout=600)
    at.switch_page("views/compare.py")
    timed("first load, running server (caches cleared)", at.run)
    print(f"  ({runs} runs; warm rerun median {statistics.median(warm):.2f} s; control changes: median "
          f"{statistics.median(changed):.2f} s, max {max(changed):.2f} s; load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())})")


def browser(root: Path) -> None:
    from dashboard_support import CHROMIUM, CHROMIUM_ARGS, free_port, start_server, stop_server
    from playwright.sync_api import sync_playwright
    port = free_port()
    proc = start_server(root, port, Path("/tmp/bench_dashboard_streamlit.log"))
    received = [0]

    def on_socket(ws) -> None:
        ws.on("framereceived", lambda payload: received.__setitem__(0, received[0] + len(payload)))

    def script_time(page) -> str:
        """The view's own timer (the caption at its end), "?" before it is shown."""
        texts = page.locator('[data-testid="stCaptionContainer"]', has_text="computed in").all_inner_texts()
        return texts[-1].split("computed in ")[1].split(" s")[0] if texts else "?"

    def line(label: str, t: float, page) -> None:
        print(f"  {label:44s} {time.perf_counter() - t:6.2f} s   (script {script_time(page)} s, "
              f"{received[0] / 1e6:5.2f} MB received)")
    # the run is over and the curves chart is painted (Vega draws on a canvas, or an svg)
    painted = """() => { if (document.querySelector('[data-testid="stStatusWidget"]')) return false;
        const el = document.querySelector('[data-testid="stVegaLiteChart"]'); if (!el) return false;
        const c = el.querySelector('canvas');
        if (c && c.width) { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          for (let i = 3; i < d.length; i += 400) if (d[i] > 0) return true; return false; }
        return !!el.querySelector('svg g[class*="curves_center"] path'); }"""   # the center lines drawn
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            page = b.new_page(viewport={"width": 1400, "height": 1400})
            page.on("websocket", on_socket)
            print(f"Compare over {root} (real server + Chromium)")
            for label in ("first load (cold server caches)", "reload (new session, warm caches)", "reload again"):
                received[0] = 0
                t = time.perf_counter()
                page.goto(f"http://127.0.0.1:{port}/compare")
                page.wait_for_timeout(150)
                page.wait_for_function(painted, timeout=600_000, polling=50)
                line(label, t, page)
            # switching views inside the app (sidebar link): no page load, the usual way to arrive
            for label in ("Runs -> Compare (sidebar)", "Runs -> Compare again"):
                page.goto(f"http://127.0.0.1:{port}/runs")
                page.wait_for_function("() => !document.querySelector('[data-testid=\"stStatusWidget\"]') && "
                                       "document.querySelector('[data-testid=\"stDataFrame\"]')", timeout=600_000)
                t = time.perf_counter()
                received[0] = 0
                page.locator('[data-testid="stSidebarNav"] a', has_text="Compare").click()
                page.wait_for_timeout(100)
                page.wait_for_function(painted, timeout=600_000, polling=50)
                line(label, t, page)
            # what a page load costs before any view code: the Report view without a report
            t = time.perf_counter()
            page.goto(f"http://127.0.0.1:{port}/report")
            page.wait_for_function("() => !document.querySelector('[data-testid=\"stStatusWidget\"]') && "
                                   "document.querySelector('[data-testid=\"stAlert\"]')", timeout=600_000, polling=50)
            print(f"  {'(baseline: page load of the empty Report view)':44s} {time.perf_counter() - t:6.2f} s")
            page.goto(f"http://127.0.0.1:{port}/compare")
            page.wait_for_function(painted, timeout=600_000, polling=50)
            display_controls(page)
            data_controls(page)
            # Over many runs the per-seed lines are a data control (a Streamlit toggle above the chart):
            # on, the chart is sent with every run's line and the display controls redraw them all.
            # Over many groups of several experiments the page opens with a panel per experiment.
            for layout, query in (("the page's layout", ""), ("one chart", "?facet=0")):
                if query:
                    page.goto(f"http://127.0.0.1:{port}/compare{query}")
                    page.wait_for_function(painted, timeout=600_000, polling=50)
                panels = page.locator('[data-testid="stVegaLiteChart"] svg g[class*="curves_center_p"]').count()
                toggle = page.locator('[data-testid="stCheckbox"]', has_text="per-seed lines")
                if not toggle.count():
                    break
                received[0] = 0
                t = time.perf_counter()
                toggle.locator("label").click()
                # the rerun is over when the chart holds the lines: the caption's "on request" note is gone
                page.wait_for_function("() => !document.body.innerText.includes('come on request') && "
                                       "!document.querySelector('[data-testid=\"stStatusWidget\"]')",
                                       timeout=600_000, polling=50)
                page.wait_for_function(painted, timeout=600_000, polling=50)
                line(f"data: per-seed lines sent, {layout} ({'panels' if panels else 'one chart'})", t, page)
                display_controls(page, ("log y off", "smoothing: EMA 0.9", "x axis: environment steps"))
            b.close()
    finally:
        stop_server(proc)


# Timing a display control in the page itself: from the input's own event (a listener in the capture
# phase, before Vega's) to the frame after the chart's last SVG change (a requestAnimationFrame after
# the mutation, then a task: the browser has laid out and painted it), read once the SVG has been
# quiet for QUIET_MS. The bench's own waiting (Playwright's click with its actionability checks,
# polling) is outside the figure: it was ~0.15 s of the 0.4-0.7 s this bench used to print.
QUIET_MS = 400
WATCH = """() => { const root = document.querySelector('[data-testid="stVegaLiteChart"]');
    const svg = root.querySelector('svg'); const w = window.__bench = {t0: null, painted: null, last: null};
    const first = () => { if (w.t0 === null) w.t0 = performance.now(); };
    for (const kind of ['pointerdown', 'input', 'change']) root.addEventListener(kind, first, true);
    w.observer = new MutationObserver(() => { w.last = performance.now();
        requestAnimationFrame(() => setTimeout(() => { w.painted = performance.now(); }, 0)); });
    w.observer.observe(svg, {childList: true, subtree: true, attributes: true}); }"""
QUIET = f"""() => {{ const w = window.__bench; return w.painted !== null && w.painted >= w.last
    && performance.now() - w.last > {QUIET_MS}; }}"""
TAKEN = """() => { const w = window.__bench; w.observer.disconnect(); return w.painted - w.t0; }"""


# Timing a data control in the page: from just before the click to the frame after the page's last
# change (the script's rerun drawn, the chart redrawn), read once the script is over and the page has
# been quiet for QUIET_MS.
DATA_WATCH = """() => { const w = window.__bench = {t0: performance.now(), painted: null, last: null};
    w.observer = new MutationObserver(() => { w.last = performance.now();
        requestAnimationFrame(() => setTimeout(() => { w.painted = performance.now(); }, 0)); });
    w.observer.observe(document.querySelector('[data-testid="stMain"]') || document.body,
                       {childList: true, subtree: true, attributes: true}); }"""


def data_controls(page) -> None:
    """Compare's controls that change which runs or statistics the chart shows (a script rerun each):
    the time from the click until the rerun and the chart's redraw are painted."""
    from dashboard_support import wait_for_script
    radio = page.locator('[data-testid="stRadio"]', has_text="center")
    layout = page.locator('[data-testid="stCheckbox"]', has_text="one panel per experiment")
    controls = [("center: median", lambda: radio.get_by_text("median", exact=True).click()),
                ("center: IQM", lambda: radio.get_by_text("IQM", exact=True).click()),
                ("center: mean", lambda: radio.get_by_text("mean", exact=True).click())]
    if layout.count():
        controls += [("layout: panels <-> one chart", lambda: layout.locator("label").click()),
                     ("layout: back", lambda: layout.locator("label").click())]
    times = []
    for label, act in controls:
        page.evaluate(DATA_WATCH)
        act()
        wait_for_script(page, timeout=600, after=0)
        page.wait_for_function(QUIET, timeout=60_000, polling=20)
        times.append(page.evaluate(TAKEN) / 1000)
        print(f"  {'data: ' + label:44s} {times[-1]:6.2f} s")
    print(f"  data controls: median {statistics.median(times):.2f} s, max {max(times):.2f} s")


def display_controls(page, only: tuple[str, ...] | None = None) -> None:
    """Each display control of Compare (an input under the chart, answered by Vega in the browser):
    the time from the input's event until the chart's redraw is painted, measured in the page (see
    WATCH); a script rerun would show. An input is found by its label; one the chart does not have is
    said so."""
    bindings = page.locator('[data-testid="stVegaLiteChart"] .vega-bindings')

    def bound(name: str, kind: str = "input"):
        return bindings.locator(".vega-bind", has_text=name).locator(kind)
    controls = [("log y off", lambda: bound("log y").uncheck()),
                ("log y on", lambda: bound("log y").check()),
                ("smoothing: EMA 0.9", lambda: bound("smoothing", "select").select_option("ema0.9")),
                ("smoothing: moving mean 25", lambda: bound("smoothing", "select").select_option("mean25")),
                ("x axis: environment steps", lambda: bindings.locator("input[type=radio][value=steps]").check()),
                ("log x (steps)", lambda: bound("log x").check()),
                ("x axis: wall time", lambda: bindings.locator("input[type=radio][value=wall]").check()),
                ("x axis: episodes", lambda: bindings.locator("input[type=radio][value=episode]").check()),
                ("per-seed lines on", lambda: bound("per-seed lines").check()),
                ("band off", lambda: bound("95% band").uncheck()),
                ("band on", lambda: bound("95% band").check())]
    present = {"per-seed lines on": "per-seed lines", "band off": "95% band", "log x (steps)": "log x"}
    controls = [(label, act) for label, act in controls if only is None or label in only]
    page.evaluate("""() => { window.__reruns = 0; new MutationObserver(() => {
        if (document.querySelector('[data-testid="stStatusWidget"]')) window.__reruns++; })
        .observe(document.body, {childList: true, subtree: true}); }""")
    times = []
    for label, act in controls:
        if label in present and not bindings.locator(".vega-bind", has_text=present[label]).count():
            print(f"  {'display: ' + label:44s}      -   (no such input: the chart was sent without its lines)")
            continue
        page.evaluate(WATCH)
        t = time.perf_counter()
        act()
        page.wait_for_function(QUIET, timeout=60_000, polling=20)
        outside = time.perf_counter() - t - QUIET_MS / 1000
        times.append(page.evaluate(TAKEN) / 1000)
        print(f"  {'display: ' + label:44s} {times[-1]:6.2f} s   (with the bench's own clicking and waiting "
              f"{outside:.2f} s)")
    print(f"  display controls: median {statistics.median(times):.2f} s, max {max(times):.2f} s, "
          f"script reruns {page.evaluate('window.__reruns')}")


# What each view's first picture is: a chart with marks, a figure image, the trust player's first frame
# (drawn while the script may still run: Streamlit streams the page).
PICTURE = """() => {
    for (const el of document.querySelectorAll('[data-testid="stVegaLiteChart"]')) {
      if (el.querySelector('svg .role-mark path, svg .role-mark rect, svg .role-mark symbol')) return true;
      const c = el.querySelector('canvas'); if (c && c.width) return true; }
    for (const img of document.querySelectorAll('[data-testid="stImage"] img, [data-testid="stFullScreenFrame"] img'))
      if (img.complete && img.naturalWidth > 0) return true;
    for (const f of document.querySelectorAll('iframe')) {
      try { const w = f.contentWindow; if (w.tirlPlayer && w.tirlPlayer.framesDrawn > 0) return true; } catch (e) {} }
    return false; }"""
# The script is over and the page says why it draws nothing (an alert): no picture will come.
NO_PICTURE = """() => !document.querySelector('[data-testid="stStatusWidget"]')
    && !!document.querySelector('[data-testid="stMain"] [data-testid="stAlert"]')"""
VIEWS = ("teachers", "report", "replay", "trust", "compare")


def first_pictures(root: Path) -> None:
    """Each view's first picture on a warm server: open it once (the server's caches fill), then
    from a new page load until the first chart, figure or trust frame is drawn."""
    from dashboard_support import CHROMIUM, CHROMIUM_ARGS, free_port, start_server, stop_server
    from playwright.sync_api import sync_playwright
    port = free_port()
    proc = start_server(root, port, Path("/tmp/bench_dashboard_streamlit.log"))
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            page = b.new_page(viewport={"width": 1400, "height": 1400})
            print(f"First picture of each view over {root} (real server + Chromium; cold: the first visit, "
                  "warm: a new page load after it)")
            for view in VIEWS:
                out, said = [], ""
                for _ in ("cold", "warm"):
                    t = time.perf_counter()
                    page.goto(f"http://127.0.0.1:{port}/{view}")
                    page.wait_for_timeout(100)
                    page.wait_for_function(f"() => ({PICTURE})() || ({NO_PICTURE})()", timeout=120_000, polling=50)
                    out.append(time.perf_counter() - t)
                    page.wait_for_function("() => !document.querySelector('[data-testid=\"stStatusWidget\"]')",
                                           timeout=600_000, polling=100)
                    out.append(time.perf_counter() - t)
                    if not page.evaluate(PICTURE):
                        said = page.locator('[data-testid="stAlert"] [data-testid="stMarkdownContainer"]').first.inner_text()[:80].replace("\n", " ")
                if said:   # a view with nothing to draw over this store (the Report view without a report)
                    print(f"  {view:10s} no picture (the view says: {said!r}); page: cold {out[1]:6.2f} s, "
                          f"warm {out[3]:6.2f} s")
                    continue
                print(f"  {view:10s} first picture: cold {out[0]:6.2f} s, warm {out[2]:6.2f} s   "
                      f"(whole page: cold {out[1]:6.2f} s, warm {out[3]:6.2f} s)")
            b.close()
    finally:
        stop_server(proc)


def trust_player(root: Path) -> None:
    """Open Trust (it opens on Exp 2 when the store has it) and time the in-browser animation."""
    from dashboard_support import CHROMIUM, CHROMIUM_ARGS, free_port, start_server, stop_server
    from playwright.sync_api import sync_playwright
    port = free_port()
    proc = start_server(root, port, Path("/tmp/bench_dashboard_streamlit.log"))
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            page = b.new_page(viewport={"width": 1400, "height": 1600})
            t = time.perf_counter()
            page.goto(f"http://127.0.0.1:{port}/trust")
            handle = page.wait_for_selector('iframe[title="trust map animation over episodes"]', timeout=600_000)
            frame = handle.content_frame()
            frame.wait_for_function("window.tirlPlayer && window.tirlPlayer.framesDrawn > 0")
            panels = frame.evaluate("document.querySelectorAll('canvas.trustmap').length")
            print(f"Trust player over {root}: ready {time.perf_counter() - t:.2f} s after navigation, "
                  f"page {len(handle.get_attribute('srcdoc') or '') / 1e6:.2f} MB, {panels} panel(s)")
            for mode in ("map", "trajectory"):
                frame.select_option("#mode", mode)
                for fps in ("10", "30", "60"):
                    frame.select_option("#speed", fps)
                    n0, t0 = frame.evaluate("window.tirlPlayer.framesDrawn"), time.perf_counter()
                    frame.click("#play")
                    page.wait_for_timeout(4000)
                    frame.click("#play")
                    n1, dt = frame.evaluate("window.tirlPlayer.framesDrawn"), time.perf_counter() - t0
                    st = frame.evaluate("window.tirlPlayer")
                    print(f"  {mode:10s} at {fps:>2s} episodes/s: {(n1 - n0) / dt:5.1f} frames/s drawn "
                          f"(player's own count {st['fps']:.1f}/s), a frame draws in {st['drawMs']:.1f} ms")
            b.close()
    finally:
        stop_server(proc)


def runs_view(root: Path) -> None:
    """The Runs view on a server of its own (AppTest) over a hard-link copy of ``root``: the first
    visit (the table drawn; over many runs the per-run metrics follow from a thread), the time until
    every metric is in, and the script run after a new run lands in the store (only it is computed)."""
    import shutil
    import subprocess
    import tempfile
    from streamlit.testing.v1 import AppTest
    copy = Path(tempfile.mkdtemp(prefix="bench-runs-", dir=root.parent)) / "runs"
    subprocess.run(["cp", "-al", str(root), str(copy)], check=True)
    import tirl_logging
    tirl_logging.open_store(copy).runs()    # the copy's folders are new: catalogued again before the timing
    try:
        os.environ["TIRL_RUNS"] = str(copy)
        sys.argv[1:] = []      # the app reads its own arguments (--runs) from the command line
        at = AppTest.from_file(str(REPO / "dashboard" / "app.py"), default_timeout=3600)
        at.switch_page("views/runs.py")
        print(f"Runs over a copy of {root} (AppTest, server side)")
        t0 = time.perf_counter()
        at.run()
        print(f"  first visit, the table drawn                 {time.perf_counter() - t0:6.2f} s"
              + (f"   ({at.info[0].value.split('.')[0]})" if at.info else ""))
        while at.info:
            time.sleep(1.0)
            at.run()
        print(f"  every per-run metric in                      {time.perf_counter() - t0:6.2f} s")
        subprocess.run([sys.executable, "-m", "tirl", "run", "--preset", "exp1", "--set", "maze.size=12", "--set",
                        "train.episodes=3", "--out", str(copy), "--no-rerun", "--quiet"], check=True,
                       capture_output=True, cwd=REPO)
        t = time.perf_counter()
        at.run()
        print(f"  the script run after a new run               {time.perf_counter() - t:6.2f} s")
    finally:
        shutil.rmtree(copy.parent)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("root", type=Path)
    ap.add_argument("--browser", action="store_true", help="also time the real server in Chromium")
    ap.add_argument("--trust", action="store_true", help="only time the trust animation in Chromium")
    ap.add_argument("--first", action="store_true", help="only time each view's first picture in Chromium")
    ap.add_argument("--runs-view", action="store_true", help="only time the Runs view: first visit, metrics, a new run")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if args.trust:
        trust_player(args.root)
        sys.exit(0)
    if args.runs_view:
        runs_view(args.root)
    elif args.first:
        first_pictures(args.root)
    else:
        server_side(args.root, args.repeats)
        if args.browser:
            browser(args.root)
    print(f"load average at the end: {' '.join(f'{v:.2f}' for v in os.getloadavg())} ({os.cpu_count()} CPUs)")
