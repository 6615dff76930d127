"""Hostile stores (issue 18): one bad file never breaks, hangs or leaks the store; every error is one line.

The hostile store (``hostile_support``) holds every case the issue found: manifests nested 100 000
deep, FIFOs, symlinks to /dev/zero, wrong types, impostor copies of a genuine run, symlinked tables,
maze documents and folders, a goal outside the grid, hostile text in errors and teacher names, a
diverged run. The CLI listing, a sweep, ``tirl reproduce`` and every dashboard view (AppTest and a
real Streamlit server in Chromium) are run over it: each must keep working, list each bad run with
its status and reason, never read outside the store (the canary folder beside it), never hang
(every call has a timeout) and never show an exception box.
"""

from __future__ import annotations

import json
import shutil
import re
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest
from hostile_support import (EVIL_TEACHER, OUTSIDE_CANARY, VICTIM_DAMAGE, VICTIM_SEED0, VICTIM_SETS,
                             build_hostile_store, process_alive)

import tirl_logging
from tirl_logging import StoreError

REPO = Path(__file__).resolve().parent.parent
APP = REPO / "dashboard" / "app.py"
VIEWS = ("overview", "runs", "compare", "trust", "teachers", "query", "replay", "report", "teach")
ENV = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}


def tirl(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """``tirl ARGV`` in a fresh process; a hang is a test failure, not a stuck suite."""
    return subprocess.run([sys.executable, "-m", "tirl", *map(str, argv)], capture_output=True, text=True,
                          env=ENV, timeout=timeout, cwd=REPO)


def one_error_line(proc: subprocess.CompletedProcess, *words: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0, proc
    assert len(lines) == 1 and lines[0].startswith("tirl: error:"), proc.stderr
    assert "Traceback" not in proc.stderr and "\x1b[" not in proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def outside_snapshot(outside: Path) -> dict:
    return {str(p.relative_to(outside)): (p.read_bytes() if p.is_file() and not p.is_symlink() else p.is_dir())
            for p in sorted(outside.rglob("*")) if not p.is_fifo()}


@pytest.fixture(scope="module")
def hostile(small_store, tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("hostile")
    info = build_hostile_store(small_store, base / "runs", base / "outside")
    return {**info, "root": base / "runs", "small": small_store, "before": outside_snapshot(info["outside"])}


@pytest.fixture
def fresh_hostile(small_store, tmp_path) -> dict:
    """A hostile store of its own, for the tests that write into it."""
    info = build_hostile_store(small_store, tmp_path / "runs", tmp_path / "outside")
    return {**info, "root": tmp_path / "runs", "small": small_store, "before": outside_snapshot(info["outside"])}


def listed(root: Path) -> dict[tuple[str, str], dict]:
    runs = tirl_logging.open_store(root).runs()
    return {(r["experiment"], r["run_id"]): r for r in runs.iter_rows(named=True)}


# ----------------------------------------------------------------------------- the listing and the store API

def test_cli_listing_names_every_bad_run_and_its_reason(hostile):
    proc = tirl("runs", "--out", hostile["root"])
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stdout.splitlines()
    for case in hostile["cases"]:
        folder = case.folder.split("/")[1]
        line = next((x for x in lines if x.startswith(f"  {case.status} {folder}: ")), None)
        assert line is not None and case.reason in line, (case, line)
    assert max(map(len, lines)) < 1000, "a store string reached the listing uncapped"
    assert "\x1b" not in proc.stdout, "a folder name's escape codes reached the terminal"
    assert OUTSIDE_CANARY not in proc.stdout + proc.stderr


def test_store_api_lists_bad_runs_and_serves_only_genuine_ones(hostile):
    store = tirl_logging.open_store(hostile["root"])
    by_folder = listed(hostile["root"])
    for case in hostile["cases"]:
        row = by_folder[tuple(case.folder.split("/"))]
        assert row["status"] == case.status and case.reason in row["error"], (case, row["status"], row["error"])
        assert len(row["error"]) <= 500 and "\n" not in row["error"]
    runs = store.runs()
    complete = set(runs.filter(pl.col("status") == "complete")["run_id"])
    assert complete == set(hostile["small"].complete) | {hostile["evil"], hostile["diverged"]}
    episodes = store.episodes().collect()
    assert set(episodes["run_id"].unique()) == complete
    assert episodes.group_by("run_id", "episode").len()["len"].max() == 1, "an impostor's rows were served"
    for name in ("0shadow", "0shadow2", *hostile["victims"][:20]):
        for read in (store.episodes, store.steps, store.maze, store.recording_path):
            with pytest.raises(StoreError) as err:
                read(name)
            assert "\n" not in str(err.value) and OUTSIDE_CANARY not in str(err.value)
        assert not store.is_complete(name, "exp3" if name.startswith("0shadow") else "exp1")
    assert store.maze(hostile["genuine"])["goal"] == (11, 11)
    assert outside_snapshot(hostile["outside"]) == hostile["before"]


@pytest.fixture(scope="module")
def hostile_listing(hostile) -> dict:
    """The store API's listing of the hostile store, read once for the per-case tests."""
    return listed(hostile["root"])


@pytest.mark.parametrize("case_index", range(len(VICTIM_DAMAGE)), ids=[d[0][:60] for d in VICTIM_DAMAGE])
def test_each_damaged_run_is_refused_in_one_line_and_the_others_still_read(hostile, hostile_listing, case_index):
    """One input each (issue 29: the damaged tables, truncated, foreign, retyped, recounted): the
    run is listed with its status and a one-line reason, none of its rows is a result, and every
    genuine run is still complete and readable."""
    case = hostile["cases"][case_index]
    experiment, folder = case.folder.split("/")
    row = hostile_listing[(experiment, folder)]
    assert row["status"] == case.status and case.reason in row["error"], (case, row["error"])
    assert "\n" not in row["error"] and len(row["error"]) <= 500
    store = tirl_logging.open_store(hostile["root"])
    with pytest.raises(StoreError) as err:
        store.episodes(folder).collect()
    assert "\n" not in str(err.value)
    complete = {r for (_, r), v in hostile_listing.items() if v["status"] == "complete"}
    assert set(hostile["small"].complete) <= complete and folder not in complete
    assert store.episodes(hostile["genuine"]).collect().height > 0


@pytest.mark.parametrize("view", ["runs", "episodes", "steps", "maps"])
def test_tirl_query_over_the_hostile_store_counts_only_the_genuine_runs(hostile, hostile_listing, view):
    complete = {r for (_, r), v in hostile_listing.items() if v["status"] == "complete"}
    proc = tirl("query", f"select count(distinct run_id) as n from {view}", "--out", hostile["root"],
                "--format", "csv")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    n = int(proc.stdout.strip().splitlines()[-1])
    assert n >= len(complete) if view == "runs" else n == len(complete), (view, n)
    assert OUTSIDE_CANARY not in proc.stdout


def test_tirl_open_refuses_the_impostor(hostile):
    one_error_line(tirl("open", "0shadow2", "--out", hostile["root"], "--print-only"), "0shadow2", "rows of run")
    proc = tirl("open", hostile["genuine"], "--out", hostile["root"], "--print-only")
    assert proc.returncode == 0 and hostile["genuine"] in proc.stdout


def test_the_writer_refuses_a_symlinked_experiment_folder(hostile):
    run = ["--preset", "exp1", "--set", "maze.size=12", "--set", "train.episodes=1", "--set", "experiment='exp9'",
           "--out", hostile["root"], "--no-rerun", "--quiet"]
    one_error_line(tirl("run", *run), "exp9 is a symlink")
    one_error_line(tirl("sweep", "--preset", "exp1", "--set", "maze.size=12", "--set", "train.episodes=1", "--set",
                        "experiment=exp9", "--seeds", "1", "--no-rerun", "--quiet", "--out", hostile["root"]),
                   "exp9 is a symlink")
    assert outside_snapshot(hostile["outside"]) == hostile["before"], "something was written outside the store"


def test_a_sweep_refuses_a_symlinked_lock_folder(tmp_path):
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "runs").mkdir()
    os.symlink(tmp_path / "elsewhere", tmp_path / "runs" / ".locks")
    one_error_line(tirl("sweep", "--preset", "exp1", "--set", "maze.size=12", "--set", "train.episodes=1", "--seeds", "1",
                        "--no-rerun", "--quiet", "--out", tmp_path / "runs"), ".locks is a symlink")
    assert not any((tmp_path / "elsewhere").iterdir())


# ----------------------------------------------------------------------------- sweep and reproduce

def test_damage_to_a_catalogued_run_is_found_by_the_reader_that_uses_it(fresh_hostile):
    """Every victim damaged after its writer catalogued it (a file rewritten in place, replaced by a
    symlink or a FIFO, grown), read first: the read finds that the folder's stamp is no longer its
    row's, checks the run again and refuses it (one line, the case's reason), and every later listing
    lists it with its status and reason."""
    root = fresh_hostile["root"]
    victims = fresh_hostile["cases"][:len(VICTIM_DAMAGE)]
    store = tirl_logging.open_store(root)
    for case in victims:
        with pytest.raises(StoreError) as err:
            store.episodes(case.folder.split("/")[1])
        assert "\n" not in str(err.value) and case.reason in str(err.value), (case, str(err.value))
    after = listed(root)
    for case in victims:
        row = after[("exp1", case.folder.split("/")[1])]
        assert row["status"] == case.status and case.reason in row["error"] and "\n" not in row["error"], (case, row)


def test_a_sweep_redoes_the_damaged_runs_and_leaves_the_rest(fresh_hostile):
    n = len(VICTIM_DAMAGE)
    grid = ["--preset", "exp1", "--seeds", n, "--seed-start", VICTIM_SEED0, *sum((["--set", s] for s in VICTIM_SETS), []),
            "--no-rerun", "--jobs", "1", "--quiet", "--out", fresh_hostile["root"]]
    proc = tirl("sweep", *grid, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f"{n} runs in grid, 0 already complete, {n} run (0 failed" in proc.stdout
    after = listed(fresh_hostile["root"])
    assert all(after[("exp1", v)]["status"] == "complete" for v in fresh_hostile["victims"])
    for case in fresh_hostile["cases"][n:]:   # the copies and symlinks are no grid point: listed as before
        assert after[tuple(case.folder.split("/"))]["status"] == case.status
    assert outside_snapshot(fresh_hostile["outside"]) == fresh_hostile["before"]
    proc = tirl("sweep", *grid, timeout=300)
    assert f"{n} runs in grid, {n} already complete, 0 run" in proc.stdout


@pytest.mark.slow
def test_reproduce_skips_the_odd_runs_and_lists_them(fresh_hostile, quick_reproduction):
    root = fresh_hostile["root"]
    # The quick grid's runs copied in (made once per session), with the trajectories its shared runs
    # read: this reproduce runs none (the sweep tests run runs among odd folders) and writes its
    # report over the whole store.
    for folder in quick_reproduction.root.iterdir():
        if folder.is_dir() and folder.name not in (".sweeps", ".catalog", quick_reproduction.report_dir.name):
            shutil.copytree(folder, root / folder.name, dirs_exist_ok=True)
    ours = [root / p.relative_to(quick_reproduction.root) for p in quick_reproduction.root.glob("*/*/run.json")]
    before = {p: p.stat().st_mtime_ns for p in ours}
    proc = tirl(*quick_reproduction.argv, "--out", root, timeout=900)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert {p: p.stat().st_mtime_ns for p in ours} == before, "a copied run was run again"
    text = (root / "report" / "report.md").read_text()
    from tirl_report.markdown import LEFT_OUT_SHOWN
    left_out = text[text.index("**Runs left out or flagged.**"):]
    runs = tirl_logging.open_store(root).runs()
    odd_ids = set(runs.filter((pl.col("status") != "complete") | (pl.col("outcome") == "diverged"))["run_id"])
    for case in fresh_hostile["cases"]:      # every case is left out, never a result
        assert case.folder.split("/")[1] in odd_ids, case
    assert fresh_hostile["diverged"] in odd_ids
    # the report's table: its own count of left-out folders, the first LEFT_OUT_SHOWN of them, the rest counted
    listed = int(re.search(r"\*\*Runs left out or flagged\.\*\* (\d+) run folder", left_out).group(1))
    assert abs(listed - len(odd_ids)) <= 1          # a stale run may settle between its listing and ours
    table = left_out[:left_out.index("\n\n", left_out.index("| run folder |"))]
    assert table.count("\n| ") - 1 == min(listed, LEFT_OUT_SHOWN)      # rows below the header's separator
    if listed > LEFT_OUT_SHOWN:
        assert f"… and {listed - LEFT_OUT_SHOWN} more (`tirl runs` lists them all)" in left_out
    assert OUTSIDE_CANARY not in text and "![t](" not in text and "<!--" not in text
    assert outside_snapshot(fresh_hostile["outside"]) == fresh_hostile["before"]


# ----------------------------------------------------------------------------- dashboard views (AppTest)

def app(root: Path, view: str, monkeypatch, query: dict | None = None):
    from test_dashboard_views import open_view
    return open_view(root, view, monkeypatch, query=query, timeout=120)


def page_text(at) -> str:
    parts = [str(e.value) for kind in ("markdown", "caption", "error", "warning", "info", "title", "subheader")
             for e in getattr(at, kind)]
    parts += [f.value.to_csv() for f in at.dataframe]
    parts += [f.proto.srcdoc for f in at.get("iframe")]
    return "\n".join(parts)


@pytest.mark.parametrize("view", VIEWS)
def test_every_view_survives_the_hostile_store(hostile, view, monkeypatch):
    query = {"trust": {"run": hostile["evil"]}, "teachers": {"run": hostile["victims"][15]}}.get(view)
    at = app(hostile["root"], view, monkeypatch, query)
    text = page_text(at)
    assert OUTSIDE_CANARY not in text and "root:x:0:0" not in text
    markdown = " ".join(str(e.value) for kind in ("markdown", "caption", "error", "warning", "info")
                        for e in getattr(at, kind))
    assert "![t](" not in markdown and "<!--" not in markdown, "store text reached markdown unescaped"
    if view == "runs":
        problems = next(f.value for f in at.dataframe if "reason" in f.value.columns)
        reasons = dict(zip(problems["run_id"], problems["reason"]))
        for case in hostile["cases"]:
            assert case.reason in reasons[case.folder.split("/")[1]], case
        assert all(len(r) <= 500 for r in reasons.values())
    if view == "trust":
        html = next(f.proto.srcdoc for f in at.get("iframe") if f.proto.srcdoc)
        assert "<!--<script>" not in html and "\\u003c!--\\u003cscript\\u003e" in html
        start = html.index('type="application/json">') + len('type="application/json">')
        payload = json.loads(html[start:html.index("</script>", start)])
        assert EVIL_TEACHER in payload["panels"][0]["title"]
    if view == "report":
        assert "is a symlink" in " ".join(str(e.value) for e in at.error)


# ----------------------------------------------------------------------------- one real browser pass

@pytest.mark.browser
def test_chromium_pass_over_the_hostile_store(hostile, tmp_path):
    from dashboard_support import CHROMIUM, CHROMIUM_ARGS, free_port, start_server, stop_server, wait_for_script
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is not installed")
    from playwright.sync_api import sync_playwright
    port = free_port()
    proc = start_server(hostile["root"], port, tmp_path / "streamlit.log")
    external: list[str] = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 1600})

            def route(r):
                if r.request.url.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:", "about:")):
                    return r.continue_()
                external.append(r.request.url)
                return r.abort()
            page.route("**/*", route)
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            for path in ("", "runs", "compare", f"trust?run={hostile['evil']}", "teachers", "query", "replay", "report"):
                page.goto(f"http://127.0.0.1:{port}/{path}")
                page.wait_for_selector('[data-testid="stMain"]', timeout=60_000)
                wait_for_script(page, 60, after=500)      # and no exception shown
                if path == "runs":
                    page.get_by_text("not complete or not plain results").click()
                    page.wait_for_timeout(800)
                if path.startswith("trust"):
                    frame = page.wait_for_selector('iframe[title="trust map animation over episodes"]',
                                                   timeout=60_000).content_frame()
                    frame.wait_for_function("window.tirlPlayer && window.tirlPlayer.framesDrawn > 0", timeout=30_000)
                    assert EVIL_TEACHER in frame.inner_text("body")      # shown as text, the page intact
                assert OUTSIDE_CANARY not in page.inner_text("body")
            browser.close()
    finally:
        stop_server(proc)
    assert not [u for u in external if "203.0.113.9" in u], external
    assert not errors, errors


# ----------------------------------------------------------------------------- the writer's own failures

def test_a_diverged_run_ends_with_outcome_diverged(tmp_path):
    proc = tirl("run", "--preset", "exp3", "--set", "maze.size=12", "--set", "reading.replay_apply=batch",
                "--set", "train.max_episodes=150", "--seed", "1", "--no-rerun", "--out", tmp_path)
    assert proc.returncode == 0 and "status     diverged" in proc.stdout, proc
    assert "Warning" not in proc.stderr, proc.stderr     # no numpy overflow warning instead of an outcome
    [manifest] = [json.loads(p.read_text()) for p in tmp_path.glob("exp3/*/run.json")]
    assert manifest["outcome"] == "diverged" and manifest["converged"] is False and manifest["episodes"] < 150
    assert "is not finite after episode" in manifest["diverged"]
    assert "diverged" in tirl("runs", "--out", tmp_path).stdout


def _mount_tmpfs(where: Path, size: str) -> bool:
    if os.geteuid() != 0:
        return False
    where.mkdir()
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True).returncode == 0


# Sizes under what each run writes (the recording alone is ~370 kB, which a 400k tmpfs now holds).
@pytest.mark.parametrize("writers, size", [([], "400k"), (["--no-parquet"], "100k")], ids=["parquet+rerun", "rerun only"])
def test_a_full_disk_is_one_line_and_leaves_only_a_failed_manifest(tmp_path, writers, size):
    disk = tmp_path / "disk"
    if not _mount_tmpfs(disk, size):
        pytest.skip("needs root and tmpfs to make a small full disk")
    try:
        proc = tirl("run", "--preset", "exp3", "--set", "maze.size=12", "--set", "teachers.0.zones.0.edge=4",
                    "--out", disk / "runs", "--quiet", *writers)
        one_error_line(proc, "no space left on device", "its files were removed")
        files = sorted(p.relative_to(disk) for p in disk.rglob("*") if p.is_file() and ".catalog" not in p.parts)
        assert len(files) == 1 and files[0].name == "run.json", files       # the attempt is gone, disk free again
        # the catalog's delta for the failed run is at most one small file (or none, when the disk had no room)
        assert len(list(disk.rglob(".catalog/delta-*.parquet"))) <= 1
        manifest = json.loads((disk / files[0]).read_text())
        assert manifest["status"] == "failed" and "no space left on device" in manifest["error"]
        row = tirl_logging.open_store(disk / "runs").runs().row(0, named=True)
        assert row["status"] == "failed"
    finally:
        if subprocess.run(["umount", str(disk)], capture_output=True).returncode:
            subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_maze_export_that_fails_leaves_no_tmp(tmp_path):
    (tmp_path / "maze.txt").mkdir()       # the target is a folder: the rename fails
    one_error_line(tirl("maze", "export", tmp_path / "maze.txt", "--preset", "exp1", "--set", "maze.size=12"))
    assert [p.name for p in tmp_path.iterdir()] == ["maze.txt"]


def test_the_rerun_viewer_dies_with_a_killed_server(small_store, tmp_path):
    from tirl_logging.viewer import rerun_executable
    if rerun_executable() is None:
        pytest.skip("no rerun viewer installed")
    rrd = next(small_store.root.glob("exp2/*/recording.rrd"))
    script = tmp_path / "server.py"
    # Like the dashboard: the viewer is asked for from a short-lived thread (a Streamlit script run).
    script.write_text(f"""import sys, threading, time
sys.path.insert(0, {str(REPO)!r})
from pathlib import Path
from dashboard.rerun_viewer import VIEWER
out = {{}}
t = threading.Thread(target=lambda: out.update(s=VIEWER.serve(Path({str(rrd)!r}))))
t.start(); t.join()
print(out["s"].pid, flush=True)
time.sleep(600)
""")
    server = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        viewer = int(server.stdout.readline())
        time.sleep(1.0)
        assert process_alive(viewer), "the viewer died with the thread that started it"
        server.send_signal(signal.SIGKILL)     # no atexit: only the parent-death signal can stop it
        server.wait(10)
        deadline = time.time() + 20
        while time.time() < deadline and process_alive(viewer):
            time.sleep(0.1)
        assert not process_alive(viewer), "the Rerun viewer outlived its killed server"
    finally:
        if server.poll() is None:
            server.kill()


