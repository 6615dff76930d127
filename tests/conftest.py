"""Session fixtures shared by the logging and dashboard tests.

``small_store`` builds, once per session, a real run store on 12x12 mazes: exp1-exp4 with seeds 0
and 1 at sparsity 0.6, exp2 at sparsity 0.3 (seed 0), the no-teacher baseline (seed 0), one run
that failed mid-way and one whose writer is still "running" (this process, so it stays alive).
Every complete run is also kept in a MemorySink, for round-trip tests. ``store_root`` is its path.

``quick_reproduction`` runs ``tirl reproduce --quick`` on a 20x20 maze once per session (the
session's longest build): the report's tests read it, the hostile round copies its runs.

``make test`` runs the suite on two pytest-xdist workers, one module per worker at a time (its
module fixtures, its browser and its server are built once), a session fixture once per worker,
except ``ONE_WORKER_FIXTURES``: the tests using one of those run on one worker, whatever their module.
The longest groups (``LONG_GROUPS``) are handed out first.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest

from tirl_core.spec.config import load_config
from tirl_core.engine.runner import MemorySink, MultiSink, run, run_id_for

# Session fixtures too costly to build on both xdist workers: the tests that use one share a worker.
ONE_WORKER_FIXTURES = ("quick_reproduction",)
SMALL_MAZE = ["maze.size=12"]
# The presets' 10x10 zones would cover most of a 12x12 maze.
SMALL_ZONES = {"exp2": ["teachers.0.zones.0.edge=4"], "exp3": ["teachers.0.zones.0.edge=4"],
               "exp4": ["teachers.0.zones.0.edge=4", "teachers.1.zones.0.edge=4"]}


def small_config(preset: str, seed: int = 0, sparsity: float | None = None, sets: list[str] | tuple = ()):
    """A preset on a 12x12 maze (zones shrunk to 4x4)."""
    return load_config(preset, sets=SMALL_MAZE + SMALL_ZONES.get(preset, []) + list(sets),
                       sparsity=sparsity, seed=seed)


class StopHere(Exception):
    """Raised by the tests to stop a run mid-way."""


class _Abandon:
    """Forwards to a sink but never ends it, as if the process had died after a few episodes."""

    def __init__(self, sink, episodes: int) -> None:
        self.sink, self.episodes = sink, episodes

    def start(self, meta):
        self.sink.start(meta)

    def chunk(self, columns):
        self.sink.chunk(columns)

    def episode(self, summary):
        self.sink.episode(summary)
        if summary.episode + 1 >= self.episodes:
            raise StopHere("abandoned on purpose")

    def end(self, status, info):
        pass


@dataclasses.dataclass
class SmallStore:
    root: Path
    complete: dict          # run_id -> config
    memory: dict            # run_id -> MemorySink with every record of the run
    by_preset: dict         # preset -> [run_id, ...]
    failed_id: str
    running_id: str
    running_sink: object    # kept alive so the 'running' writer is never finalized


def build_small_store(root: Path) -> SmallStore:
    import tirl_logging
    root.mkdir(parents=True, exist_ok=True)
    complete, memory, by_preset = {}, {}, {}
    plan = [(p, s, 0.6) for p in ("exp1", "exp2", "exp3", "exp4") for s in (0, 1)]
    plan += [("exp2", 0, 0.3), ("none", 0, None)]
    for preset, seed, sparsity in plan:
        cfg = small_config(preset, seed, sparsity)
        mem = MemorySink()
        run(cfg, MultiSink(mem, tirl_logging.make_run_sink(root)))
        rid = run_id_for(cfg)
        complete[rid], memory[rid] = cfg, mem
        by_preset.setdefault(preset, []).append(rid)

    failed_cfg = small_config("exp3", seed=7)

    def explode(episode, steps, streak):
        if episode == 3:
            raise StopHere("stopped on purpose by the test fixture")
    try:
        run(failed_cfg, tirl_logging.make_run_sink(root), progress=explode)
    except StopHere:
        pass

    running_cfg = small_config("exp1", seed=8)
    running_sink = _Abandon(tirl_logging.make_run_sink(root), episodes=2)
    try:
        run(running_cfg, running_sink)
    except StopHere:
        pass
    return SmallStore(root, complete, memory, by_preset, run_id_for(failed_cfg), run_id_for(running_cfg),
                      running_sink)


@pytest.fixture(scope="session")
def small_store(tmp_path_factory) -> SmallStore:
    return build_small_store(tmp_path_factory.mktemp("store") / "runs")


@pytest.fixture(scope="session")
def store_root(small_store) -> Path:
    return small_store.root


@pytest.fixture(scope="session")
def story_store(small_store, tmp_path_factory) -> dict:
    """The small store plus a trapped run, a run with cut episodes, a silent teacher, another reading
    and a report (dashboard_support.build_story_store): {"root": path, role: run_id}."""
    from dashboard_support import build_story_store
    root = tmp_path_factory.mktemp("story") / "runs"
    return {"root": root, **build_story_store(small_store.root, root)}


@dataclasses.dataclass
class QuickReproduction:
    root: Path
    report_dir: Path
    seconds: float
    exit_code: int
    argv: list[str]    # the command that made it: run again on a store holding its runs, it runs none


@pytest.fixture(scope="session")
def quick_reproduction(tmp_path_factory) -> QuickReproduction:
    """``tirl reproduce --quick`` on a 20x20 maze (3 seeds, 129 runs; ~1-2 min on 2 idle cores)."""
    from tirl.cli import main
    argv = ["reproduce", "--quick", "--set", "maze.size=20", "--jobs", "2", "--no-rerun", "--quiet"]
    root = tmp_path_factory.mktemp("repro") / "runs"
    t0 = time.perf_counter()
    code = main([*argv, "--out", str(root)])
    return QuickReproduction(root, root / "report", time.perf_counter() - t0, code, argv)


# The groups that take longest (the suite's --durations=0 on 2 cores, Dec 2026: a minute or more each),
# longest first. The two workers take groups in the collection's order, one after the other: begun
# first, the long ones run side by side and the many short groups even the workers out at the end;
# begun last (xdist's default order is by number of tests), one worker ran a browser module for
# minutes while the other had finished. Only the order depends on this list, never a result.
LONG_GROUPS = ("test_dashboard_browser_story", "test_dashboard_browser", "test_sweep", "quick_reproduction",
               "test_reliability_hostile", "test_launch_browser", "test_reliability_hostile3",
               "test_report_teachers", "test_gym_browser", "test_sweep_ray", "test_teach_browser",
               "test_compare_browser", "test_reliability_crash", "test_dashboard_views")


def pytest_configure(config):
    # --dist loadgroup would sort the groups by their number of tests: keep the collection's order
    config.option.loadscopereorder = False


def xdist_group(item) -> str:
    marker = item.get_closest_marker("xdist_group")
    return marker.args[0] if marker.args else marker.kwargs["name"]


def pytest_collection_modifyitems(items):   # xdist reads the groups once collection is done
    """Each test's ``xdist_group``: the one-worker fixture it uses, else its module; the groups of
    LONG_GROUPS first, longest first, then the others in the collection's order (a group's tests
    keep theirs)."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            shared = next((name for name in ONE_WORKER_FIXTURES if name in item.fixturenames), None)
            item.add_marker(pytest.mark.xdist_group(shared or item.module.__name__))
    rank = {name: i for i, name in enumerate(LONG_GROUPS)}
    items.sort(key=lambda item: rank.get(xdist_group(item), len(LONG_GROUPS)))
