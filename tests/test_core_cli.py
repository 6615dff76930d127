"""The tirl command through tirl.cli.main(argv): one 'tirl: error:' line and exit 2 for bad
input; maze show/export and a store-less run work."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tirl.cli import main
from tirl.output import zone_line
from tirl_core.spec.config import MazeConfig, load_config, to_dict
from tirl_core.env.maze import Maze
from tirl_core.env.maze_generators import build_maze
from tirl_core.env import maze_formats

SMALL = ["--set", "maze.size=9", "--set", "maze.loops=0.2"]
QUIET_RUN = ["run", "--no-parquet", "--no-rerun", "--quiet"]


def _one_error_line(capsys, argv: list[str], words: tuple[str, ...] = ()) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert code == 2, (code, err)
    assert len(lines) == 1, err
    assert lines[0].startswith("tirl: error:"), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


BAD_ARGV = {
    "unknown preset": (["run", "--preset", "exp9"], ("exp9",)),
    "unknown option": (["run", "--preset", "exp3", "--bogus"], ("--bogus",)),
    "unknown command": (["fly"], ("fly",)),
    "unknown --set key": (["run", "--preset", "exp3", "--set", "agent.bogus=1"], ("bogus",)),
    "unknown --set section": (["run", "--set", "bogus.x=1"], ("bogus",)),
    "wrong type": (["run", "--preset", "exp3", "--set", "agent.tau=abc"], ("agent.tau", "abc")),
    "wrong type int": (["run", "--preset", "exp3", "--set", "maze.size=1.5"], ("maze.size", "1.5")),
    "sparsity out of range": (["run", "--preset", "exp3", "--sparsity", "1.5"], ("sparsity", "1.5")),
    "teacher sparsity out of range": (["run", "--preset", "exp3", "--set", "teachers.0.sparsity=2"],
                                      ("teachers.0.sparsity", "2")),
    "sparsity not a number": (["run", "--preset", "exp3", "--sparsity", "lots"], ("lots",)),
    "seed not a number": (["run", "--seed", "x"], ("x",)),
    "bad choice": (["run", "--set", "reading.td_gate=maybe"], ("reading.td_gate", "maybe")),
    "set without value": (["run", "--set", "agent.tau"], ("agent.tau",)),
    "set through a value": (["run", "--set", "maze=3", "--set", "maze.size=5"], ("maze",)),
    "zone outside the maze": (QUIET_RUN + ["--preset", "exp3", "--set", "maze.size=9",
                                           "--set", "teachers.0.zones.0.edge=3", "--set", "teachers.0.zones.0.row=7",
                                           "--set", "teachers.0.zones.0.col=0"],
                              ("teachers.0.zones.0", "outside")),
    "maze action": (["maze", "draw"], ("draw",)),
    "maze export without file": (["maze", "export"] + SMALL, ("FILE",)),
    "maze export bad suffix": (["maze", "export", "m.csv"] + SMALL, ("m.csv",)),
}


@pytest.mark.parametrize("case", sorted(BAD_ARGV))
def test_bad_input_one_error_line_exit_2(capsys, case):
    argv, words = BAD_ARGV[case]
    _one_error_line(capsys, argv, words)


def test_toml_syntax_error_in_config_file(capsys, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[agent\ntau = 2\n")
    _one_error_line(capsys, ["run", "--config", str(path)], ("TOML syntax error", str(path)))


def test_missing_config_file(capsys, tmp_path):
    _one_error_line(capsys, ["run", "--config", str(tmp_path / "none.toml")], ("none.toml",))


@pytest.mark.parametrize("text, words", [
    ("S..\n.#\n..G\n", ("ragged",)),
    ("S..\n.?.\n..G\n", ("unknown characters",)),
    ("...\n...\n..G\n", ("'S'",)),
    ("S.G\n...\n..G\n", ("'G'",)),
    ("S.#\n.##\n#.G\n", ("unreachable",)),
])
@pytest.mark.parametrize("command", [["maze", "show"], QUIET_RUN])
def test_malformed_maze_file(capsys, tmp_path, text, words, command):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    argv = command + ["--set", "maze.generator=file", "--set", f"maze.file={path}"]
    _one_error_line(capsys, argv, words + (str(path),))


def test_missing_maze_file(capsys, tmp_path):
    _one_error_line(capsys, ["maze", "show", "--set", "maze.generator=file", "--set", f"maze.file={tmp_path}/no.txt"],
                    ("does not exist",))


def test_debug_shows_the_traceback(capsys):
    assert main(["--debug", "run", "--set", "agent.tau=abc"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.splitlines()[-1].startswith("tirl: error:")


# ----------------------------------------------------------------------------- working commands

def test_maze_show(capsys):
    assert main(["maze", "show"] + SMALL) == 0
    out = capsys.readouterr().out.splitlines()
    maze = build_maze(MazeConfig(size=9, loops=0.2))
    drawing = maze_formats.render(maze).splitlines()
    assert len(drawing) == 19 and out[:19] == drawing           # thin walls: 2n+1 lines
    assert out[19] == f"9x9 thin-wall maze, 81 free cells, optimal path {len(maze.optimal_path()) - 1} moves"


def test_maze_show_with_zone(capsys):
    assert main(["maze", "show", "--preset", "exp3", "--set", "maze.size=11", "--set", "teachers.0.zones.0.edge=3"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert any("Z" in row for row in lines[:23])                # the zone on the optimal path
    assert lines[23].endswith("; z = erroneous zone")
    maze = build_maze(MazeConfig(size=11))
    from tirl_core.spec.config import load_config
    from tirl_core.env.tabular import TabularEnv
    from tirl_core.teachers.behaviours import build_teachers
    cfg = load_config("exp3", sets=["maze.size=11", "teachers.0.zones.0.edge=3"])
    env = TabularEnv.from_maze(maze, cfg.train.step_cut_factor)
    report = maze.zone_report(build_teachers(cfg.teachers, env, 0).zone[0])
    assert lines[24].startswith(f"zone of non-expert: 9 cells, {report['path_cells']} on the optimal path; ")
    assert lines[24] == zone_line("non-expert", report)


@pytest.mark.parametrize("suffix", [".txt", ".npy"])
def test_maze_export(capsys, tmp_path, suffix):
    path = tmp_path / f"maze{suffix}"
    assert main(["maze", "export", str(path)] + SMALL) == 0
    assert capsys.readouterr().out.strip() == f"wrote {path}"
    loaded = maze_formats.load(path)
    expected = build_maze(MazeConfig(size=9, loops=0.2))
    np.testing.assert_array_equal(loaded.transitions(), expected.transitions())
    assert (loaded.start, loaded.goal) == (expected.start, expected.goal)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]      # no temporary left behind
    # The exported file is usable as a maze source.
    capsys.readouterr()
    assert main(["maze", "show", "--set", "maze.generator=file", "--set", f"maze.file={path}"]) == 0
    assert capsys.readouterr().out.splitlines()[:19] == maze_formats.render(expected).splitlines()


def test_run_quiet_without_store(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = QUIET_RUN + ["--preset", "exp3", "--sparsity", "0.6", "--seed", "0", "--set", "maze.size=9",
                        "--set", "teachers.0.zones.0.edge=3", "--set", "train.max_episodes=4"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
    assert list(tmp_path.iterdir()) == []                                 # nothing written


def test_run_summary(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["run", "--no-parquet", "--no-rerun", "--preset", "exp1", "--set", "maze.size=9", "--set", "train.episodes=3"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "status     fixed_episodes" in out and "episodes   3" in out and "experiment exp1" in out


def test_run_no_teacher_flag(capsys):
    argv = QUIET_RUN + ["--preset", "exp3", "--no-teacher", "--set", "maze.size=7", "--set", "train.episodes=2"]
    assert main(argv) == 0


def test_config_show_is_the_resolved_config(capsys):
    assert main(["config", "show", "--preset", "exp2", "--sparsity", "0.3", "--seed", "4", "--set", "agent.tau=2"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown == to_dict(load_config("exp2", sets=["agent.tau=2"], sparsity=0.3, seed=4))
    assert shown["teachers"][0]["sparsity"] == 0.3 and shown["seed"] == 4


def test_presets_command(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    for name in ("exp1", "exp2", "exp3", "exp4", "none"):
        assert any(line.startswith(name) for line in out.splitlines()), name
