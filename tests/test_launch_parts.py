"""The Launch view's parts without a browser: config TOML round trip, the design preview against the
engine's own tables, pointer edits, saving into the store, the sweep argv and its safety, the
estimate from past runs, and the launch guard."""

from __future__ import annotations

import copy
import shlex

import numpy as np
import pytest

import tirl_logging
from dashboard import design as D
from dashboard import launching as LN
from tirl_core.spec.config import load_config, preset_names, to_dict
from tirl_core.spec.text import ConfigError
from tirl_core.spec.toml_file import config_toml, dumps
from tirl_core.env.maze_generators import build_maze
from tirl_core.env.tabular import TabularEnv
from tirl_core.teachers.behaviours import build_teachers


def small(preset: str, size: int = 12) -> dict:
    config = D.from_preset(preset)
    config["maze"]["size"] = size
    for t in config["teachers"]:
        for z in t["zones"]:
            z["edge"] = 4
    return config


@pytest.mark.parametrize("preset", preset_names())
def test_every_preset_survives_the_toml_round_trip(preset, tmp_path):
    cfg = load_config(preset, sets=["teachers=[{name='a \"quoted\" \\\\ name', zones=[{kind='mask', "
                                    "cells=[[1, 2], [3, 4]]}]}]"] if preset == "exp3" else [])
    path = tmp_path / "c.toml"
    path.write_text(config_toml(cfg, header="a header\nover two lines"))
    assert to_dict(load_config(config_file=str(path))) == to_dict(cfg)


def test_toml_refuses_what_it_cannot_hold():
    with pytest.raises(ConfigError, match="finite"):
        dumps({"a": float("nan")})
    with pytest.raises(ConfigError, match="cannot write"):
        dumps({"a": object()})


@pytest.mark.parametrize("preset", ["exp2", "exp3", "exp4"])
def test_the_preview_places_zones_where_the_engine_does(preset):
    config = small(preset)
    p = D.preview(config)
    cfg = load_config(preset, sets=["maze.size=12"] + [f"teachers.{k}.zones.0.edge=4"
                                                       for k in range(len(config["teachers"]))])
    maze = build_maze(cfg.maze)
    tables = build_teachers(cfg.teachers, TabularEnv.from_maze(maze, cfg.train.step_cut_factor), cfg.seed)
    assert p.error is None and p.path == maze.optimal_path()
    for k in range(tables.n_teachers):
        union = np.logical_or.reduce(p.zone_masks[k])
        assert np.array_equal(union.ravel(), tables.zone[k])
        assert p.reports[k] == maze.zone_report(tables.zone[k])


def test_pointer_edits_move_paint_and_wall_and_ignore_garbage():
    config = small("exp3")
    p = D.preview(config)
    moved, _ = D.apply_edit(config, None, p, 0, 0, {"kind": "square", "row": 2, "col": 3})
    assert moved["teachers"][0]["zones"][0] | {"row": 2, "col": 3} == moved["teachers"][0]["zones"][0]
    assert D.preview(moved).zone_masks[0][0][2:6, 3:7].all()
    for garbage in ({"kind": "square", "row": -5, "col": 3}, {"kind": "square", "row": "2", "col": 3},
                    {"kind": "mask", "cells": [[1, 1]]}, {"kind": "wall", "side": "east", "row": 0, "col": 11},
                    {"kind": "nonsense"}, {}):
        again, edited = D.apply_edit(config, None, p, 0, 0, garbage)
        assert again == config and edited is None, garbage
    config["teachers"][0]["zones"].append(D.new_zone("mask", 12))
    p = D.preview(config)
    assert "mask zone needs cells" in p.error and p.n == 12        # drawn, not yet runnable
    painted, _ = D.apply_edit(config, None, p, 0, 1, {"kind": "mask", "cells": [[5, 5], [5, 6], [99, 1], [5, 5]]})
    assert painted["teachers"][0]["zones"][1]["cells"] == [[5, 5], [5, 6]]
    p = D.preview(painted)
    assert p.error is None and p.zone_masks[0][1].sum() == 2
    # Close cell (0, 0) in: the start cannot reach the goal; the greyed cells are the ones cut off.
    _, edited = D.apply_edit(painted, None, p, 0, 0, {"kind": "wall", "side": "east", "row": 0, "col": 0})
    for side in ("east", "south"):
        walls = D.parse_edge_rows(edited[side], 12)
        if not walls[0, 0]:
            _, edited = D.apply_edit(painted, edited, D.preview(painted, edited), 0, 0,
                                     {"kind": "wall", "side": side, "row": 0, "col": 0})
    closed = D.preview(painted, edited)
    assert closed.maze is None and "unreachable" in closed.error and closed.unreachable[0, 0]
    assert closed.unreachable.sum() == 1


def test_a_saved_design_is_what_the_cli_runs(tmp_path):
    config = small("exp3")
    p = D.preview(config)
    saved = D.save_design(tmp_path, config, None, p)
    assert saved.folder.parent.parent == (tmp_path / ".launches").resolve()
    assert to_dict(load_config(config_file=str(saved.config_path))) == to_dict(p.cfg)
    assert D.save_design(tmp_path, config, None, p).design_id == saved.design_id     # content-addressed
    # Edited walls: a file maze on the saved maze.txt, with exactly those walls.
    _, edited = D.apply_edit(config, None, p, 0, 0, {"kind": "wall", "side": "south", "row": 3, "col": 3})
    q = D.preview(config, edited)
    saved = D.save_design(tmp_path, config, edited, q)
    cfg = load_config(config_file=str(saved.config_path))
    assert cfg.maze.generator == "file" and cfg.maze.file == str(saved.maze_path)
    maze = build_maze(cfg.maze)
    assert np.array_equal(maze.south, q.south) and np.array_equal(maze.east, q.east)
    with pytest.raises(ConfigError):
        broken = copy.deepcopy(config)
        broken["teachers"][0]["zones"] = [D.new_zone("mask", 12)]
        D.save_design(tmp_path, broken, None, D.preview(broken))


def test_the_sweep_argv_is_fixed_and_checked(tmp_path):
    config = small("exp3")
    saved = D.save_design(tmp_path, config, None, D.preview(config))
    grid = LN.Grid(sparsities=(0.2, 0.6), seeds=3, seed_start=5, axes=("agent.tau=2.0,2.5",), jobs=2)
    argv = LN.sweep_argv(saved, grid, tmp_path, config, sweep_id="launch-x", live_url="rerun+http://127.0.0.1:1/proxy")
    assert argv[0] == "sweep" and argv[argv.index("--out") + 1] == str(tmp_path.resolve())
    assert "--set=agent.tau=2.0,2.5" in argv and "--exclusive" in argv
    command = LN.cli_command(argv)
    assert command.startswith("tirl sweep --config ") and "--exclusive" not in command
    assert "--sweep-id" not in command and "--connect" not in command
    # A hostile value stays one argument (no shell ever sees it); unknown keys never reach the CLI.
    odd = LN.sweep_argv(saved, LN.Grid(axes=("agent.tau=1; rm -rf /",)), tmp_path, config)
    assert "--set=agent.tau=1; rm -rf /" in odd and shlex.split(LN.cli_command(odd))[1:] == odd
    for bad in ("nope.tau=1", "agent.tau", "agent.tau=", "teachers.7.sparsity=0.1", "--jobs=9"):
        with pytest.raises(LN.LaunchError):
            LN.sweep_argv(saved, LN.Grid(axes=(bad,)), tmp_path, config)
    with pytest.raises(LN.LaunchError, match="outside the store"):
        LN.sweep_argv(saved, grid, tmp_path / "elsewhere", config)
    with pytest.raises(LN.LaunchError):
        LN.sweep_argv(saved, LN.Grid(sparsities=(1.5,)), tmp_path, config)
    planned = LN.dry_run(argv)
    assert planned["total"] == 2 * 3 * 2 and all(r["seed"] in (5, 6, 7) for r in planned["runs"])
    with pytest.raises(LN.LaunchError, match="out of range"):
        LN.dry_run(LN.sweep_argv(saved, LN.Grid(axes=("agent.tau=-1",)), tmp_path, config))


def test_the_estimate_learns_from_the_stores_own_runs(small_store):
    runs = tirl_logging.open_store(small_store.root).runs()
    past = LN.past_runs(runs)
    assert past.height == runs.filter(runs["status"] == "complete").height and (past["bytes"] > 0).all()
    like = past.filter((past["maze_size"] == 12) & (past["n_teachers"] == 1) & (past["sparsity"] == 0.6))
    planned = [{"maze_size": 12, "n_teachers": 1, "sparsity": 0.6, "complete": False}] * 3 + [
        {"maze_size": 24, "n_teachers": 1, "sparsity": 0.6, "complete": False},
        {"maze_size": 12, "n_teachers": 1, "sparsity": 0.6, "complete": True}]
    est = LN.estimate(planned, past, jobs=1, rerun=True)
    assert est["runs"] == 5 and est["todo"] == 4 and est["complete"] == 1
    assert est["basis"] == {"same set-up": 3, "same maze size": 0, "scaled from other sizes": 1, "none": 0}
    median_t = float(np.median(like["wall_time_s"].to_numpy()))
    assert est["seconds"] > 3 * median_t and est["bytes"] > 3 * float(np.median(like["bytes"].to_numpy()))
    assert LN.estimate(planned, past, jobs=4, rerun=True)["seconds"] == pytest.approx(est["seconds"] / 4)
    assert LN.estimate(planned, LN.past_runs(runs.head(0)), jobs=1, rerun=True)["basis"]["none"] == 4


def test_a_launch_is_refused_while_the_store_is_busy(tmp_path):
    config = small("exp3")
    saved = D.save_design(tmp_path, config, None, D.preview(config))
    with tirl_logging.launch_lock(tmp_path):
        with pytest.raises(LN.LaunchError, match="already running"):
            LN.start_launch(tmp_path, saved, LN.Grid(), "launch-held", config=config)
    with pytest.raises(tirl_logging.StoreError, match="cannot name a store folder"):
        LN.start_launch(tmp_path, saved, LN.Grid(), "../launch-other", config=config)
    assert LN.launches(tmp_path) == []


def test_a_design_starts_under_a_new_experiment_name():
    assert D.from_preset("exp3")["experiment"] == "exp3-custom"
    assert D.new_experiment("exp3", {"exp3-custom", "exp3-custom-2"}) == "exp3-custom-3"
    assert all(D.new_experiment(p) not in preset_names() for p in preset_names())


def test_launch_warns_when_the_presets_zone_no_longer_fits_the_maze():
    config = D.from_preset("exp3")
    assert D.zone_fit_warnings(config, "exp3") == []                  # the paper's 60x60 maze
    config["maze"]["size"] = 12
    (line,) = D.zone_fit_warnings(config, "exp3")
    assert "10x10 zone was 3% of its 60x60 maze and is 69% of this 12x12 one" in line and "about 2" in line
    assert D.zone_fit_warnings(small("exp3"), "exp3") == []           # shrunk with the maze: it fits
