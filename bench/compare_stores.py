"""Two stores of the same grid, table by table: the check that a refactor changed no result.

    python bench/compare_stores.py dump STORE OUT.parquet-folder   # with the code that wrote STORE
    python bench/compare_stores.py compare DUMP_A DUMP_B [--claims A.csv B.csv]

``dump`` reads every complete run's steps, episodes and maps through that version's own
``tirl_logging`` readers (a shared run reads as the run it stands for) and writes each table, sorted
by run and row, to ``OUT/<table>.parquet``; run the dump of each store with the code that wrote it, so
the comparison does not depend on one version reading the other's layout. ``compare`` checks the two
dumps for the same run ids and, per table, equal values on the columns both hold (``wall_time_s`` and
other timing columns dropped), and names the columns only one side has. With ``--claims`` it also
compares two ``claims.csv`` files (every column but timings). Exit 0 when everything is equal.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import polars as pl

TABLES = ("steps", "episodes", "maps")
SORT = {"steps": ["run_id", "global_step"], "episodes": ["run_id", "episode"],
        "maps": ["run_id", "episode", "map", "teacher", "cell", "action"]}
TIMING = {"wall_time_s", "wall_clock_ms", "started", "finished", "elapsed_s"}


def dump(store_root: Path, out: Path) -> None:
    import tirl_logging
    store = tirl_logging.open_store(store_root)
    runs = store.runs()
    ids = runs.filter(pl.col("status") == "complete")["run_id"].unique().sort().to_list()
    out.mkdir(parents=True, exist_ok=True)
    for table in TABLES:
        frame = getattr(store, table)(ids).collect()
        keys = [k for k in SORT[table] if k in frame.columns]
        frame.sort(keys).write_parquet(out / f"{table}.parquet")
        print(f"{table}: {frame.height:,} rows, {len(ids)} runs", file=sys.stderr)


def compare(a: Path, b: Path) -> bool:
    same = True
    for table in TABLES:
        fa, fb = pl.read_parquet(a / f"{table}.parquet"), pl.read_parquet(b / f"{table}.parquet")
        ra, rb = set(fa["run_id"].unique()), set(fb["run_id"].unique())
        if ra != rb:
            print(f"{table}: run ids differ: {len(ra - rb)} only in A, {len(rb - ra)} only in B")
            same = False
            continue
        common = [c for c in fa.columns if c in fb.columns and c not in TIMING]
        only = sorted(set(fa.columns) ^ set(fb.columns))
        equal = fa.select(common).equals(fb.select(common))
        print(f"{table}: {fa.height:,} vs {fb.height:,} rows over {len(ra)} runs, {len(common)} common columns "
              f"{'EQUAL' if equal else 'DIFFER'}" + (f"; only one side: {', '.join(only)}" if only else ""))
        if not equal:
            for c in common:
                if not fa[c].equals(fb[c]):
                    print(f"  column {c} differs")
            same = False
    return same


def compare_claims(a: Path, b: Path) -> bool:
    fa, fb = pl.read_csv(a, infer_schema=False), pl.read_csv(b, infer_schema=False)
    common = [c for c in fa.columns if c in fb.columns and c not in TIMING]
    equal = fa.select(common).equals(fb.select(common))
    print(f"claims: {fa.height} vs {fb.height} rows, {len(common)} common columns {'EQUAL' if equal else 'DIFFER'}")
    return equal


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("dump")
    d.add_argument("store", type=Path)
    d.add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--claims", nargs=2, type=Path)
    args = p.parse_args(argv)
    if args.command == "dump":
        dump(args.store, args.out)
        return 0
    ok = compare(args.a, args.b)
    if args.claims:
        ok = compare_claims(*args.claims) and ok
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
