"""Teach end to end in a real Chromium over a real Streamlit server on an empty store: start a
session on an 8x8 maze, teach with key presses (paused single steps, where timing is exact, then a
stretch of play at 20 steps/s), stop, and check the stored run: the pressed instructions and
feedback are the stored ones (and at the steps the timing rules say while paused), the steps table
carries them, and the trust/H the live session reached equal a replay through a plain Session with
the same signals, bit for bit. Then resume it from the store. One browser, one page."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from dashboard_support import ARTIFACTS, CHROMIUM, module_page, served_empty_store, wait_for_script

import tirl_logging
from tirl_core.spec.config import RunConfig, from_dict
from tirl_core.engine.session import Session
from tirl_core.engine.teach_session import fingerprint
from tirl_logging.human_signals import read_signals

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is not installed "
                                 "(apt-get install -y chromium; CI installs it)")]

# The success line after Stop ("Stored run `<id>`: ..."), case-sensitive: the live counter's caption
# says "the stored run's count", which a plain get_by_text("Stored run") also matches.
STORED = re.compile(r"Stored run \S+: \d+ steps")
ARROWS = {"ArrowUp": 0, "ArrowRight": 1, "ArrowDown": 2, "ArrowLeft": 3}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    yield from served_empty_store(tmp_path_factory, "teach")


@pytest.fixture(scope="module")
def page(served):
    yield from module_page({"width": 1500, "height": 1400})


def settle(page, timeout: float = 60.0) -> None:
    wait_for_script(page, timeout, after=200)


def canvas_state(page) -> dict:
    return page.locator(".tirl-teach").first.evaluate(
        "el => ({shown: +el.dataset.shown, queue: +el.dataset.queue, pending: +el.dataset.pending, "
        "inflight: el.dataset.inflight === '1', paused: el.dataset.paused === '1'})")


def wait_idle(page, shown: int | None = None, timeout: float = 60.0) -> dict:
    """Until no request is in flight and no press waits (and the page shows step ``shown``)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        s = canvas_state(page)
        if not s["inflight"] and s["pending"] == 0 and (shown is None or s["shown"] == shown):
            return s
        page.wait_for_timeout(50)
    raise AssertionError(f"the canvas did not settle (want step {shown}): {canvas_state(page)}")


def start_session(page, served, size: int = 8) -> None:
    page.goto(served["url"] + "/teach")
    settle(page)
    box = page.get_by_role("spinbutton", name="maze size", exact=True)
    box.fill(str(size))
    box.press("Enter")
    settle(page)
    page.get_by_role("button", name="Start teaching").click()
    page.locator(".tirl-teach canvas.maze").wait_for(timeout=120_000)
    settle(page)
    page.locator(".tirl-teach canvas.maze").click()       # keys go to the page, not a widget
    wait_idle(page, shown=-1)


def test_teach_with_keys_stop_and_the_store_holds_exactly_that(page, served):
    start_session(page, served)
    pressed = []               # (kind, value, expected step or None while playing)
    # paused: single steps, exact timing. Instruction before the step, feedback on the shown step.
    script = ["ArrowRight", None, "ArrowDown", "ArrowDown", None, "ArrowLeft", None, "ArrowUp", "ArrowRight"]
    feedback = {1: "+", 2: "-", 4: "+", 6: "-", 8: "+"}
    for i, key in enumerate(script):
        if key is not None:
            page.keyboard.press(key)
            pressed.append(("instruction", ARROWS[key], i))
        page.keyboard.press(".")
        wait_idle(page, shown=i)
        if i in feedback:
            page.keyboard.press(feedback[i])
            pressed.append(("feedback", 1 if feedback[i] == "+" else -1, i))
            wait_idle(page, shown=i)
    # the agent followed or ignored: the page says why for each instructed step
    assert any(w in page.locator(".tirl-teach .log").inner_text() for w in ("followed", "ignored"))
    # a stretch of play at 20 steps/s with presses (their steps depend on timing: only their values are checked)
    page.locator(".tirl-teach input.speed").evaluate(
        "el => { el.value = '20'; el.dispatchEvent(new Event('input', {bubbles: true})); }")
    page.keyboard.press(" ")
    for key in ["ArrowDown", "+", "ArrowRight", "-", "ArrowDown"]:
        page.wait_for_timeout(150)
        page.keyboard.press(key)
        pressed.append(("instruction", ARROWS[key], None) if key in ARROWS else ("feedback", 1 if key == "+" else -1, None))
    page.wait_for_timeout(600)
    page.keyboard.press(" ")
    page.screenshot(path=str(ARTIFACTS / "teach-session.png"), full_page=True)
    page.get_by_role("button", name="Stop and store").click()
    page.get_by_text(STORED).wait_for(timeout=120_000)
    settle(page)
    assert not page.errors, page.errors
    assert "counterpart.toml --seeds 10" in page.locator("body").inner_text()    # how to compare yourself
    page.screenshot(path=str(ARTIFACTS / "teach-stored.png"), full_page=True)

    store = tirl_logging.open_store(served["root"])
    runs = store.runs()
    assert runs.height == 1
    run_id = runs["run_id"][0]
    manifest = store.manifest(run_id)
    assert manifest["config"]["teachers"][0]["kind"] == "human"
    rows = read_signals(served["root"], store.run_dir(run_id))
    given = [r for r in rows if r["kind"] != "stop"]
    assert [(r["kind"], r["value"]) for r in given] == [(k, v) for k, v, _ in pressed]
    assert all(r["source"] == "key" and r["pressed_at"] > 1.6e12 for r in given)
    for r, (_, _, step) in zip(given, pressed):
        if step is not None:
            assert r["applied"] and r["step"] == step and r["shown_step"] in (step, step - 1)
    assert rows[-1]["kind"] == "stop"
    steps = store.steps(run_id).collect().sort("global_step")
    instr, fb = steps["instruction_t0"].to_numpy(), steps["feedback_t0"].to_numpy()
    for r in given:
        if r["applied"] and r["kind"] == "instruction":
            assert instr[r["step"]] == r["value"]
        if r["applied"] and r["kind"] == "feedback":
            assert fb[r["step"]] == r["value"]
    applied = {r["step"] for r in given if r["applied"] and r["kind"] == "instruction"}
    assert all(a == -1 for g, a in enumerate(instr) if g not in applied)   # nobody else spoke for the person

    # H / trust: a plain Session driven by the stored signals reaches the live session's tables, bitwise
    cfg = from_dict(RunConfig, manifest["config"])
    plain = Session(cfg, seed=manifest["seed"])
    for g in range(manifest["total_steps"]):
        ins = [r["value"] for r in given if r["kind"] == "instruction" and r["applied"] and r["step"] == g]
        plain.step(instruction={0: ins[-1]} if ins else None)
        for r in given:
            if r["kind"] == "feedback" and r["applied"] and r["step"] == g:
                plain.give_feedback({0: r["value"]})
    live = manifest["teaching"]["fingerprints"]
    assert live["trust"] == fingerprint(plain.trust) and live["h"] == fingerprint(plain.h)
    assert live["v"] == fingerprint(plain.v) and live["policy"] == fingerprint(plain.policy)
    assert not np.allclose(plain.h[0], 0.0)         # the feedback moved H
    served["run_id"] = run_id


def test_resume_the_stopped_session_from_the_store(page, served):
    run_id = served.get("run_id")
    if run_id is None:
        pytest.skip("needs the stored session of the previous test")
    page.goto(served["url"] + "/teach")
    settle(page)
    page.get_by_role("tab", name="Resume a session").click()
    settle(page)
    page.get_by_role("button", name="Resume").click()
    page.locator(".tirl-teach canvas.maze").wait_for(timeout=120_000)
    settle(page)
    page.locator(".tirl-teach canvas.maze").click()
    before = tirl_logging.open_store(served["root"]).manifest(run_id)["total_steps"]
    page.keyboard.press(".")                       # one step (the first of this sitting), no signal
    wait_idle(page, shown=before)
    # leave the page and come back (same browser session): the canvas mounts again and carries on
    page.get_by_role("link", name="Runs", exact=True).click()
    settle(page)
    page.get_by_role("link", name="Teach", exact=True).click()
    page.locator(".tirl-teach canvas.maze").wait_for(timeout=60_000)
    settle(page)
    page.locator(".tirl-teach canvas.maze").click()
    page.keyboard.press("ArrowUp")
    page.keyboard.press(".")
    wait_idle(page, shown=before + 1)
    page.get_by_role("button", name="Stop and store").click()
    page.get_by_text(STORED).wait_for(timeout=120_000)
    store = tirl_logging.open_store(served["root"])
    m = store.manifest(run_id)
    assert m["total_steps"] == before + 2 and m["teaching"]["sittings"] == 2
    rows = read_signals(served["root"], store.run_dir(run_id))
    last = [r for r in rows if r["sitting"] == 1]
    assert [(r["kind"], r["value"], r["step"]) for r in last] == [("instruction", 0, before + 1),
                                                                  ("stop", 0, before + 1)]
    assert last[0]["shown_step"] == before          # the page came back showing where the engine was


def test_run_the_simulated_counterparts_from_the_page(page, served):
    """After Stop: the counterparts at the person's measured sparsity, launched from the page, land in
    the same experiment beside the human run (what Compare then groups by teachers.0.kind)."""
    run_id = served.get("run_id")
    if run_id is None:
        pytest.skip("needs the stored session of the first test")
    text = page.locator("body").inner_text()
    if "Run the simulated counterparts now" not in text:      # the page after the resume test's Stop
        page.get_by_text(STORED).wait_for(timeout=60_000)
    box = page.get_by_role("spinbutton", name="seeds", exact=True)
    box.fill("2")
    box.press("Enter")
    settle(page)
    page.get_by_role("button", name="Run the simulated counterparts now").click()
    page.get_by_text("counterpart runs").wait_for(timeout=60_000)
    deadline = time.time() + 180
    while time.time() < deadline:
        runs = tirl_logging.open_store(served["root"]).runs()
        done = runs.filter(runs["status"] == "complete")
        if done.height >= 3:
            break
        time.sleep(1)
    kinds = sorted(done["teachers.0.kind"].to_list())
    assert kinds == ["human", "simulated", "simulated"]
    assert done["sparsity"].n_unique() == 1 and done["experiment"].n_unique() == 1


def test_a_reloaded_page_reconnects_to_its_session_in_flight(page, served):
    start_session(page, served)
    page.keyboard.press("ArrowRight")
    page.keyboard.press(".")
    wait_idle(page, shown=0)
    page.reload()
    settle(page)
    page.get_by_role("button", name="Reconnect").click()
    page.locator(".tirl-teach canvas.maze").wait_for(timeout=60_000)
    settle(page)
    page.locator(".tirl-teach canvas.maze").click()
    page.keyboard.press(".")
    wait_idle(page, shown=1)
    page.keyboard.press("-")
    wait_idle(page, shown=1)
    page.get_by_role("button", name="Stop and store").click()
    page.get_by_text(STORED).wait_for(timeout=120_000)
    store = tirl_logging.open_store(served["root"])
    runs = store.runs()
    humans = runs.filter(runs["teachers.0.kind"] == "human")["run_id"].to_list()
    newest = [r for r in humans if r != served.get("run_id")]
    assert len(newest) == 1
    rows = read_signals(served["root"], store.run_dir(newest[0]))
    assert [(r["kind"], r["value"], r["step"], r["shown_step"]) for r in rows] == [
        ("instruction", 1, 0, -1), ("feedback", -1, 1, 1), ("stop", 0, 1, -1)]
