"""The dashboard's parts outside a page: the trust player's encoding, the data layer's guards, the
Rerun viewer process (real recordings from the small store)."""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import sys

import numpy as np
import polars as pl
import pytest
from dashboard_support import damage_pages

import tirl_logging

from dashboard import data
from dashboard.components import trust_frames as tf
from dashboard.components import trust_player as tp
from tirl_core.spec.records import NO_TRUST_CODE, TRUST_CODE_MAX, trust_codes, trust_of_codes
from tirl_report import metrics as report_metrics


# ----------------------------------------------------------------------------- trust player encoding

def test_trust_codes_quantise_to_one_byte_and_mark_no_value():
    codes = trust_codes(np.array([0.0, 0.5, 1.0, np.nan, -3.0, 7.0, np.inf]))
    assert codes.dtype == np.uint8
    assert codes.tolist() == [0, 127, TRUST_CODE_MAX, NO_TRUST_CODE, 0, TRUST_CODE_MAX, NO_TRUST_CODE]
    back = trust_of_codes(codes)
    assert np.isnan(back[[3, 6]]).all() and back[[0, 1, 2]].tolist() == pytest.approx([0.0, 127 / 254, 1.0])


def test_the_pages_draw_the_codes_they_are_given():
    """The trust player and the Teach canvas read the codes from their payload, never a literal."""
    from dashboard.components import teach_canvas
    payload = tp.player_payload([])
    assert payload["codes"] == {"max": TRUST_CODE_MAX, "none": NO_TRUST_CODE}
    player_js = tp.player_html(payload).split("</script>", 1)[1]     # the page after its payload
    for js in (player_js, teach_canvas.JS):
        assert "codes.max" in js and "codes.none" in js
        assert not re.search(r"\b25[45]\b", js.replace("+ 3] = 255", "")), "a trust code (or alpha aside) as a literal"


def test_frame_indices_keep_everything_or_the_swap_at_full_resolution():
    eps = np.arange(240)
    assert tf.frame_indices(eps, [120]).tolist() == list(range(240))
    long = np.arange(3000)
    keep = tf.frame_indices(long, [1500], max_frames=300)
    assert len(keep) <= 300 and keep[0] == 0 and keep[-1] == 2999
    assert set(range(1495, 1515)) <= set(keep.tolist())


def test_visited_cells_are_distinct_per_episode_with_the_last_visit_value():
    ep = np.array([0, 0, 0, 1, 1, 2])
    state = np.array([5, 6, 5, 7, 7, 1])
    trust = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    offsets, cells, values = tf.visited_cells(ep, state, trust, np.array([0, 2]))   # episode 1 not sent
    assert offsets.tolist() == [0, 2, 3]
    assert sorted(zip(cells[:2].tolist(), values[:2].tolist())) == [(5, 0.3), (6, 0.2)]
    assert cells[2:].tolist() == [1] and values[2:].tolist() == [0.6]


def _panel(title: str = "run · teacher") -> tp.PlayerPanel:
    walls = np.zeros((4, 4), bool)
    walls[1, 1:3] = True
    maps = np.linspace(0, 1, 3)[:, None, None] * np.ones((3, 4, 4))
    return tp.PlayerPanel(title, walls, np.arange(3), maps, path=[(0, 0), (0, 3), (3, 3)], start=(0, 0), goal=(3, 3),
                          zones=[[{"kind": "square", "row": 2, "col": 0, "edge": 2}]], teacher_names=["t"],
                          swaps=[1], phases=[(0, "correct everywhere", False), (1, "zone: wrong in 25 % of states", True)],
                          series={"trust in zone": (np.arange(3), np.array([1.0, np.nan, 0.2]))},
                          trajectory=(np.array([0, 1, 2]), np.array([0, 3, 15]), np.array([1.0, 0.5, 0.0])))


def test_player_payload_has_frames_geometry_and_series():
    payload = tp.player_payload([_panel()], start_episode=1)
    p = payload["panels"][0]
    frames = np.frombuffer(__import__("base64").b64decode(p["frames"]), np.uint8)
    assert frames.size == 3 * 16 and frames[:16].max() == 0 and frames[-16:].min() == 254
    assert p["zones"] == [{"x0": 0, "y0": 2, "x1": 2, "y1": 4, "color": "#ff7f0e", "own": True, "label": "t"}]
    assert p["swaps"] == [1]
    assert p["phases"] == [[0, "correct everywhere", False], [1, "zone: wrong in 25 % of states", True]]
    assert p["series"]["trust in zone"]["values"] == [1.0, None, 0.2]
    # no zone mask given: one visited-cells mean over the whole maze, from the maps and first visits
    assert p["series"]["trust (visited cells)"]["values"] == [0.0, 0.5, 1.0]
    assert p["trajectory"]["offsets"] == [0, 1, 2, 3]
    first = np.frombuffer(__import__("base64").b64decode(p["first_visit"]), np.int32)
    assert first[0] == 0 and first[3] == 1 and first[15] == 2 and first[5] == report_metrics.NEVER
    assert payload["start_episode"] == 1 and tp.player_height(payload) > p["n"] * p["cell"]


def test_player_html_keeps_store_strings_out_of_the_markup():
    evil = 'x</script><script>window.pwned=1</script><img src=x onerror=alert(1)>'
    html = tp.player_html(tp.player_payload([_panel(evil)]))
    assert "</script><script>window.pwned" not in html
    start = html.index('type="application/json">') + len('type="application/json">')
    payload = json.loads(html[start:html.index("</script>", start)].replace("<\\/", "</"))
    assert payload["panels"][0]["title"] == evil          # intact, and only ever shown via textContent
    assert "innerHTML = pp" not in html and "title.textContent = pp.title" in html


# ----------------------------------------------------------------------------- data helpers

def test_store_root_from_argv_then_env_then_default(monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "argv", ["app.py", "--runs", str(tmp_path / "a")])
    monkeypatch.setenv(data.RUNS_ENV, str(tmp_path / "b"))
    assert data.store_root() == (tmp_path / "a").resolve()
    monkeypatch.setattr(sys, "argv", ["app.py"])
    assert data.store_root() == (tmp_path / "b").resolve()
    monkeypatch.delenv(data.RUNS_ENV)
    assert data.store_root() == (data.Path.cwd() / "runs").resolve()


def test_schedule_helpers_read_the_maze_document():
    n = 5
    mask = np.eye(n, dtype=bool)
    doc = {"walls": np.zeros((n, n), bool), "teachers": [
        {"name": "sq", "zones": [{"kind": "square", "row": 0, "col": 0, "edge": 2}], "zone_mask": mask, "schedule": []},
        {"name": "diag", "zones": [{"kind": "diagonal", "width": 1, "offset": 0}], "zone_mask": mask,
         "schedule": [{"start_episode": 0, "behaviour": "expert"}, {"start_episode": 30, "behaviour": "erroneous"}]}]}
    assert data.swap_episodes(doc) == [30] and data.swap_episodes(doc, 0) == []
    assert np.array_equal(report_metrics.zone_of(doc, 1), mask)


def test_episodes_read_survives_a_corrupt_file(small_store, tmp_path):
    root = tmp_path / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    ids = tuple(sorted(small_store.complete))
    damage_pages(root, ids[0], "episodes")  # a whole footer: the run is listed complete, its rows unreadable
    k = data.key(root)
    frame, bad = data.episodes(k, ids, ("length",))
    assert list(bad) == [ids[0]] and "parquet" in bad[ids[0]].lower()
    assert set(frame["run_id"].unique()) == set(ids[1:])
    assert frame.columns[:3] == ["run_id", "episode", "length"]


def test_known_run_rejects_anything_the_store_does_not_list(store_root, small_store):
    k = data.key(store_root)
    some = next(iter(small_store.complete))
    assert data.known_run(k, some) == some
    for bad in ("../../etc/passwd", "/etc/passwd", some + "/../x", "", None, 3):
        assert data.known_run(k, bad) is None


def test_signature_changes_when_a_run_is_added(small_store, tmp_path):
    root = tmp_path / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    before = data.store_signature(root)
    assert data.store_signature(root) == before   # stable while nothing changes
    victim = next(root.glob("exp1/*/run.json"))
    shutil.copytree(victim.parent, victim.parent.with_name(victim.parent.name + "-copy"))
    assert data.store_signature(root) != before


# ----------------------------------------------------------------------------- Rerun viewer process

def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.3)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.mark.skipif(__import__("dashboard.rerun_viewer", fromlist=["x"]).rerun_executable() is None,
                    reason="the rerun command is not installed")
def test_rerun_viewer_is_reused_switched_and_stopped(small_store):
    from dashboard.rerun_viewer import RerunViewer
    import tirl_logging
    store = tirl_logging.open_store(small_store.root)
    first, second = (store.recording_path(r) for r in small_store.by_preset["exp2"][:2])
    assert first is not None and second is not None
    viewer = RerunViewer()
    try:
        a = viewer.serve(first)
        assert _listening(a.web_port) and _listening(a.grpc_port)
        assert a.url.startswith(f"http://127.0.0.1:{a.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{a.grpc_port}")
        assert viewer.serve(first).pid == a.pid                  # same file: the same process
        b = viewer.serve(second)
        assert b.pid != a.pid and not _alive_soon(a.pid)         # another file: the old one is stopped
        assert viewer.served == b
    finally:
        viewer.stop()
    assert viewer.served is None and not _alive_soon(b.pid) and not _listening(b.web_port)


def _alive_soon(pid: int, wait_s: float = 3.0) -> bool:
    import time
    deadline = time.time() + wait_s
    while time.time() < deadline:
        if not _alive(pid):
            return False
        time.sleep(0.05)
    return _alive(pid)


def test_runs_table_adds_the_variant_label(store_root, small_store):
    runs = data.runs_table(data.key(store_root))
    assert "variant" in runs.columns and runs.columns[:4] == ["run_id", "experiment", "status", "variant"]
    labels = dict(runs.select("run_id", "variant").iter_rows())
    assert all(labels[r] == "paper" for r in small_store.by_preset["exp2"])
    assert all(labels[r] == "no-teacher" for r in small_store.by_preset["none"])
    assert runs.filter(pl.col("status") == "running")["run_id"].to_list() == [small_store.running_id]


def test_the_dashboards_store_lists_the_folders_once_for_every_reader(small_store, monkeypatch):
    """A page's store lives for one signature: runs(), a many-run read and a run's own entry share
    one listing (each read listed the store again: ~0.2 s a call over 100,000 runs)."""
    listings = []
    original = tirl_logging.Store._list
    monkeypatch.setattr(tirl_logging.Store, "_list", lambda self: listings.append(1) or original(self))
    store = data._SnapshotStore(small_store.root)
    ids = store.runs(status="complete")["run_id"].to_list()[:3]
    assert store.episodes(ids).collect().height > 0
    assert store.manifest(ids[0])["run_id"] == ids[0]
    store.recording_path(ids[1])
    assert len(listings) == 1
