"""Hive-style folders or not: the same store scanned as runs/<experiment>/<run_id>/ and as
runs/experiment=<e>/run_id=<id>/ (hard links, same files), by DuckDB and polars.

    python bench/bench_partitioning.py --runs 200      # exp1 and exp3 on a 20x20 maze, seeds

Questions: mean episode length of one experiment (episodes), steps of one run (steps), both across
the whole store. Plain layout: a glob, filtered by the columns in the files (episodes carry the
experiment; steps carry run_id only); hive layout: the same glob with hive partitioning, filtered by
the folder names. Figures, not assertions (docs/schema.md, "Layout", quotes them).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import polars as pl

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import tirl_logging  # noqa: E402
from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.engine.runner import run  # noqa: E402


def build(root: Path, n_runs: int) -> None:
    for i in range(n_runs):
        preset = ("exp1", "exp3")[i % 2]
        sets = ["maze.size=20", "train.max_episodes=150"] + (["teachers.0.zones.0.edge=5"] if preset == "exp3" else [])
        cfg = load_config(preset, seed=i // 2, sets=sets)
        run(cfg, tirl_logging.make_run_sink(root, rerun=False))


def hive_copy(root: Path, hive: Path) -> None:
    for folder in root.glob("*/*"):
        if folder.name.startswith("."):
            continue
        target = hive / f"experiment={folder.parent.name}" / f"run_id={folder.name}"
        target.mkdir(parents=True, exist_ok=True)
        for f in folder.glob("*.parquet"):
            os.link(f, target / f.name)


def timed(fn, repeats: int = 7) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3


def main(argv: list[str] | None = None) -> int:
    import duckdb
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=200)
    args = p.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-hive-"))
    root, hive = tmp / "runs", tmp / "hive"
    t = time.perf_counter()
    build(root, args.runs)
    hive_copy(root, hive)
    rid = sorted(p.name for p in (root / "exp3").iterdir() if not p.name.startswith("."))[0]
    print(f"{args.runs} runs built in {time.perf_counter() - t:.0f} s; one run id: {rid}")
    con = duckdb.connect()
    plain_e, hive_e = f"'{root}/*/*/episodes.parquet'", f"'{hive}/*/*/episodes.parquet'"
    plain_s, hive_s = f"'{root}/*/*/steps.parquet'", f"'{hive}/*/*/steps.parquet'"
    cases = {
        "episodes, one experiment": (
            lambda: con.sql(f"select avg(length) from read_parquet({plain_e}, union_by_name = true) "
                            "where experiment = 'exp3'").fetchall(),
            lambda: con.sql(f"select avg(length) from read_parquet({hive_e}, union_by_name = true, "
                            "hive_partitioning = true) where experiment = 'exp3'").fetchall(),
            lambda: pl.scan_parquet(f"{root}/*/*/episodes.parquet", missing_columns="insert")
            .filter(pl.col("experiment") == "exp3").select(pl.col("length").mean()).collect(),
            lambda: pl.scan_parquet(f"{hive}/*/*/episodes.parquet", hive_partitioning=True, missing_columns="insert")
            .filter(pl.col("experiment") == "exp3").select(pl.col("length").mean()).collect()),
        "steps, one run": (
            lambda: con.sql(f"select count(*) from read_parquet({plain_s}, union_by_name = true) "
                            f"where run_id = '{rid}'").fetchall(),
            lambda: con.sql(f"select count(*) from read_parquet({hive_s}, union_by_name = true, "
                            f"hive_partitioning = true) where run_id = '{rid}'").fetchall(),
            lambda: pl.scan_parquet(f"{root}/*/*/steps.parquet", missing_columns="insert")
            .filter(pl.col("run_id") == rid).select(pl.len()).collect(),
            lambda: pl.scan_parquet(f"{hive}/*/*/steps.parquet", hive_partitioning=True, missing_columns="insert")
            .filter(pl.col("run_id") == rid).select(pl.len()).collect()),
        "steps, all runs": (
            lambda: con.sql(f"select count(*), avg(trust_t0) from read_parquet({plain_s}, union_by_name = true)").fetchall(),
            lambda: con.sql(f"select count(*), avg(trust_t0) from read_parquet({hive_s}, union_by_name = true, "
                            "hive_partitioning = true)").fetchall(),
            lambda: pl.scan_parquet(f"{root}/*/*/steps.parquet", missing_columns="insert")
            .select(pl.len(), pl.col("trust_t0").mean()).collect(),
            lambda: pl.scan_parquet(f"{hive}/*/*/steps.parquet", hive_partitioning=True, missing_columns="insert")
            .select(pl.len(), pl.col("trust_t0").mean()).collect()),
    }
    print(f"{'median ms':28}{'DuckDB plain':>14}{'DuckDB hive':>13}{'polars plain':>14}{'polars hive':>13}")
    for name, fns in cases.items():
        print(f"{name:28}" + "".join(f"{timed(f):>13.0f} " for f in fns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
