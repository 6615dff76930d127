"""The store's checks bound what the config bounds by the config's own bounds: a stored value at the
edge of a config field's range is read, one step past it is refused with that range in the message."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from tirl_core.engine.runner import run, run_id_for
from tirl_core.spec.config import MazeConfig, PhaseConfig, RunConfig, TeacherConfig, ZoneConfig, load_config
from tirl_logging import validate as V
from tirl_logging.errors import StoreError
from tirl_logging.layout import MANIFEST, MAZE
from tirl_logging.run_sink import make_run_sink


def bounds(cls: type, name: str) -> dict:
    """What ``param`` stored for the field, read here independently of the validator."""
    return next(f.metadata for f in dataclasses.fields(cls) if f.name == name)


@pytest.fixture(scope="module")
def genuine(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("validate")
    cfg = load_config("exp1", sets=["maze.size=12", "train.episodes=2"], seed=3)
    run(cfg, make_run_sink(root, rerun=False))
    return root / cfg.experiment / run_id_for(cfg)


def maze_with(genuine: Path, tmp_path: Path, edit) -> dict:
    """The genuine run's maze document with teacher 0 edited by ``edit``, read back by the store's check."""
    root = tmp_path / "store"
    folder = root / genuine.parent.name / genuine.name
    shutil.copytree(genuine, folder)
    doc = json.loads((folder / MAZE).read_text())
    edit(doc["teachers"][0])
    (folder / MAZE).write_text(json.dumps(doc))
    return V.read_maze(root, folder, 12, 1)


def square_zones(n: int) -> list[dict]:
    return [{"kind": "square", "row": 0, "col": 0, "edge": 1}] * n


def test_zones_and_phases_are_counted_against_the_teacher_fields_bounds(genuine, tmp_path):
    most_zones = bounds(TeacherConfig, "zones")["max_len"]
    most_phases = bounds(TeacherConfig, "schedule")["max_len"]
    phase = {"start_episode": 0, "end_episode": None, "behaviour": "expert", "zones_active": False}
    read = maze_with(genuine, tmp_path / "a", lambda t: t.update(zones=square_zones(most_zones),
                                                                 schedule=[phase] * most_phases))
    assert len(read["teachers"][0]["zones"]) == most_zones and len(read["teachers"][0]["schedule"]) == most_phases
    with pytest.raises(StoreError, match=rf"teachers\.0\.zones must be a list of at most {most_zones} zones"):
        maze_with(genuine, tmp_path / "b", lambda t: t.update(zones=square_zones(most_zones + 1)))
    with pytest.raises(StoreError, match=rf"teachers\.0\.schedule must be a list of 1 to {most_phases} phases"):
        maze_with(genuine, tmp_path / "c", lambda t: t.update(schedule=[phase] * (most_phases + 1)))


@pytest.mark.parametrize("name", ["width", "offset"])
def test_a_diagonal_zone_is_bounded_like_the_zone_fields(genuine, tmp_path, name):
    meta = bounds(ZoneConfig, name)
    low, high = meta["ge"], meta["le"]
    zone = {"kind": "diagonal", "width": 1, "offset": 0}
    read = maze_with(genuine, tmp_path / "edge", lambda t: t.update(zones=[{**zone, name: high}]))
    assert read["teachers"][0]["zones"][0][name] == high
    for value in (low - 1, high + 1):
        with pytest.raises(StoreError, match=rf"zones\.0\.{name} must be in \[{low}, {high}\], got {value}"):
            maze_with(genuine, tmp_path / str(value), lambda t: t.update(zones=[{**zone, name: value}]))


def test_a_phase_start_is_bounded_like_the_phase_field(genuine, tmp_path):
    meta = bounds(PhaseConfig, "start_episode")
    phase = {"start_episode": meta["le"], "end_episode": None, "behaviour": "expert", "zones_active": False}
    read = maze_with(genuine, tmp_path / "edge", lambda t: t.update(schedule=[phase]))
    assert read["teachers"][0]["schedule"][0]["start_episode"] == meta["le"]
    with pytest.raises(StoreError, match=rf"schedule\.0\.start_episode must be in \[{meta['ge']}, {meta['le']}\]"):
        maze_with(genuine, tmp_path / "past", lambda t: t.update(schedule=[{**phase, "start_episode": meta["le"] + 1}]))


def manifest_with(genuine: Path, edit) -> None:
    manifest = json.loads((genuine / MANIFEST).read_text())
    edit(manifest)
    V.check_manifest(manifest, genuine / MANIFEST)


def test_the_manifest_key_and_seed_are_bounded_like_their_config_fields(genuine):
    manifest_with(genuine, lambda m: None)   # the genuine manifest passes
    size = bounds(MazeConfig, "size")
    with pytest.raises(StoreError, match=rf"key\.maze_size must be in \[{size['ge']}, {size['le']}\]"):
        manifest_with(genuine, lambda m: m["key"].update(maze_size=size["ge"] - 1))
    sparsity = bounds(TeacherConfig, "sparsity")
    with pytest.raises(StoreError, match=rf"key\.sparsity must be in \[{sparsity['ge']}, {sparsity['le']}\]"):
        manifest_with(genuine, lambda m: m["key"].update(sparsity=sparsity["le"] + 0.5))
    seed = bounds(RunConfig, "seed")
    with pytest.raises(StoreError, match=rf"seed must be in \[{seed['ge']}, {seed['lt'] - 1}\], got {seed['lt']}"):
        manifest_with(genuine, lambda m: m.update(seed=seed["lt"]))
