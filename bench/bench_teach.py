"""What teaching costs: the engine side of a step, storing a session, and the page at 20 steps/s.

``.venv/bin/python bench/bench_teach.py [--sizes 15,60] [--speeds 2,5,20] [--exact] [--seconds 10] [--no-browser]``

- engine: ``TeachSession.advance`` per step (batches of 4, an instruction and a feedback per batch)
  on an NxN maze, and the Stop: the log replayed through a fresh Session into the store (Parquet +
  recording) for a session of that many steps;
- page (a real Streamlit server + Chromium, as tests/test_teach_browser.py): play for
  ``--seconds`` (at each of ``--speeds``) with a key press every 250 ms (or every step, slower); the steps the page showed per second, the measured
  round trip, the lag of the signals (stored ``step - shown_step``: ideal 1 for an instruction, the next
  step, and 0 for a feedback), the browser's long tasks
  (> 50 ms, PerformanceObserver) and the worst lateness of a 10 ms timer on the page's main thread
  (how responsive it stays).

Figures, not assertions.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

import tirl_logging  # noqa: E402
from tirl.teach_cli import store_session  # noqa: E402
from tirl_core.engine.teach_session import TeachSession, teaching_config  # noqa: E402

PROBE = """() => { window.__probe = {late: 0, long: 0, t: performance.now()};
  setInterval(() => { const now = performance.now(); window.__probe.late = Math.max(window.__probe.late, now - window.__probe.t - 10); window.__probe.t = now; }, 10);
  new PerformanceObserver(l => { window.__probe.long += l.getEntries().length; }).observe({entryTypes: ['longtask']}); }"""


def engine(size: int, steps: int = 2000) -> dict:
    live = TeachSession(teaching_config("exp1", [f"maze.size={size}"]), seed=0)
    ev = lambda r: [{"kind": "instruction", "value": r % 4, "shown": live.last_step, "t": 0},  # noqa: E731
                    {"kind": "feedback", "value": 1 if r % 2 else -1, "shown": live.last_step, "t": 0}]
    live.advance([], 1)
    t0 = time.perf_counter()
    for r in range(steps // 4):
        live.advance(ev(r), 4)
    per_step = (time.perf_counter() - t0) / (steps // 4 * 4)
    live.stop()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        store_session(Path(tmp), live)
        stop_s = time.perf_counter() - t0
    return {"size": size, "steps": live.session.steps, "advance_us_per_step": round(per_step * 1e6, 1),
            "stop_store_s": round(stop_s, 3)}


def page(size: int, seconds: float, speed: int = 20, exact: bool = False) -> dict:
    from contextlib import contextmanager

    from dashboard_support import free_port, module_page, start_server, stop_server
    from test_teach_browser import canvas_state, start_session
    from tirl_logging.human_signals import read_signals
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "runs"
        root.mkdir()
        port = free_port()
        server = start_server(root, port, Path(tmp) / "streamlit.log")
        try:
            with contextmanager(module_page)({"width": 1500, "height": 1400}) as pg:
                start_session(pg, {"url": f"http://127.0.0.1:{port}"}, size)
                pg.locator(".tirl-teach input.speed").evaluate(
                    f"el => {{ el.value = '{speed}'; el.dispatchEvent(new Event('input', {{bubbles: true}})); }}")
                if exact:
                    pg.locator(".tirl-teach input.exact").check()
                pg.evaluate(PROBE)
                pg.keyboard.press(" ")
                pg.wait_for_timeout(1500)              # the first batches size the round trip
                s0, t0 = canvas_state(pg)["shown"], time.perf_counter()
                pg.evaluate("() => { window.__probe.late = 0; window.__probe.long = 0; }")
                keys = ["ArrowRight", "ArrowDown", "+", "ArrowLeft", "-", "ArrowUp"]
                i = 0
                while time.perf_counter() - t0 < seconds:
                    pg.keyboard.press(keys[i % len(keys)])
                    i += 1
                    pg.wait_for_timeout(max(250, 1000 // speed + 37))
                s1, t1 = canvas_state(pg)["shown"], time.perf_counter()
                probe = pg.evaluate("() => window.__probe")
                status = pg.locator(".tirl-teach .status").inner_text()
                pg.keyboard.press(" ")
                pg.get_by_role("button", name="Stop and store").click()
                pg.get_by_text("Stored run").wait_for(timeout=120_000)
            store = tirl_logging.open_store(root)
            run_id = store.runs()["run_id"][0]
            rows = [r for r in read_signals(root, store.run_dir(run_id)) if r["applied"] and r["kind"] != "stop"]
            lags = [r["step"] - r["shown_step"] for r in rows]
            by_kind = {k: statistics.median([r["step"] - r["shown_step"] for r in rows if r["kind"] == k] or [0])
                       for k in ("instruction", "feedback")}
        finally:
            stop_server(server)
    return {"size": size, "speed": speed, "exact": exact, "shown_steps_per_s": round((s1 - s0) / (t1 - t0), 2), "status": status,
            "presses": i, "applied": len(rows), "lag_steps_median": statistics.median(lags) if lags else None,
            "lag_steps_max": max(lags, default=None), "lag_median_instruction": by_kind["instruction"],
            "lag_median_feedback": by_kind["feedback"], "long_tasks": probe["long"],
            "worst_timer_lateness_ms": round(probe["late"], 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="15,60")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--speeds", default="20", help="steps/s of the page runs, e.g. 2,5,20")
    ap.add_argument("--exact", action="store_true", help="the page's exact timing (no look-ahead)")
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    for size in sizes:
        print("engine", engine(size), flush=True)
    if not args.no_browser:
        for size in sizes:
            for speed in [int(v) for v in args.speeds.split(",")]:
                print("page  ", page(size, args.seconds, speed, args.exact), flush=True)


if __name__ == "__main__":
    main()
