"""Bad input never escapes as a traceback: validators either accept or raise the project's own error.

Property tests (hypothesis) over the maze text format, the zone geometry and the CLI, plus the
issue's list of concrete bad inputs, each checked for one 'tirl: error:' line and a non-zero exit.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core_support import maze_env
from tirl.cli import main
from tirl_core.spec.config import TeacherConfig, ZoneConfig, from_dict
from tirl_core.spec.text import ConfigError
from tirl_core.env.maze import Maze
from tirl_core.spec.maze_file import MazeError
from tirl_core.teachers.behaviours import build_teachers
from tirl_core.env import maze_formats

SMALL_MAZE = maze_formats.maze_from_text("S..#\n.#..\n....\n#..G\n")


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="#.SGx* \n\r\t", max_size=80))
def test_any_maze_text_loads_or_raises_maze_error(text):
    try:
        maze = maze_formats.maze_from_text(text)
    except MazeError as exc:
        assert "\n" not in str(exc)
        return
    # a maze that loads is usable: square, start and goal free, goal reachable
    assert maze.walls.shape[0] == maze.walls.shape[1]
    assert maze.distance[maze.start] >= 0


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["square", "diagonal", "mask"]),
       row=st.integers(-3, 8), col=st.integers(-3, 8), edge=st.integers(-2, 8),
       width=st.integers(-2, 8), offset=st.integers(-6, 6), fraction=st.one_of(st.floats(-0.5, 1.5), st.just(float("nan"))),
       cells=st.lists(st.lists(st.integers(-2, 6), min_size=0, max_size=3), max_size=4))
def test_any_zone_builds_or_raises_config_error(kind, row, col, edge, width, offset, fraction, cells):
    data = {"kind": kind, "row": row, "col": col, "edge": edge, "width": width, "offset": offset,
            "path_fraction": fraction, "cells": cells}
    try:
        zone = from_dict(ZoneConfig, data, "zone")
        from tirl_core.spec.config import _validate_tree
        _validate_tree(zone, "zone")
        tables = build_teachers([TeacherConfig(zones=[zone])], maze_env(SMALL_MAZE), seed=0)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    # an accepted zone covers at least one free cell and lies inside the maze
    assert (tables.zone[0] & ~SMALL_MAZE.walls.ravel()).any()
    assert tables.zone.shape == (1, SMALL_MAZE.n_states)


@pytest.fixture
def maze_files(tmp_path):
    files = {
        "ragged": "S..\n..\n..G\n",
        "unknown": "S.x\n...\n..G\n",
        "nostart": "...\n...\n..G\n",
        "unreachable": "S.#\n.##\n#.G\n",
        "start_wall": None,
    }
    paths = {}
    for name, text in files.items():
        if text is not None:
            paths[name] = tmp_path / f"{name}.txt"
            paths[name].write_text(text)
    arr = np.array([[2, 1, 0], [0, 0, 0], [0, 0, 3]], dtype=np.int8)
    paths["npy_ok"] = tmp_path / "ok.npy"
    np.save(paths["npy_ok"], arr)
    paths["npy_bad"] = tmp_path / "bad.npy"
    paths["npy_bad"].write_bytes(b"not an array")
    paths["toml_syntax"] = tmp_path / "syntax.toml"
    paths["toml_syntax"].write_text("[agent\ntau = 2\n")
    paths["toml_unknown"] = tmp_path / "unknown.toml"
    paths["toml_unknown"].write_text("[agent]\ntemperature = 2\n")
    return paths


BAD_RUNS = {
    "sparsity above 1": ["--preset", "exp3", "--sparsity", "1.5"],
    "negative sparsity via set": ["--preset", "exp3", "--set", "teachers.0.sparsity=-0.1"],
    "ifr above 1": ["--preset", "exp3", "--set", "agent.ifr=2"],
    "zero learning rate": ["--preset", "exp3", "--set", "agent.alpha_critic=0"],
    "negative temperature": ["--preset", "exp3", "--set", "agent.tau=-2.5"],
    "zero maze size": ["--preset", "exp3", "--set", "maze.size=0"],
    "zone partly outside": ["--preset", "exp3", "--set", "maze.size=12", "--set", "teachers.0.zones.0.row=8",
                            "--set", "teachers.0.zones.0.col=0"],
    "zone wholly outside": ["--preset", "exp3", "--set", "maze.size=12", "--set", "teachers.0.zones.0.row=40",
                            "--set", "teachers.0.zones.0.col=40"],
    "zone on walls only": ["--preset", "exp3", "--set", "maze.size=12", "--set", "maze.model=cells", "--set", "teachers.0.zones=[{kind='mask', cells=[[1,1]]}]"],
    "unknown preset": ["--preset", "exp9"],
    "unknown option": ["--preset", "exp3", "--frobnicate"],
    "unknown set key": ["--preset", "exp3", "--set", "agent.temperature=2"],
    "set value of wrong type": ["--preset", "exp3", "--set", "agent.batch_size=ten"],
    "set without value": ["--preset", "exp3", "--set", "agent.tau"],
    "set index out of range": ["--preset", "exp3", "--set", "teachers.3.sparsity=0.1"],
    "schedule not starting at 0": ["--preset", "exp3", "--set", "teachers.0.schedule=[{start_episode=5}]"],
    "unknown behaviour": ["--preset", "exp3", "--set", "teachers.0.schedule=[{start_episode=0, behaviour='evil'}]"],
}


@pytest.mark.parametrize("case", sorted(BAD_RUNS))
def test_bad_run_input_is_one_line_and_nonzero(case, capsys, tmp_path):
    code = main(["run", *BAD_RUNS[case], "--out", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0
    assert len(err) == 1 and err[0].startswith("tirl: error:"), err
    assert not any(tmp_path.iterdir()), "a rejected run must not leave anything in the store"


@pytest.mark.parametrize("case", ["ragged", "unknown", "nostart", "unreachable", "npy_bad", "toml_syntax",
                                  "toml_unknown"])
def test_bad_files_are_one_line_and_nonzero(case, maze_files, capsys, tmp_path):
    if case.startswith("toml"):
        argv = ["run", "--preset", "exp3", "--config", str(maze_files[case]), "--out", str(tmp_path), "--quiet"]
    else:
        argv = ["maze", "show", "--set", "maze.generator='file'", "--set", f"maze.file='{maze_files[case]}'"]
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0
    assert len(err) == 1 and err[0].startswith("tirl: error:"), err
    # the line names what is wrong: the unknown key, or the offending file
    expected = "agent.temperature" if case == "toml_unknown" else maze_files[case].name
    assert expected in err[0], err


def test_start_on_wall_and_npy_round_trip(maze_files):
    with pytest.raises(MazeError, match="start .* is on a wall"):
        Maze(np.ones((3, 3), dtype=bool), (0, 0), (2, 2))
    maze = maze_formats.load(maze_files["npy_ok"])
    assert maze.start == (0, 0) and maze.goal == (2, 2) and maze.walls[0, 1]


def test_missing_config_file_is_one_line(capsys, tmp_path):
    code = main(["run", "--preset", "exp3", "--config", str(tmp_path / "nope.toml"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "nope.toml" in err[0]


def test_sweep_grid_of_zero_runs_is_an_error(capsys, tmp_path):
    code = main(["sweep", "--preset", "exp3", "--sparsity", ",", "--seeds", "1", "--out", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and err[0].startswith("tirl: error:"), err


# ----------------------------------------------------------------------------- store inputs

@pytest.fixture
def store_copy(small_store, tmp_path):
    import shutil
    root = tmp_path / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    return root


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tirl: error:"), err
    return err[0]


def test_a_recording_that_is_not_a_recording(store_copy, small_store, capsys):
    import tirl_logging
    run_id = small_store.by_preset["exp2"][0]
    rrd = tirl_logging.open_store(store_copy).run_dir(run_id) / "recording.rrd"
    rrd.write_bytes(b"PK\x03\x04 a zip, not a recording")
    assert main(["open", run_id, "--out", str(store_copy), "--print-only"]) != 0
    assert "not a Rerun recording" in _one_error(capsys)


def test_a_run_of_another_schema_version_is_listed_not_read(store_copy, small_store, capsys):
    import json

    import tirl_logging
    from tirl_logging.store import STATUS_INCOMPATIBLE
    run_id = small_store.by_preset["exp3"][0]
    store = tirl_logging.open_store(store_copy)
    manifest_path = store.run_dir(run_id) / "run.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["schema_version"] = 99
    manifest_path.write_text(json.dumps(manifest))
    # rewritten in place in a catalogued folder: its stamp changed, the next read refuses the run
    with pytest.raises(tirl_logging.StoreError, match="schema version 99"):
        tirl_logging.open_store(store_copy).episodes(run_id)
    runs = tirl_logging.open_store(store_copy).runs()
    assert runs.filter(runs["run_id"] == run_id)["status"].to_list() == [STATUS_INCOMPATIBLE]
    with pytest.raises(tirl_logging.StoreError, match="schema version 99"):
        tirl_logging.open_store(store_copy).episodes(run_id)
    assert run_id not in tirl_logging.open_store(store_copy).episodes().collect()["run_id"].to_list()
    assert not tirl_logging.open_store(store_copy).is_complete(run_id, "exp3")  # a sweep redoes it


def test_a_run_folder_without_manifest_is_not_a_run(store_copy, small_store, capsys):
    import tirl_logging
    run_id = small_store.by_preset["exp1"][0]
    (tirl_logging.open_store(store_copy).run_dir(run_id) / "run.json").unlink()
    store = tirl_logging.open_store(store_copy)
    assert not store.is_complete(run_id, "exp1")
    # removed from a catalogued folder: no run.json, no stamp, no run folder for any reader
    with pytest.raises(tirl_logging.StoreError, match="no run"):
        store.manifest(run_id)
    assert run_id not in store.runs()["run_id"].to_list()
    assert main(["open", run_id, "--out", str(store_copy), "--print-only"]) != 0
    assert run_id in _one_error(capsys)


@pytest.mark.parametrize("out_kind", ["file", "missing"])
def test_store_paths_that_are_files_or_missing(out_kind, tmp_path, capsys):
    out = tmp_path / "store"
    if out_kind == "file":
        out.write_text("I am a file")
    assert main(["runs", "--out", str(out)]) != 0
    assert str(out) in _one_error(capsys)


def test_sweep_with_zero_jobs_is_an_error(capsys, tmp_path):
    assert main(["sweep", "--preset", "exp3", "--seeds", "1", "--jobs", "0", "--out", str(tmp_path)]) != 0
    assert "--jobs" in _one_error(capsys)
