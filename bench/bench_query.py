"""Time and peak memory of `tirl query`'s SQL over a store: every view's `select * from <view> limit
20`, whole-store and one-run queries, and every worked question of docs/queries.sql.

    python bench/make_store.py 1370 --out /tmp/store-full     # once: a store of the full grid's shape
    python bench/bench_query.py --store /tmp/store-full
    git show <rev>:tirl_logging/query.py > /tmp/old_query.py; git show <rev>:docs/queries.sql > /tmp/old.sql
    python bench/bench_query.py --store /tmp/store-full --baseline /tmp/old_query.py --baseline-sql /tmp/old.sql

Each query runs in a fresh process, as `tirl query` would: ``connect`` (list and check the store,
build the views) then the statement, its result fetched as a polars DataFrame. Printed per query:
the wall and CPU time of the statement (all of DuckDB's threads: on a busy machine CPU time moves
less than wall time), the wall and CPU time of connect, the whole process's CPU time (the
interpreter's start and imports included: on an idle machine about the command's wall time), the
process's peak RSS (its ``ru_maxrss``: the
interpreter, polars, DuckDB and the store listing included, ~150 MB before any query), the rows. A
process runs under an address-space cap (``--memory-cap``) and a timeout, in a temporary working
folder that is removed after (DuckDB spills into ``<cwd>/.tmp`` when a connection lets it: the
folder's size is printed). With ``--baseline``, the same queries also run on another version of
``tirl_logging/query.py``, interleaved with this one's, and the ratios are printed side by side
(the machine's load average too: on a shared machine only the ratios compare).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tirl_logging.query import VIEWS, split_statements  # noqa: E402

QUESTIONS = ROOT / "docs" / "queries.sql"

# The child: connect, run one statement, report. argv: store, sql, module file ("" = this tree's).
CHILD = r"""
import importlib.util, json, resource, sys, time
sys.path.insert(0, sys.argv[4])
store, sql, module = sys.argv[1], sys.argv[2], sys.argv[3]
if module:
    spec = importlib.util.spec_from_file_location("tirl_logging._bench_baseline", module)
    Q = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(Q)
else:
    from tirl_logging import query as Q
out = {}
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
try:
    t, c = time.perf_counter(), cpu()
    try:
        con = Q.connect(store, views=False)   # as tirl query connects
    except TypeError:                         # a baseline without lazy views
        con = Q.connect(store)
    out["connect_s"], out["connect_cpu_s"] = time.perf_counter() - t, cpu() - c
    t, c = time.perf_counter(), cpu()
    results = Q.run_sql(con, sql)
    out["query_s"], out["query_cpu_s"] = time.perf_counter() - t, cpu() - c
    out["rows"] = sum(r.height for _, r in results if r is not None)
    out["status"] = "ok"
except BaseException as exc:  # noqa: BLE001 - reported, never raised: the parent prints one line
    out["status"] = " ".join(str(exc).split())[:160] or type(exc).__name__
r = resource.getrusage(resource.RUSAGE_SELF)
out["cpu_s"], out["rss_mb"] = r.ru_utime + r.ru_stime, r.ru_maxrss / 1024
print("BENCH " + json.dumps(out))
"""


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def folder_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def run_one(store: str, sql: str, module: str, timeout: float, cap_gb: float) -> dict:
    """One query in a fresh process (an address-space cap, a timeout, a scratch working folder)."""
    def limits():
        cap = int(cap_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    scratch = Path(tempfile.mkdtemp(prefix="bench-query-"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(ROOT / ".numba_cache")}
    t = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-I", "-c", CHILD, store, sql, module, str(ROOT)], cwd=scratch,
                              capture_output=True, text=True, timeout=timeout, preexec_fn=limits, env=env)
        found = proc.stdout.rpartition("BENCH ")[2].strip() if "BENCH " in proc.stdout else ""  # (a progress bar)
        out = json.loads(found) if found else {"status": f"exit {proc.returncode}: "
                                                         f"{' '.join(proc.stderr.split())[-160:]}"}
    except subprocess.TimeoutExpired:
        out = {"status": f"timeout after {timeout:g} s"}
    out["wall_s"] = time.perf_counter() - t
    out["spilled_mb"] = folder_mb(scratch)
    shutil.rmtree(scratch, ignore_errors=True)
    return out


def run_cli(store: str, sql: str, timeout: float) -> dict:
    """``tirl query SQL --out STORE`` end to end (interpreter start, imports, connect, statement,
    printing): its wall time, CPU time and peak RSS (``wait4``: this child's own), in a scratch folder."""
    tirl = Path(sys.executable).with_name("tirl")
    scratch = Path(tempfile.mkdtemp(prefix="bench-cli-"))
    t = time.perf_counter()
    proc = subprocess.Popen([str(tirl), "query", sql, "--out", store], cwd=scratch, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + timeout
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.monotonic() > deadline:
            proc.kill()
            pid, status, usage = os.wait4(proc.pid, 0)
            break
        time.sleep(0.005)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace")
    shutil.rmtree(scratch, ignore_errors=True)
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime, "rss_mb": usage.ru_maxrss / 1024,
            "status": "ok" if proc.returncode == 0 else f"exit {proc.returncode}: {' '.join(err.split())[-120:]}"}


def cell(out: dict) -> str:
    if out["status"] != "ok":
        return f"{'':>8} {'':>8} {'':>8} {'':>8} {'':>8} {'':>7} {'':>9}  {out['status']}"
    spill = f"  spilled {out['spilled_mb']:.0f} MB" if out["spilled_mb"] > 0.5 else ""
    return (f"{out['query_s']:8.3f} {out['query_cpu_s']:8.2f} {out['connect_s']:8.2f} {out.get('connect_cpu_s', 0):8.2f} "
            f"{out['cpu_s']:8.2f} {out['rss_mb']:7.0f} {out['rows']:9,}{spill}")


def queries(store: str, sql_file: Path) -> list[tuple[str, str]]:
    """(name, SQL): every view's LIMIT 20, whole-store and one-run questions, the worked questions."""
    import duckdb
    con = duckdb.connect()
    one = con.execute(
        "select run_id from read_json(?) where status = 'complete' and experiment = 'exp3' and key.sparsity = 0.6 "
        "order by run_id limit 1", [f"{store}/exp3/*/run.json"]).fetchall()
    rid = one[0][0] if one else ""
    out = [(f"{view} limit 20", f"select * from {view} limit 20") for view in VIEWS]
    out += [("count(*) steps", "select count(*) from steps"),
            ("one run: steps aggregate", f"select count(*), avg(trust_t0) from steps where run_id = '{rid}'"),
            ("one run: steps limit 20", f"select * from steps where run_id = '{rid}' limit 20"),
            ("one run: trust map ep 50", f"select cell, value from maps where run_id = '{rid}' and map = 'trust' "
                                         "and teacher = 0 and episode = 50")]
    out += [(title.split(":")[0], body) for title, body in split_statements(sql_file.read_text())]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--store", required=True, help="store root (bench/make_store.py makes one)")
    p.add_argument("--baseline", help="another tirl_logging/query.py to run side by side")
    p.add_argument("--baseline-sql", help="the worked questions for the baseline (default: docs/queries.sql)")
    p.add_argument("--only", help="run only the queries whose name contains this")
    p.add_argument("--timeout", type=float, default=120, help="seconds per query (default 120)")
    p.add_argument("--memory-cap", type=float, default=6, help="address space per process, GB (default 6)")
    p.add_argument("--cli", type=int, default=0, metavar="N",
                   help="also time `tirl query` end to end, N times, on the LIMIT 20, count(*) and one-run queries")
    args = p.parse_args(argv)
    store = str(Path(args.store).resolve())
    mine = [q for q in queries(store, QUESTIONS) if not args.only or args.only in q[0]]
    theirs = dict(queries(store, Path(args.baseline_sql)) if args.baseline_sql else mine)
    print(f"store {store}; {load()}; cap {args.memory_cap:g} GB, timeout {args.timeout:g} s")
    head = (f"{'query':28} {'query s':>8} {'q. cpu s':>8} {'conn. s':>8} {'c. cpu s':>8} {'cpu s':>8} {'RSS MB':>7} "
            f"{'rows':>9}")
    print(head + (f"   | baseline{'':20} | ratio (time, RSS)" if args.baseline else ""))
    for name, sql in mine:
        out = run_one(store, sql, "", args.timeout, args.memory_cap)
        line = f"{name[:28]:28} {cell(out)}"
        if args.baseline:
            old_sql = theirs.get(name, sql)
            old = run_one(store, old_sql, str(Path(args.baseline).resolve()), args.timeout, args.memory_cap)
            line += f"   | {cell(old)}"
            if old["status"] == "ok" and out["status"] == "ok":
                line += f" | {old['query_s'] / max(out['query_s'], 1e-3):.1f}x, {old['rss_mb'] / out['rss_mb']:.1f}x"
        print(line, flush=True)
    if args.cli:
        print(f"\ntirl query end to end (best of {args.cli}: wall s, CPU s, peak RSS MB); {load()}")
        for name, sql in mine:
            if "limit 20" not in name and "count(*)" not in name and not name.startswith("one run"):
                continue
            runs = [run_cli(store, sql, args.timeout) for _ in range(args.cli)]
            ok = [r for r in runs if r["status"] == "ok"]
            if not ok:
                print(f"{name[:28]:28} {runs[0]['status']}")
                continue
            print(f"{name[:28]:28} {min(r['wall_s'] for r in ok):8.2f} {min(r['cpu_s'] for r in ok):8.2f} "
                  f"{max(r['rss_mb'] for r in ok):7.0f}", flush=True)
    print(load())
    return 0


if __name__ == "__main__":
    sys.exit(main())
