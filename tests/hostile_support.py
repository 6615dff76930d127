"""A hostile run store: every way issue 18 found to break, hang or leak a store, in one folder.

``build_hostile_store(small_store, root, outside)`` copies the small real store (conftest) to
``root`` and adds, each as its own run folder:

- *victims*: real runs (exp1 on a 12x12 maze, 3 episodes, seeds 100..) whose manifest, maze
  document or tables are then damaged in place (nesting 100 000 deep, a FIFO, a symlink to
  /dev/zero, wrong types, a goal outside the grid, a symlinked table, ...): each must be listed
  ``corrupt`` with a reason, or ``failed`` with its error capped;
- *copies* of a genuine run under other folder names (the shadow of issue item 3, an unsafe name,
  a hidden folder) and symlinks (a run folder, an experiment folder, report.md) pointing to
  ``outside``, a folder beside the store holding a canary string, a FIFO and a real run;
- real runs whose text is hostile (a teacher named ``<!--<script>``) or whose values diverge.

``CASES`` lists them with the status and a fragment of the reason every reader must report;
``OUTSIDE_CANARY`` must never appear in anything a reader returns.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from tirl_core.spec.config import load_config
from tirl_core.engine.runner import run, run_id_for

OUTSIDE_CANARY = "CANARY-OUTSIDE-THE-STORE"
EXTERNAL_URL = "http://203.0.113.9/p.png"
EVIL_TEACHER = "<!--<script>x</script>"
VICTIM_SETS = ["maze.size=12", "train.episodes=3"]   # the victims' grid: --preset exp1 --seeds N --seed-start 100
VICTIM_SEED0 = 100


@dataclass(frozen=True)
class Case:
    name: str       # what was done (the closing note's list)
    folder: str     # <experiment>/<folder name> as the store lists it
    status: str     # the status every reader must list
    reason: str     # a fragment of the reason


def victim_config(seed: int):
    return load_config("exp1", sets=VICTIM_SETS, seed=seed)


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "run.json").read_text())


def _write(folder: Path, manifest: dict, name: str = "run.json") -> None:
    (folder / name).write_text(json.dumps(manifest))


def _edit(key_path: str, value):
    """A damage that sets ``key_path`` (dots) of the manifest to ``value`` (None deletes it)."""
    def damage(folder: Path, ctx: dict) -> None:
        m = _manifest(folder)
        *parents, last = key_path.split(".")
        node = m
        for p in parents:
            node = node[p]
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
        _write(folder, m)
    return damage


def _replace_manifest(text: str):
    def damage(folder: Path, ctx: dict) -> None:
        (folder / "run.json").write_text(text)
    return damage


def _fifo(folder: Path, ctx: dict) -> None:
    (folder / "run.json").unlink()
    os.mkfifo(folder / "run.json")


def _symlink(name: str, target_of):
    def damage(folder: Path, ctx: dict) -> None:
        (folder / name).unlink()
        os.symlink(target_of(ctx), folder / name)
    return damage


def _sparse(folder: Path, ctx: dict) -> None:
    with open(folder / "run.json", "r+b") as fh:
        fh.truncate(17 << 20)   # past the 16 MB cap, without writing 17 MB


def _goal_outside(folder: Path, ctx: dict) -> None:
    doc = json.loads((folder / "maze.json").read_text())
    doc["goal"] = [40, 40]
    (folder / "maze.json").write_text(json.dumps(doc))


def _negative_length(folder: Path, ctx: dict) -> None:
    path = folder / "episodes.parquet"
    table = pq.read_table(path)
    lengths = table.column("length").to_pylist()
    lengths[0] = -5
    table = table.set_column(table.schema.get_field_index("length"), "length", pa.array(lengths, pa.int64()))
    pq.write_table(table, path)


def _table(name: str, change):
    """A damage that rewrites ``<name>.parquet`` as ``change(table)`` returns it (a real Parquet file)."""
    def damage(folder: Path, ctx: dict) -> None:
        path = folder / f"{name}.parquet"
        pq.write_table(change(pq.read_table(path)), path, compression="zstd")
    return damage


def _retyped(column: str, to):
    def change(table):
        i = table.schema.get_field_index(column)
        return table.set_column(i, column, table.column(column).cast(to))
    return change


def _with_extra(table):
    return table.append_column("planted", pa.array(["x"] * table.num_rows))


def _all_null_run_id(table):
    i = table.schema.get_field_index("run_id")
    return table.set_column(i, "run_id", pa.nulls(table.num_rows, table.schema.field("run_id").type))


def _duplicated(times: int):
    return lambda table: pa.concat_tables([table] * times)


def _huge_string(table):
    """One value of a string column a 30 MB string (zstd: the file stays tens of KB)."""
    values = table.column("teacher_setup").to_pylist()
    values[0] = "x" * (30 << 20)
    i = table.schema.get_field_index("teacher_setup")
    return table.set_column(i, "teacher_setup", pa.array(values, pa.string()).dictionary_encode())


def _longer_first_episode(table):
    lengths = table.column("length").to_pylist()
    lengths[0] += 1
    return table.set_column(table.schema.get_field_index("length"), "length", pa.array(lengths, pa.int64()))


def _renamed(old: str, new: str):
    return lambda table: table.rename_columns([new if n == old else n for n in table.column_names])


def _truncated(name: str, keep: float):
    """``<name>.parquet`` cut to ``keep`` of its bytes (a copy interrupted, a disk that filled)."""
    def damage(folder: Path, ctx: dict) -> None:
        path = folder / f"{name}.parquet"
        data = path.read_bytes()
        path.write_bytes(data[:int(len(data) * keep)])
    return damage


def _foreign(name: str, other: str):
    """``<name>.parquet`` replaced by this run's ``<other>.parquet`` (a real file of another schema)."""
    def damage(folder: Path, ctx: dict) -> None:
        shutil.copy(folder / f"{other}.parquet", folder / f"{name}.parquet")
    return damage


def _garbage(name: str):
    def damage(folder: Path, ctx: dict) -> None:
        (folder / f"{name}.parquet").write_bytes(b"PAR1" + os.urandom(3000) + b"PAR1")
    return damage


def _failed_with(error: str):
    def damage(folder: Path, ctx: dict) -> None:
        m = _manifest(folder)
        m.update(status="failed", outcome="failed", error=error)
        _write(folder, m)
    return damage


# (what, damage, status, reason fragment): one victim run each.
VICTIM_DAMAGE = [
    ("run.json nested 100 000 deep", _replace_manifest("[" * 100_000 + "]" * 100_000), "corrupt", "nested too deeply"),
    ("run.json a FIFO", _fifo, "corrupt", "is a FIFO"),
    ("run.json a symlink to /dev/zero", _symlink("run.json", lambda c: "/dev/zero"), "corrupt", "is a symlink"),
    ("run.json of 17 MB", _sparse, "corrupt", "more than the"),
    ('"episodes": "many"', _edit("episodes", "many"), "corrupt", "episodes must be int"),
    ('"n_teachers": "abc"', _edit("n_teachers", "abc"), "corrupt", "n_teachers must be int"),
    ('"n_teachers": 10000000', _edit("n_teachers", 10_000_000), "corrupt", "n_teachers must be in [0, 8]"),
    ('"n_teachers": 1e7', _edit("n_teachers", 1e7), "corrupt", "n_teachers must be int"),
    ("no key.maze_size", _edit("key.maze_size", None), "corrupt", "key.maze_size is missing"),
    ("a complete run without total_steps", _edit("total_steps", None), "corrupt", "total_steps is missing"),
    ("wall_time_s NaN", _edit("wall_time_s", float("nan")), "corrupt", "wall_time_s must be a finite number"),
    ("outcome holding HTML", _edit("outcome", "<img src=x onerror=alert(1)>"), "corrupt", "not an engine outcome"),
    ("experiment of another folder", _edit("experiment", "exp3"), "corrupt", "is not its folder"),
    ("key.seed differing from seed", _edit("key.seed", 7), "corrupt", "key.seed"),
    ("config agent.tau = 'abc'", _edit("config.agent.tau", "abc"), "corrupt", "config: agent.tau"),
    ("maze goal outside the grid", _goal_outside, "corrupt", "goal must be in [0, 11]"),
    ("maze.json a symlink outside the store", _symlink("maze.json", lambda c: c["outside"] / "maze.json"),
     "corrupt", "maze.json is a symlink"),
    ("steps.parquet a symlink to another run's", _symlink("steps.parquet", lambda c: c["genuine_dir"] / "steps.parquet"),
     "corrupt", "steps.parquet is a symlink"),
    ("episodes.parquet a symlink outside", _symlink("episodes.parquet", lambda c: c["outside"] / "passwd.txt"),
     "corrupt", "episodes.parquet is a symlink"),
    ("a negative episode length", _negative_length, "corrupt", "column length holds values"),
    # issue 29: damaged tables are never results
    ("episodes.parquet without its length column", _table("episodes", lambda t: t.drop_columns(["length"])),
     "corrupt", "required column length is missing"),
    ("episodes.length retyped as string", _table("episodes", _retyped("length", pa.string())), "corrupt",
     "column length is string"),
    ("maps.cell retyped as string", _table("maps", _retyped("cell", pa.string())), "corrupt", "column cell is string"),
    ("steps.reward retyped as float64", _table("steps", _retyped("reward", pa.float64())), "corrupt",
     "column reward is double"),
    ("an extra column in episodes", _table("episodes", _with_extra), "corrupt", "planted is not in the schema"),
    ("an extra column in steps", _table("steps", _with_extra), "corrupt", "planted is not in the schema"),
    ("a column renamed in steps", _table("steps", _renamed("action", "Action")), "corrupt",
     "required column action is missing"),
    ("an all-null run_id in steps", _table("steps", _all_null_run_id), "corrupt", "run_id is null"),
    ("an all-null run_id in maps", _table("maps", _all_null_run_id), "corrupt", "run_id is null"),
    ("episode rows duplicated 500x", _table("episodes", _duplicated(500)), "corrupt", "the manifest counts"),
    ("steps rows duplicated", _table("steps", _duplicated(2)), "corrupt", "the manifest counts"),
    ("steps rows dropped", _table("steps", lambda t: t.slice(0, t.num_rows // 2)), "corrupt", "the manifest counts"),
    ("episode lengths that do not add up to the steps", _table("episodes", _longer_first_episode), "corrupt",
     "episode lengths add up to"),
    ("a 30 MB string in a small zstd file", _table("episodes", _huge_string), "corrupt", "decompresses to"),
    # issue 29, own variants: truncated, foreign-schema, garbage and wrong-row-count files
    ("episodes.parquet cut to half its bytes", _truncated("episodes", 0.5), "corrupt", "corrupt Parquet file"),
    ("steps.parquet of zero bytes", _truncated("steps", 0.0), "corrupt", "corrupt Parquet file"),
    ("maps.parquet without its footer's last byte", _truncated("maps", 0.999), "corrupt", "corrupt Parquet file"),
    ("episodes.parquet holding the steps table", _foreign("episodes", "steps"), "corrupt", "is missing"),
    ("maps.parquet holding the episodes table", _foreign("maps", "episodes"), "corrupt", "is missing"),
    ("steps.parquet holding the maps table", _foreign("steps", "maps"), "corrupt", "is missing"),
    ("random bytes between two PAR1 marks", _garbage("steps"), "corrupt", "steps.parquet"),
    ("episodes.length retyped as int32", _table("episodes", _retyped("length", pa.int32())), "corrupt",
     "column length is int32"),
    ("an extra column in maps", _table("maps", _with_extra), "corrupt", "planted is not in the schema"),
    ("one episode row dropped", _table("episodes", lambda t: t.slice(0, t.num_rows - 1)), "corrupt",
     "the manifest counts"),
    ("an empty episodes table", _table("episodes", lambda t: t.slice(0, 0)), "corrupt", "the manifest counts"),
    ("episode rows duplicated 18,000x", _table("episodes", _duplicated(18_000)), "corrupt", "the manifest counts"),
    ("a 10 MB error string", _failed_with("boom " * 2_000_000), "failed", "boom boom"),
    ("markdown image in the error", _failed_with(f"![t]({EXTERNAL_URL}) and <!--<script>"), "failed", "203.0.113.9"),
]


def build_hostile_store(small_store, root: Path, outside: Path) -> dict:
    """The hostile store at ``root`` (canary folder at ``outside``); returns the cases and ids."""
    import tirl_logging
    shutil.copytree(small_store.root, root, symlinks=True)
    outside.mkdir(parents=True)
    (outside / "passwd.txt").write_text(f"root:x:0:0:{OUTSIDE_CANARY}:/root:/bin/sh\n")
    os.mkfifo(outside / "fifo")
    genuine = next(r for r in small_store.by_preset["exp3"] if "-s0-" in r)
    genuine_dir = root / "exp3" / genuine
    shutil.copy(genuine_dir / "maze.json", outside / "maze.json")
    ctx = {"outside": outside, "genuine_dir": genuine_dir}
    cases: list[Case] = []

    for i, (what, damage, status, reason) in enumerate(VICTIM_DAMAGE):
        cfg = victim_config(VICTIM_SEED0 + i)
        run(cfg, tirl_logging.make_run_sink(root, rerun=False))
        rid = run_id_for(cfg)
        damage(root / "exp1" / rid, ctx)
        cases.append(Case(what, f"exp1/{rid}", status, reason))

    # copies of a genuine run under other names
    shadow = root / "exp3" / "0shadow"
    shutil.copytree(genuine_dir, shadow, symlinks=True)
    cases.append(Case("a copied folder (cp -a <id> 0shadow)", "exp3/0shadow", "corrupt", "is not its folder's run id"))
    edited = root / "exp3" / "0shadow2"
    shutil.copytree(genuine_dir, edited, symlinks=True)
    m = _manifest(edited)
    m["run_id"] = m["key"]["run_id"] = "0shadow2"
    _write(edited, m)
    cases.append(Case("a copied folder with its manifest edited to match", "exp3/0shadow2", "corrupt",
                      f"rows of run '{genuine}'"))
    shutil.copytree(genuine_dir, root / "exp3" / "bad name", symlinks=True)
    cases.append(Case("an unsafe folder name ('bad name')", "exp3/bad name", "corrupt", "cannot name a store folder"))
    raw = "evil\x1b[31mred\nline"    # terminal escape codes and a newline in a folder name
    shutil.copytree(genuine_dir, root / "exp3" / raw, symlinks=True)
    cases.append(Case("a folder name with escape codes and a newline", "exp3/evil?[31mred line", "corrupt",
                      "cannot name a store folder"))
    shutil.copytree(genuine_dir, root / "exp3" / ".hidden", symlinks=True)
    cases.append(Case("a hidden folder that is no run attempt", "exp3/.hidden", "corrupt", "no run attempt"))
    shutil.copytree(genuine_dir, outside / "run-dir", symlinks=True)
    os.symlink(outside / "run-dir", root / "exp3" / "linked")
    cases.append(Case("a run folder that is a symlink outside", "exp3/linked", "corrupt", "is a symlink"))
    (outside / "exp9" / genuine).parent.mkdir(parents=True)
    shutil.copytree(genuine_dir, outside / "exp9" / genuine, symlinks=True)
    os.symlink(outside / "exp9", root / "exp9")
    cases.append(Case("an experiment folder that is a symlink outside", "exp9/exp9", "corrupt", "exp9 is a symlink"))
    (root / "report").mkdir()
    os.symlink("/etc/passwd", root / "report" / "report.md")

    # real runs with hostile text or values
    evil = load_config("exp2", sets=["maze.size=12", "teachers.0.zones.0.edge=4", "train.episodes=130",
                                     f"teachers.0.name='{EVIL_TEACHER}'"], seed=5)
    run(evil, tirl_logging.make_run_sink(root))
    diverged = load_config("exp3", sets=["maze.size=12", "reading.replay_apply='batch'",
                                         "train.max_episodes=150"], seed=1)
    run(diverged, tirl_logging.make_run_sink(root, rerun=False))
    return {"cases": cases, "genuine": genuine, "evil": run_id_for(evil), "diverged": run_id_for(diverged),
            "victims": [c.folder.split("/")[1] for c in cases[:len(VICTIM_DAMAGE)]], "outside": outside}


def process_alive(pid: int) -> bool:
    """Is process ``pid`` there and not a zombie (killed, not yet reaped)?"""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"
