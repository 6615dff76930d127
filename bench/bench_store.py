"""What the store's own bookkeeping costs at cluster scale: listing, `tirl runs`, a key-filtered query
and a sweep's resume over synthetic stores (bench/make_store.py --small), with and without the catalog.

    python bench/make_store.py 10000 --small --from <a store of real runs> --out /tmp/s10k
    python bench/bench_store.py /tmp/s10k [/tmp/s100k ...]

Per store, each in a fresh process (what a person waits for), in this order:
  reindex       ``tirl store reindex``: every folder checked, the catalog written (= a listing with no catalog)
  cold listing  ``Store(root).runs()`` in a new process, from the catalog (the interpreter's start-up excluded)
  warm listing  the same call again in that process
  tirl runs     ``tirl runs --limit 20``, wall time of the whole command (start-up included)
  query         ``tirl query`` of one experiment and seed (pruned by its key filters), whole command
  resume        ``is_complete_in`` of every complete run of the store, as a resumed sweep of that complete
                grid asks it (``tirl sweep``: one call per grid point, a new ``Store`` each)
  stat floor    a bare loop of the ``lstat`` calls a listing's proof makes (``catalog.STAMPED`` of every run
                folder), nothing else: the least a listing that proves every run's files can cost
  runs view     the dashboard Runs view's data through ``Store``: ``data.store_signature`` and the runs
                table (``Store.runs()``) in a new process; its per-run metrics (every episodes file) are
                left out (``--metrics``: measured too, minutes at 100,000 runs)
``--no-reindex`` keeps the store's catalog (a reindex checks every folder: ~12 ms a run).
Times are wall seconds, median of ``--repeat`` (default 3); the load average is printed with them:
on a busy machine compare the rows of one run only.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

IN_PROCESS = r"""
import json, sys, time
t0 = time.perf_counter()
from tirl_logging.store import Store
imported = time.perf_counter()
store = Store(sys.argv[1])
runs = store.runs()
cold = time.perf_counter()
runs = store.runs()
warm = time.perf_counter()
from types import SimpleNamespace
from tirl_logging import is_complete_in
points = [SimpleNamespace(run_id=rid, experiment=exp)
          for rid, exp in runs.filter(runs["status"] == "complete").select("run_id", "experiment").rows()]
t = time.perf_counter()
done = sum(is_complete_in(sys.argv[1], p) for p in points)
resume = time.perf_counter() - t
print(json.dumps({"runs": runs.height, "cold": cold - imported, "warm": warm - cold, "resume": resume,
                  "resume_complete": done, "import": imported - t0}))
"""

RUNS_VIEW = r"""
import json, sys, time
from pathlib import Path
import dashboard.data as data
t = time.perf_counter()
signature = data.store_signature(Path(sys.argv[1]))
signed = time.perf_counter()
runs = data._SnapshotStore(sys.argv[1]).runs()
listed = time.perf_counter()
out = {"signature": signed - t, "runs_table": listed - signed}
if sys.argv[2] == "1":
    from tirl_report import metrics as report_metrics, registry
    store = data._SnapshotStore(sys.argv[1])
    registry.run_table(store, report_metrics.load_runs(store), greedy=False)
    out["metrics"] = time.perf_counter() - listed
print(json.dumps(out))
"""


STAT_FLOOR = r"""
import json, os, sys, time
from tirl_logging.catalog import STAMPED
root = sys.argv[1]
folders = [r.path + os.sep for e in os.scandir(root) if e.is_dir(follow_symlinks=False) and not e.name.startswith(".")
           for r in os.scandir(e.path) if r.is_dir(follow_symlinks=False)]
t = time.perf_counter()
for prefix in folders:
    for name in STAMPED:
        try:
            os.lstat(prefix + name)
        except OSError:
            pass
print(json.dumps({"stat_floor": time.perf_counter() - t}))
"""


def _wall(cmd: list[str]) -> float:
    t = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"bench_store: {' '.join(cmd)} failed: {out.stderr.strip()[-300:]}")
    return time.perf_counter() - t


def bench(root: Path, repeat: int, reindex: bool = True, metrics: bool = False) -> dict:
    py = sys.executable
    reindex = _wall([py, "-m", "tirl", "store", "reindex", "--out", str(root)]) if reindex else float("nan")
    inner = [json.loads(subprocess.run([py, "-c", IN_PROCESS, str(root)], cwd=ROOT, capture_output=True, text=True,
                                       check=True).stdout) for _ in range(repeat)]
    one = inner[0]
    sample = subprocess.run([py, "-c", "import sys; from tirl_logging.store import Store; r = Store(sys.argv[1]).runs()"
                             "; print(r['experiment'][0], r['seed'][0])", str(root)], cwd=ROOT, capture_output=True,
                            text=True, check=True).stdout.split()
    sql = f"select count(*) as episodes from episodes where experiment = '{sample[0]}' and seed = {sample[1]}"
    runs = [_wall([py, "-m", "tirl", "runs", "--limit", "20", "--out", str(root)]) for _ in range(repeat)]
    query = [_wall([py, "-m", "tirl", "query", sql, "--out", str(root)]) for _ in range(repeat)]
    view = [json.loads(subprocess.run([py, "-c", RUNS_VIEW, str(root), "1" if metrics else "0"], cwd=ROOT,
                                      capture_output=True, text=True, check=True).stdout) for _ in range(repeat)]
    floor = [json.loads(subprocess.run([py, "-c", STAT_FLOOR, str(root)], cwd=ROOT, capture_output=True, text=True,
                                       check=True).stdout)["stat_floor"] for _ in range(repeat)]
    med = statistics.median
    return {"runs_view_s": med(v["signature"] + v["runs_table"] for v in view), "stat_floor_s": med(floor),
            "signature_s": med(v["signature"] for v in view), "metrics_s": med(v.get("metrics", float("nan")) for v in view),
            "store": str(root), "runs": one["runs"], "reindex_s": reindex,
            "cold_listing_s": med(r["cold"] for r in inner), "warm_listing_s": med(r["warm"] for r in inner),
            "tirl_runs_s": med(runs), "query_s": med(query), "resume_s": med(r["resume"] for r in inner),
            "resume_found_complete": one["resume_complete"], "import_s": med(r["import"] for r in inner)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("stores", nargs="+", help="store roots (bench/make_store.py --small)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--no-reindex", action="store_true", help="keep the stores' catalogs (no reindex row)")
    p.add_argument("--metrics", action="store_true", help="also the Runs view's per-run metrics (every episodes file)")
    args = p.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f}; wall seconds, median of {args.repeat}")
    cols = ("runs", "reindex_s", "cold_listing_s", "warm_listing_s", "stat_floor_s", "tirl_runs_s", "query_s",
            "resume_s", "runs_view_s", "signature_s", "metrics_s", "import_s")
    print(" ".join(f"{c:>14}" for c in cols))
    for root in args.stores:
        row = bench(Path(root), args.repeat, not args.no_reindex, args.metrics)
        print(" ".join(f"{row[c]:>14.2f}" if isinstance(row[c], float) else f"{row[c]:>14}" for c in cols), flush=True)
        if row["resume_found_complete"] != row["runs"]:
            print(f"  note: resume found {row['resume_found_complete']} of {row['runs']} complete")
    print(f"load average {os.getloadavg()[0]:.1f} after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
