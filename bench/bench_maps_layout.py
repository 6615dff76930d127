"""How to store the maps so that a cell can be asked for: three layouts of one real run, measured.

    python bench/bench_maps_layout.py            # default Exp 3 (60x60), seed 0

Layouts (all float16 values, zstd 3, the run's key columns on every row as the store writes them):

- lists:   one row per (episode, map, teacher); a list of n^2 values (trust, V) or of n^2 [4] arrays (H, pi)
- long:    one row per (episode, map, teacher, cell, action): every value of every episode
- changes: the long rows whose value differs from the map's previous episode (every cell at the
           first episode, cell 0 at every episode): what schema version 2 stores

Per layout: bytes per step, write time, and three questions in DuckDB and polars: the trust of one
cell at one episode, the whole trust map at one episode, one cell's trust over every episode.
Figures, not assertions; the numbers in docs/schema.md ("Map layout") come from this script.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.engine.runner import MemorySink, run, run_id_for  # noqa: E402
from tirl_logging import schema as S  # noqa: E402


def tables(mem) -> dict[str, np.ndarray]:
    """kind -> (episodes, cells * width) float16 of teacher 0 and the agent."""
    return {"trust": np.stack([e.trust[0] for e in mem.episodes]).astype(np.float16),
            "h": np.stack([e.h[0].reshape(-1) for e in mem.episodes]).astype(np.float16),
            "v": np.stack([e.v for e in mem.episodes]).astype(np.float16),
            "policy": np.stack([e.policy.reshape(-1) for e in mem.episodes]).astype(np.float16)}


def keys(key: dict, n: int) -> dict:
    return {c.name: pa.array([key[c.name]] * n, type=pa.string() if c.dtype == pl.String else None)
            for c in S.KEY_COLUMNS}


def lists_table(maps: dict, key: dict, n: int) -> pa.Table:
    rows = []
    for e in range(len(maps["trust"])):
        for kind in ("trust", "h", "v", "policy"):
            rows.append((e, kind, -1 if kind in ("v", "policy") else 0, maps[kind][e]))
    cells = [r[3].astype(np.float32).tolist() if r[1] in ("trust", "v") else None for r in rows]
    acts = [r[3].astype(np.float32).reshape(-1, 4).tolist() if r[1] in ("h", "policy") else None for r in rows]
    return pa.table({**keys(key, len(rows)), "episode": [r[0] for r in rows], "map": [r[1] for r in rows],
                     "teacher": pa.array([r[2] for r in rows], pa.int8()), "size": pa.array([n] * len(rows), pa.int16()),
                     "values": pa.array(cells, pa.list_(pa.float16())),
                     "action_values": pa.array(acts, pa.list_(pa.list_(pa.float16(), 4)))})


def long_table(maps: dict, key: dict, changes_only: bool) -> pa.Table:
    parts = []
    for kind, frames in maps.items():
        width = 4 if kind in ("h", "policy") else 1
        keep = np.ones(frames.shape, bool)
        if changes_only:
            keep[1:] = frames[1:].view(np.uint16) != frames[:-1].view(np.uint16)
            keep[:, :width] = True          # cell 0 at every episode: the episodes a map was taken at
        e, i = np.nonzero(keep)
        parts.append(pa.table({"episode": pa.array(e.astype(np.int32)), "map": pa.array([kind] * len(e)),
                               "teacher": pa.array(np.full(len(e), -1 if kind in ("v", "policy") else 0, np.int8)),
                               "cell": pa.array((i // width).astype(np.int32)),
                               "action": pa.array(np.where(width == 4, i % 4, -1).astype(np.int8)),
                               "value": pa.array(frames[e, i])}))
    t = pa.concat_tables(parts)
    return pa.table({**keys(key, t.num_rows), **{c: t.column(c) for c in t.column_names}})


def write(table: pa.Table, path: Path, **options) -> float:
    times = []
    for _ in range(3):
        t = time.perf_counter()
        pq.write_table(table, path, compression="zstd", compression_level=3, **options)
        times.append(time.perf_counter() - t)
    return min(times)


def timed(fn) -> float:
    times = []
    for _ in range(5):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3


def main() -> int:
    import duckdb
    cfg = load_config("exp3")
    mem = MemorySink()
    run(cfg, mem)
    maps, n, steps = tables(mem), mem.meta.env.maze.size, mem.info["total_steps"]
    key = S.key_values(cfg, run_id_for(cfg))
    episode, cell = len(mem.episodes) // 2, (n // 2) * n + n // 2
    tmp = Path(tempfile.mkdtemp(prefix="bench-maps-"))
    layouts = {"lists": lists_table(maps, key, n), "long": long_table(maps, key, False),
               "changes": long_table(maps, key, True)}
    print(f"Exp 3 default, seed 0: {steps:,} steps, {len(mem.episodes)} episodes, maze {n}x{n}; cell {cell}, "
          f"episode {episode}")
    print(f"{'layout':9}{'rows':>11}{'B/step':>8}{'write ms':>10}   DuckDB ms: cell@ep  map@ep  cell series"
          f"   polars ms: cell@ep  map@ep  cell series")
    con = duckdb.connect()
    for name, table in layouts.items():
        path = tmp / f"{name}.parquet"
        options = {"row_group_size": 64} if name == "lists" else {"row_group_size": 1 << 20}
        wall = write(table, path, **options)
        f = f"'{path}'"
        if name == "lists":
            sql = (f"select values[{cell + 1}] from {f} where map = 'trust' and teacher = 0 and episode = {episode}",
                   f"select values from {f} where map = 'trust' and teacher = 0 and episode = {episode}",
                   f"select episode, values[{cell + 1}] from {f} where map = 'trust' and teacher = 0 order by episode")
            lf = pl.scan_parquet(path).filter((pl.col("map") == "trust") & (pl.col("teacher") == 0))
            pol = (lambda: lf.filter(pl.col("episode") == episode).select(pl.col("values").list.get(cell)).collect(),
                   lambda: lf.filter(pl.col("episode") == episode).select("values").collect(),
                   lambda: lf.select("episode", pl.col("values").list.get(cell)).collect())
        else:
            trust = f"(select * from {f} where map = 'trust' and teacher = 0)"
            last = "episode <=" if name == "changes" else "episode ="
            sql = (f"select arg_max(value, episode) from {trust} where cell = {cell} and {last} {episode}",
                   f"select cell, arg_max(value, episode) from {trust} where {last} {episode} group by cell",
                   f"select e.episode, c.value from (select distinct episode from {trust} where cell = 0) e "
                   f"asof join (select * from {trust} where cell = {cell}) c on c.episode <= e.episode order by 1")
            lf = pl.scan_parquet(path).filter((pl.col("map") == "trust") & (pl.col("teacher") == 0))
            cmp = (pl.col("episode") <= episode) if name == "changes" else (pl.col("episode") == episode)
            pol = (lambda: lf.filter((pl.col("cell") == cell) & cmp).sort("episode").select(pl.col("value").last()).collect(),
                   lambda: lf.filter(cmp).group_by("cell").agg(pl.col("value").sort_by("episode").last()).collect(),
                   lambda: lf.filter(pl.col("cell") == 0).select("episode").unique().sort("episode").join_asof(
                       lf.filter(pl.col("cell") == cell).select("episode", "value").sort("episode"),
                       on="episode").collect())
        d = [timed(lambda q=q: con.sql(q).fetchall()) for q in sql]
        p = [timed(q) for q in pol]
        print(f"{name:9}{table.num_rows:>11,}{path.stat().st_size / steps:>8.2f}{wall * 1e3:>10.0f}   "
              f"{d[0]:>17.1f}{d[1]:>8.1f}{d[2]:>13.1f}   {p[0]:>17.1f}{p[1]:>8.1f}{p[2]:>13.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
