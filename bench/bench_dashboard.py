"""Time the Compare view over a big store, server side (AppTest) and in a real browser.

    PYTHONPATH=.:tests .venv/bin/python tests/dashboard_support.py /tmp/store500 20   # 500 real runs, ~1 min
    .venv/bin/python bench/bench_dashboard.py /tmp/store500 [--browser]
    .venv/bin/tirl run --preset exp2 --seed 0 --out /tmp/exp2-60      # a 60x60 Exp 2 run (python -m tirl.cli)
    .venv/bin/python bench/bench_dashboard.py /tmp/exp2-60 --trust    # the trust animation's frame rate

Server side: one AppTest session; the first run of Compare reads the store, later runs hit the
caches (st.cache_data) or recompute only what a changed control needs. Browser: the real server and
Chromium; time from navigation (or from a control change) until the script run is over and the
chart is painted.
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
    changes = [
        ("smoothing 1 -> 11 (curves recomputed)", lambda: at.slider(key="compare_smooth").set_value(11).run()),
        ("center: median", lambda: at.radio(key="compare_estimator").set_value("median").run()),
        ("center: IQM", lambda: at.radio(key="compare_estimator").set_value("iqm").run()),
        ("x axis: environment steps", lambda: at.radio(key="compare_x").set_value("steps").run()),
        ("every reading (variant joins the groups)", lambda: at.multiselect(key="compare_readings").set_value([]).run()),
        ("group by variant (curves + summary)", lambda: at.multiselect(key="compare_group").set_value(["variant"]).run()),
        ("group by experiment, sparsity, variant",
         lambda: at.multiselect(key="compare_group").set_value(["experiment", "sparsity", "variant"]).run()),
        ("one panel per experiment", lambda: at.toggle(key="compare_facet").set_value(True).run()),
        ("per-seed lines on", lambda: at.toggle(key="compare_per_seed").set_value(True).run()),
        ("runs with cut episodes off", lambda: at.toggle(key="compare_cuts").set_value(False).run()),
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
    # the run is over and the curves chart is painted (Vega draws on a canvas, or an svg)
    painted = """() => { if (document.querySelector('[data-testid="stStatusWidget"]')) return false;
        const el = document.querySelector('[data-testid="stVegaLiteChart"]'); if (!el) return false;
        const c = el.querySelector('canvas');
        if (c && c.width) { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          for (let i = 3; i < d.length; i += 400) if (d[i] > 0) return true; return false; }
        return !!el.querySelector('svg g[class*="curves_layer2"] path'); }"""   # the center lines drawn
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            page = b.new_page(viewport={"width": 1400, "height": 1400})
            print(f"Compare over {root} (real server + Chromium)")
            for label in ("first load (cold server caches)", "reload (new session, warm caches)", "reload again"):
                t = time.perf_counter()
                page.goto(f"http://127.0.0.1:{port}/compare")
                page.wait_for_timeout(150)
                page.wait_for_function(painted, timeout=600_000, polling=50)
                print(f"  {label:44s} {time.perf_counter() - t:6.2f} s")
            # switching views inside the app (sidebar link): no page load, the usual way to arrive
            for label in ("Runs -> Compare (sidebar)", "Runs -> Compare again"):
                page.goto(f"http://127.0.0.1:{port}/runs")
                page.wait_for_function("() => !document.querySelector('[data-testid=\"stStatusWidget\"]') && "
                                       "document.querySelector('[data-testid=\"stDataFrame\"]')", timeout=600_000)
                t = time.perf_counter()
                page.locator('[data-testid="stSidebarNav"] a', has_text="Compare").click()
                page.wait_for_timeout(100)
                page.wait_for_function(painted, timeout=600_000, polling=50)
                print(f"  {label:44s} {time.perf_counter() - t:6.2f} s")
            # what a page load costs before any view code: the Report view without a report
            t = time.perf_counter()
            page.goto(f"http://127.0.0.1:{port}/report")
            page.wait_for_function("() => !document.querySelector('[data-testid=\"stStatusWidget\"]') && "
                                   "document.querySelector('[data-testid=\"stAlert\"]')", timeout=600_000, polling=50)
            print(f"  {'(baseline: page load of the empty Report view)':44s} {time.perf_counter() - t:6.2f} s")
            page.goto(f"http://127.0.0.1:{port}/compare")
            page.wait_for_function(painted, timeout=600_000, polling=50)
            toggle = page.get_by_text("log y", exact=True)
            t = time.perf_counter()
            toggle.click()
            page.wait_for_timeout(150)
            page.wait_for_function(painted, timeout=600_000, polling=50)
            print(f"  {'toggle log y (rerun, cached data)':44s} {time.perf_counter() - t:6.2f} s")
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


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("root", type=Path)
    ap.add_argument("--browser", action="store_true", help="also time the real server in Chromium")
    ap.add_argument("--trust", action="store_true", help="only time the trust animation in Chromium")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if args.trust:
        trust_player(args.root)
        sys.exit(0)
    server_side(args.root, args.repeats)
    if args.browser:
        browser(args.root)
    print(f"load average at the end: {' '.join(f'{v:.2f}' for v in os.getloadavg())} ({os.cpu_count()} CPUs)")
