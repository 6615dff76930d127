"""`tirl run --env gym:<ID>` through tirl.cli.main: a stored run per env, and one
'tirl: error:' line (exit 2) for an env TIRL cannot use, saying why."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import pytest
from gymnasium import spaces

import tirl_logging
from tirl.cli import main

RERUN = Path(sys.executable).with_name("rerun")
QUIET = ["run", "--quiet"]
FROZEN = ["--env", "gym:FrozenLake-v1", "--env-kwargs", '{"map_name": "8x8", "is_slippery": false}']


def _one_error_line(capsys, argv: list[str], words: tuple[str, ...]) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("tirl: error:"), (code, err)
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def test_a_frozen_lake_run_is_stored_with_what_drawing_needs(tmp_path, capsys):
    assert main(QUIET + FROZEN + ["--preset", "exp3", "--sparsity", "0.6", "--out", str(tmp_path)]) == 0
    store = tirl_logging.open_store(tmp_path)
    runs = store.runs()
    assert runs["experiment"].to_list() == ["exp3-FrozenLake-v1"] and runs["status"].to_list() == ["complete"]
    rid = runs["run_id"][0]
    manifest = json.loads((tmp_path / "exp3-FrozenLake-v1" / rid / "run.json").read_text())
    assert manifest["config"]["env"] == {"id": "gym:FrozenLake-v1", "kwargs": '{"is_slippery": false, "map_name": "8x8"}',
                                         "reward_scale": 1.0}
    assert manifest["config"]["teachers"][0]["zones"][0]["edge"] == 4   # the preset's 10-cell zone fitted to 8x8
    # the recording draws the env's layout: Rerun's own verifier accepts it
    recording = tmp_path / "exp3-FrozenLake-v1" / rid / "recording.rrd"
    assert store.recording_path(rid) == recording and recording.is_file()
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(recording)], capture_output=True, text=True,
                            env=dict(os.environ, CI="1"), timeout=120)
    assert verify.returncode == 0, verify.stderr[-2000:]
    doc = store.maze(rid)
    assert doc["shape"] == (8, 8) and doc["env"]["grid"] == [8, 8] and doc["env"]["cells"][7] == "...H...G"
    assert doc["action_names"] == ("left", "down", "right", "up") and doc["optimal_actions"].shape == (8, 8, 4)
    assert doc["teachers"][0]["zone_mask"].sum() == 16
    assert doc["layout"].kind == "grid" and doc["layout"].shape == (8, 8)
    episodes, maps = store.trust_maps(rid, 0)
    assert maps.shape == (len(episodes), 8, 8) and store.h_table(rid, int(episodes[-1]), 0).shape == (8, 8, 4)


def test_cliff_walking_and_taxi_runs_store_their_shapes(tmp_path):
    assert main(QUIET + ["--env", "gym:CliffWalking-v1", "--preset", "exp2", "--set", "env.reward_scale=0.01",
                         "--set", "train.episodes=20", "--out", str(tmp_path)]) == 0
    assert main(QUIET + ["--env", "gym:Taxi-v4", "--preset", "exp4", "--set", "train.max_episodes=5",
                         "--set", "env.reward_scale=0.05", "--out", str(tmp_path)]) == 0
    store = tirl_logging.open_store(tmp_path)
    shapes = {}
    for rid in store.runs()["run_id"]:
        doc = store.maze(rid)
        episodes, maps = store.trust_maps(rid, 0)
        shapes[rid.split("-sp")[0]] = (doc["shape"], doc["env"]["grid"], maps.shape[1:],
                                       store.policy(rid, int(episodes[-1])).shape)
    assert shapes == {"exp2-CliffWalking-v1": ((4, 12), [4, 12], (4, 12), (4, 12, 4)),
                      "exp4-Taxi-v4": ((1, 500), None, (1, 500), (1, 500, 6))}


class _NoModel(gymnasium.Env):
    """A Discrete env without a model P."""

    observation_space, action_space = spaces.Discrete(3), spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return 0, {}

    def step(self, action):
        return 0, 0.0, True, False, {}


def _no_model_env() -> str:
    """Registered by id in this process (tirl never imports module:Name ids: the hostile-input rule)."""
    if "NoModel-v0" not in gymnasium.registry:
        gymnasium.register("NoModel-v0", entry_point=_NoModel)
    return "gym:NoModel-v0"


@pytest.mark.parametrize("case, argv, words", [
    ("box observations", ["--env", "gym:CartPole-v1"], ("Discrete observations", "Box")),
    ("tuple observations", ["--env", "gym:Blackjack-v1"], ("Discrete observations", "Tuple")),
    ("unknown env", ["--env", "gym:NoSuchEnv-v0"], ("gymnasium.make failed", "NoSuchEnv")),
    ("a version gymnasium 1.4 retired", ["--env", "gym:Taxi-v3"], ("Taxi-v4",)),
    ("no gym: prefix", ["--env", "FrozenLake-v1"], ("env.id", "gym:<ID>")),
    ("kwargs not JSON", ["--env", "gym:FrozenLake-v1", "--env-kwargs", "{map_name: 8x8}"], ("env.kwargs", "not JSON")),
    ("kwargs not an object", ["--env", "gym:FrozenLake-v1", "--env-kwargs", "[1]"], ("JSON object",)),
    ("kwargs the env refuses", ["--env", "gym:FrozenLake-v1", "--env-kwargs", '{"bogus": 1}'], ("bogus",)),
    ("kwargs without a gym env", ["--env-kwargs", "{}"], ("--env gym:<ID>",)),
    ("reward scale on the maze", ["--set", "env.reward_scale=0.5"], ("env.reward_scale",)),
    ("zone without a grid", ["--env", "gym:Taxi-v4", "--set", 'teachers=[{sparsity=0.5, zones=[{kind="mask", cells=[[0,1]]}]}]'],
     ("no grid", "kind = 'states'")),
    ("state out of range", ["--env", "gym:Taxi-v4", "--set", 'teachers=[{sparsity=0.5, zones=[{kind="states", states=[500]}]}]'],
     ("states.0=500",)),
])
def test_an_env_tirl_cannot_use_is_one_error_line(capsys, tmp_path, case, argv, words):
    _one_error_line(capsys, QUIET + ["--no-parquet"] + argv, words)


def test_an_env_without_a_known_model_says_why(capsys):
    line = _one_error_line(capsys, QUIET + ["--no-parquet", "--env", _no_model_env()],
                           ("env.unwrapped.P is not known", "no optimal teacher"))
    assert "Traceback" not in line


@pytest.mark.parametrize("preset", ["none", "exp1", "exp2", "exp3", "exp4"])
@pytest.mark.parametrize("env", [FROZEN[1:], ["gym:CliffWalking-v1"], ["gym:Taxi-v4"]])
def test_every_preset_teacher_setup_runs_on_every_task(tmp_path, preset, env):
    argv = QUIET + ["--no-parquet", "--preset", preset, "--set", "train.episodes=3", "--set", "train.max_episodes=3",
                    "--env", env[0]] + (["--env-kwargs", env[2]] if len(env) > 1 else [])
    assert main(argv) == 0


def test_a_sweep_on_a_gym_env(tmp_path):
    assert main(["sweep", "--quiet", "--env", "gym:FrozenLake-v1", "--env-kwargs", '{"map_name": "4x4"}',
                 "--preset", "exp3", "--sparsity", "0,0.6", "--seeds", "1", "--jobs", "1",
                 "--set", "train.max_episodes=20", "--out", str(tmp_path)]) == 0
    runs = tirl_logging.open_store(tmp_path).runs()
    assert runs.height == 2 and set(runs["experiment"]) == {"exp3-FrozenLake-v1"} and set(runs["status"]) == {"complete"}
