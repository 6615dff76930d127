"""Launch and Live end to end in a real Chromium over a real Streamlit server on an empty store: draw a
zone by clicking cells of an 8x8 maze, launch a 4-run sweep streaming live, watch Live show it
running (fragment refreshes, not page reruns) and then complete, cancel a second sweep mid-way
(the store then holds complete or failed runs only), and reproduce the launched runs from the CLI
command the page shows, with identical tables. One browser and one page (one session) for the module."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import time
import urllib.request
from urllib.parse import quote
from pathlib import Path

import polars as pl
import pytest
from dashboard_support import ARTIFACTS, CHROMIUM, module_page, served_empty_store, wait_for_script
from store_support import store_tables

import tirl_logging
from dashboard.design import new_experiment
from tirl.cli import main

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is not installed "
                                 "(apt-get install -y chromium; CI installs it)")]

CELLS = [(2, 5), (3, 5), (4, 5)]
# Launch names a new experiment after the preset (never the paper preset's own): the store starts empty.
EXPERIMENT = new_experiment("exp1")
# Fixed episodes: each run of the 8x8 maze lasts seconds (~0.25 ms an episode), several of progress.json's
# 1 s publishing intervals, so the test can catch one in flight (2,000 episodes ran in 0.5 s: none published).
EPISODES = 10_000
EPISODES_SHOWN = f"{EPISODES:,}".replace(",", ",?")   # the table may group the digits
SHARED: dict = {}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    try:
        yield from served_empty_store(tmp_path_factory, "launch")
    finally:
        web = SHARED.get("live_web_port")
        if web is not None:   # the live viewer the server started stops with it
            deadline = time.time() + 10
            while _answers(web) and time.time() < deadline:
                time.sleep(0.2)
            assert not _answers(web), "the live Rerun viewer outlived the dashboard"


@pytest.fixture(scope="module")
def page(served):
    yield from module_page({"width": 1400, "height": 1800})


def _answers(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
            return r.status == 200
    except OSError:
        return False


def settle(page, timeout: float = 60.0) -> None:
    wait_for_script(page, timeout, after=300)


def set_number(page, name: str, value: int) -> None:
    box = page.get_by_role("spinbutton", name=name, exact=True)
    box.fill(str(value))
    box.press("Enter")
    settle(page)


# Live's panel is a fragment whose last element is its refresh caption. Read while the fragment redraws,
# the page can hold the new status line before the caption is drawn again (CI saw exactly that once).
DRAWN_WHOLE = r"(?s:.*)refresh \d+ · page run \d+"


def wait_text(page, pattern: str, timeout: float) -> str:
    """The page's text once it matches ``pattern`` (a regular expression)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        text = page.locator("body").inner_text()
        if re.search(pattern, text):
            return text
        page.wait_for_timeout(500)
    raise AssertionError(f"{pattern!r} not on the page after {timeout} s:\n{text[-3000:]}")


def _hold_a_run_in_flight(root: Path, timeout: float = 120) -> int:
    """SIGSTOP the sweep once one of its runs published a trust map; returns its pid (to SIGCONT)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        for path in root.glob(f"{EXPERIMENT}/.tmp-*/progress.json"):
            try:
                doc = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            if doc.get("trust_maps") and doc.get("status") == "running":
                os.kill(doc["pid"], signal.SIGSTOP)
                return doc["pid"]
        time.sleep(0.05)
    raise AssertionError("no run of the sweep published its progress")


def click_cell(page, r: int, c: int) -> None:
    """Click a cell of the editor and wait until the page drew the design that edit made."""
    canvas = page.locator("canvas[data-n]")
    cell, box = int(canvas.get_attribute("data-cell")), canvas.bounding_box()
    revision = canvas.get_attribute("data-revision")
    page.mouse.click(box["x"] + (c + 0.5) * cell, box["y"] + (r + 0.5) * cell)
    deadline = time.time() + 30
    while page.locator("canvas[data-n]").get_attribute("data-revision") == revision and time.time() < deadline:
        page.wait_for_timeout(100)
    settle(page)


def check_and_launch(page, *, seeds: int, seed_start: int, live: bool) -> str:
    set_number(page, "seeds", seeds)
    set_number(page, "first seed", seed_start)
    if live:
        page.get_by_text("stream live to a Rerun viewer").click()
        settle(page)
    page.get_by_role("button", name="Check the grid and estimate").click()
    page.get_by_text(f"--seeds {seeds} --seed-start {seed_start}").wait_for(timeout=120_000)
    settle(page, 120)
    page.screenshot(path=str(ARTIFACTS / f"launch-checked-{seeds}.png"), full_page=True)
    metrics = page.locator('[data-testid="stMetric"]').all_inner_texts()
    assert any(m.startswith("runs in the grid") and m.strip().endswith(str(seeds)) for m in metrics), metrics
    command = page.locator('[data-testid="stCode"]').filter(has_text="tirl sweep --config").first.inner_text().strip()
    assert command.startswith("tirl sweep --config ") and f"--seeds {seeds}" in command
    page.get_by_role("button", name="Launch").click()
    settle(page)
    return command


def test_draw_a_zone_launch_a_sweep_and_watch_it_live(page, served):
    page.goto(f"{served['url']}/launch")
    page.wait_for_selector("canvas[data-n]", timeout=90_000)
    settle(page)
    page.get_by_role("combobox", name="preset").click()
    page.get_by_role("option", name="exp1").click()
    settle(page)
    page.get_by_text("Config fields").click()
    settle(page)
    set_number(page, "size", 8)
    page.get_by_role("tab", name="train").click()
    set_number(page, "max_episodes", EPISODES)
    set_number(page, "episodes", EPISODES)
    assert page.locator("canvas[data-n]").get_attribute("data-n") == "8"
    page.get_by_role("button", name="+ free cells").click()
    settle(page)
    for r, c in CELLS:
        click_cell(page, r, c)
    zone_table = page.locator('[data-testid="stTable"]').inner_text()
    assert re.search(r"expert\s+3\s+\d+ of \d+", zone_table), zone_table
    page.screenshot(path=str(ARTIFACTS / "launch-zone-drawn.png"), full_page=True)

    SHARED["command"] = check_and_launch(page, seeds=4, seed_start=0, live=True)
    saved = shlex.split(SHARED["command"])[3]
    assert Path(saved).is_relative_to(served["root"]) and "kind = \"mask\"" in Path(saved).read_text()
    wait_text(page, r"launch-\S+ · (starting|running)", 60)

    page.get_by_role("link", name="Live", exact=True).click()   # the same session, so the design stays
    text = wait_text(page, r"sweep launch-\S+ · running · \d+ done · \d+ running", 120)
    # Hold the sweep while a run is in flight (SIGSTOP: its process stays alive, so the run stays
    # 'running'), so the page is seen showing that run's trust map so far, then let it go on.
    pid = _hold_a_run_in_flight(served["root"])
    try:
        text = wait_text(page, r"still in flight" + DRAWN_WHOLE, 60)
        assert re.search(rf"{EXPERIMENT}-sp0\.6-s\d-\S+\s+running\s+\d+\s+{EPISODES_SHOWN}", text), text
    finally:
        os.kill(pid, signal.SIGCONT)
    first = re.search(r"refresh (\d+) · page run (\d+)", text)
    link = page.get_by_role("link", name="Open the live Rerun stream")
    href = link.get_attribute("href")
    assert href.startswith("http://127.0.0.1:")
    SHARED["live_web_port"] = int(href.split("http://127.0.0.1:")[1].split("/")[0])
    assert _answers(SHARED["live_web_port"])
    page.screenshot(path=str(ARTIFACTS / "live-running.png"), full_page=True)
    # the caption of a later refresh than the first read's: one drawn whole (a redraw keeps the old
    # caption on screen, stale, until the fragment reaches it; a fast sweep ends within one refresh)
    text = wait_text(page, r"sweep launch-\S+ · complete · 4 done · 0 running · 0 failed · 0 to go"
                     rf"(?s:.*)refresh (?!{first.group(1)} )\d+ · page run \d+", 240)
    last = re.search(r"refresh (\d+) · page run (\d+)", text)
    assert int(last.group(1)) > int(first.group(1)) and last.group(2) == first.group(2) == "1"  # fragments only
    page.screenshot(path=str(ARTIFACTS / "live-complete.png"), full_page=True)

    store = tirl_logging.open_store(served["root"])
    runs = store.runs()
    assert runs.height == 4 and set(runs["status"].to_list()) == {"complete"}
    for rid in runs["run_id"].to_list():
        mask = store.maze(rid)["teachers"][0]["zone_mask"]
        assert sorted(map(tuple, zip(*mask.nonzero()))) == CELLS
        assert quote(store.progress(rid)["live"]["grpc"], safe="") in href     # streamed to that viewer
    assert not page.errors, page.errors


def test_cancel_a_second_sweep_mid_way(page, served):
    page.get_by_role("link", name="Launch", exact=True).click()        # the same session: the same design
    page.wait_for_selector("canvas[data-n]", timeout=60_000)
    settle(page)
    assert page.locator("canvas[data-n]").get_attribute("data-n") == "8"
    check_and_launch(page, seeds=12, seed_start=100, live=False)
    root = served["root"]
    deadline = time.time() + 180
    while time.time() < deadline:   # wait for a run of the second sweep to land
        runs = tirl_logging.open_store(root).runs()
        if runs.filter(pl.col("status") == "complete").height > 4:
            break
        time.sleep(0.3)
    else:
        raise AssertionError("no run of the second sweep completed")
    page.get_by_role("button", name="Cancel").click()
    settle(page)
    wait_text(page, r"launch-\S+ · interrupted · exit 130", 120)
    page.screenshot(path=str(ARTIFACTS / "launch-cancelled.png"), full_page=True)
    runs = tirl_logging.open_store(root).runs()
    assert set(runs["status"].to_list()) <= {"complete", "failed"}
    assert 5 <= runs.height < 16
    assert not list(root.glob("*/.tmp-*")) and not list(root.glob("*/.old-*"))
    page.goto(f"{served['url']}/live")
    wait_text(page, r"sweep launch-\S+ · interrupted · \d+ done · 0 running", 60)


def test_the_cli_command_on_the_page_reproduces_the_launched_runs(served, tmp_path):
    argv = shlex.split(SHARED["command"])
    assert argv[0] == "tirl"
    argv[argv.index("--out") + 1] = str(tmp_path / "again")
    assert main(argv[1:] + ["--quiet"]) == 0
    again = store_tables(tmp_path / "again")
    ids = again["runs"]["run_id"].to_list()
    assert len(ids) == 4
    launched = store_tables(served["root"])
    for table, frame in again.items():
        theirs = launched[table].filter(pl.col("run_id").is_in(ids))
        assert frame.height and frame.equals(theirs), table
