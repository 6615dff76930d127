"""Logging cost, side by side: null sink vs Parquet + Rerun, bytes per step per table, a store scan.

    python bench/bench_logging.py                 # Exp 3 sp0.6 and the no-teacher preset on 60x60, 100-run scan
    python bench/bench_logging.py --repeats 5 --scan-runs 0 --keep /tmp/bench-store
    python bench/bench_logging.py --repeats 5 --scan-runs 0 --presets --sweep-runs 24   # the sweep case only
    python bench/bench_logging.py --repeats 7 --scan-runs 0 --sweep-runs 0 --breakdown   # where the CPU goes

A sweep case (``--sweep-runs``, default 24 Exp 3 runs: sparsities 0.2-0.8 x seeds, ``--jobs 2``) runs the
same grid through ``run_sweep`` on a pool of worker processes with the null sink and with Parquet + Rerun
into a fresh store, interleaved; its CPU is the workers' (``RUSAGE_CHILDREN``), pool start-up included in
both.

Bytes per step are also measured for Exp 2 and Exp 4 at sparsity 0.6 (one logged run each).

Wall times are the minimum over repeats, null and logged runs interleaved (so a burst of load on a
shared machine hits both); the logged run includes everything up to the folder renamed into place.
CPU is the process's user + system time (all threads: the Parquet writer and Rerun's encoders run
beside the kernel), which a busy machine inflates less than wall time. The machine's load average
is printed: on 2 cores, other processes make the background writers wait and the wall ratio grow.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import polars as pl  # noqa: E402

import tirl_logging  # noqa: E402
from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.engine.runner import NullSink, run, run_id_for  # noqa: E402
from tirl_core.experiments.executors.local import LocalExecutor  # noqa: E402
from tirl_core.experiments.sweep import expand_grid, run_sweep  # noqa: E402


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def timed(cfg, sink) -> tuple[float, float, float, object]:
    """(wall, process CPU, main-thread CPU, result) of one run."""
    c, m, t = cpu_seconds(), time.thread_time(), time.perf_counter()
    result = run(cfg, sink)
    return time.perf_counter() - t, cpu_seconds() - c, time.thread_time() - m, result


PRESETS = {"exp3 sp0.6": ("exp3", 0.6), "none": ("none", None), "exp2 sp0.6": ("exp2", 0.6),
           "exp4 sp0.6": ("exp4", 0.6)}
TABLES = ("steps.parquet", "episodes.parquet", "maps.parquet", "recording.rrd")


def sizes(cfg, root: Path) -> dict:
    """Bytes per step of each file of one logged run of cfg (run once if it is not in root yet)."""
    rid = run_id_for(cfg)
    store = tirl_logging.open_store(root) if root.exists() else None
    if store is None or not store.is_complete(rid, cfg.experiment):
        run(cfg, tirl_logging.make_run_sink(root))
        store = tirl_logging.open_store(root)
    steps = store.manifest(rid)["total_steps"]
    return {p.name: p.stat().st_size / steps for p in store.run_dir(rid).iterdir() if p.name in TABLES}


def compare(preset: str, repeats: int, root: Path) -> dict:
    cfg = load_config(PRESETS[preset][0], sparsity=PRESETS[preset][1])
    rows = {"null": [], "parquet": [], "rerun": [], "both": []}
    # null and both run back to back in every repeat, so a pair meets about the same load
    sinks = {"null": NullSink, "both": lambda: tirl_logging.make_run_sink(root),
             "parquet": lambda: tirl_logging.make_run_sink(root, rerun=False),
             "rerun": lambda: tirl_logging.make_run_sink(root, parquet=False)}
    result = None
    for _ in range(repeats):
        for name, make in sinks.items():
            wall, cpu, main, result = timed(cfg, make())
            rows[name].append((wall, cpu, main))
    best = {k: tuple(min(r[i] for r in v) for i in range(3)) for k, v in rows.items()}
    return {"preset": preset, "steps": result.total_steps, "episodes": result.episodes, "best": best,
            "median": {k: statistics.median(r[0] for r in v) for k, v in rows.items()},
            "median_cpu": {k: statistics.median(r[1] for r in v) for k, v in rows.items()},
            "paired_cpu": statistics.median(b[1] / n[1] for b, n in zip(rows["both"], rows["null"])),
            # each repeat's both / null: the two runs of a pair meet about the same load
            "paired": statistics.median(b[0] / n[0] for b, n in zip(rows["both"], rows["null"])),
            "bytes": sizes(cfg, root.with_name(root.name + "-sizes"))}


# Where a logged run's CPU goes: each sink of make_run_sink with parts of it off, against the null run
# of the same repeat. Every part is the difference of two neighbours below (``PARTS``).
SINK_PARTS = {
    "null": None,
    "run folder": dict(parquet=False, rerun=False),   # manifest, maze.json, progress.json, rename, catalog
    "parquet, no maps": dict(rerun=False, parquet_options={"tables": ("steps", "episodes")}),
    "parquet": dict(rerun=False),
    "rerun, no step data": dict(parquet=False, rerun_options={"step_budget": 0, "agent_budget": 0}),
    "rerun, no trajectories": dict(parquet=False, rerun_options={"step_budget": 0}),
    "rerun": dict(parquet=False),
    "both": {},
}
PARTS = (   # (what, the variant with it, the variant without it)
    ("run folder: manifest, maze.json, progress.json, rename, catalog", "run folder", "null"),
    ("Parquet steps + episodes tables", "parquet, no maps", "run folder"),
    ("Parquet maps table", "parquet", "parquet, no maps"),
    ("Rerun: recording start, per-episode maps and curves", "rerun, no step data", "run folder"),
    ("Rerun: agent points per step", "rerun, no trajectories", "rerun, no step data"),
    ("Rerun: trajectories", "rerun", "rerun, no trajectories"),
    ("both at once beyond the sum of the two (contention)", "both", "parquet"),
)


def breakdown(preset: str, repeats: int, root: Path) -> dict[str, tuple[float, float]]:
    """Median (wall, process CPU) of each SINK_PARTS variant over interleaved repeats."""
    cfg = load_config(PRESETS[preset][0], sparsity=PRESETS[preset][1])
    rows: dict[str, list] = {name: [] for name in SINK_PARTS}
    for i in range(repeats):
        for name, options in SINK_PARTS.items():
            sink = NullSink() if options is None else tirl_logging.make_run_sink(root / f"{i}-{len(rows[name])}-"
                                                                                 f"{name.replace(' ', '')}", **options)
            wall, cpu, _, _ = timed(cfg, sink)
            rows[name].append((wall, cpu))
    return {name: (statistics.median(r[0] for r in v), statistics.median(r[1] for r in v)) for name, v in rows.items()}


def print_breakdown(preset: str, parts: dict[str, tuple[float, float]]) -> None:
    null_wall, null_cpu = parts["null"]
    print(f"\nwhere the logged CPU goes, {preset} (medians; null run {null_wall * 1e3:.0f} ms wall, "
          f"{null_cpu * 1e3:.0f} ms CPU; both sinks +{(parts['both'][1] - null_cpu) * 1e3:.0f} ms CPU)")
    for what, with_it, without in PARTS:
        extra = parts[with_it][1] - parts[without][1]
        if with_it == "both":   # both - parquet - (rerun - run folder): what neither sink costs alone
            extra -= parts["rerun"][1] - parts["run folder"][1]
        print(f"  {what:58}{extra * 1e3:>+8.1f} ms CPU{extra / null_cpu * 100:>+7.0f} % of the null run")


SWEEP_SPARSITIES = (0.2, 0.4, 0.6, 0.8)


def null_sink(**_options) -> NullSink:
    return NullSink()


def never_complete(_point) -> bool:
    return False


@contextlib.contextmanager
def no_lock(_point):
    yield True


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def sweep_case(n_runs: int, jobs: int, repeats: int, tmp: Path) -> dict:
    """Wall and worker CPU of a ``jobs``-process sweep of n Exp 3 runs, null sink vs Parquet + Rerun."""
    seeds = range(-(-n_runs // len(SWEEP_SPARSITIES)))
    points = expand_grid(["exp3"], SWEEP_SPARSITIES, seeds)[:n_runs]
    rows = {"null": [], "both": []}
    for i in range(repeats):
        for name in rows:
            root = tmp / f"sweep-{i}"
            if name == "null":
                store = dict(sink_factory=null_sink, is_complete=never_complete, lock=no_lock)
            else:
                tirl_logging.open_store(root, create=True)
                store = dict(sink_factory=functools.partial(tirl_logging.make_run_sink, str(root)),
                             is_complete=functools.partial(tirl_logging.is_complete_in, str(root)),
                             lock=functools.partial(tirl_logging.run_lock, str(root)))
            c, t = children_cpu(), time.perf_counter()
            result = run_sweep(points, LocalExecutor(jobs), **store)
            rows[name].append((time.perf_counter() - t, children_cpu() - c))
            assert not result.failed, result.failed[0].error
        shutil.rmtree(tmp / f"sweep-{i}", ignore_errors=True)
    med = {k: tuple(statistics.median(r[j] for r in v) for j in range(2)) for k, v in rows.items()}
    return {"runs": len(points), "jobs": jobs, "median": med,
            "paired": statistics.median(b[0] / n[0] for b, n in zip(rows["both"], rows["null"])),
            "paired_cpu": statistics.median(b[1] / n[1] for b, n in zip(rows["both"], rows["null"]))}


SCAN_GUARD = ["train.max_episodes=400", "train.step_cut_factor=20"]  # bounds a run that never converges


def build_scan_store(root: Path, n_runs: int) -> float:
    """n complete runs (exp1 and exp3 on 60x60, sparsities 0.2-1.0, seeds), Parquet only. A guard
    caps episodes (400) and episode length (20 size^2): some seeds of exp3 at sparsity 1.0 never
    converge (100 M steps and counting), which would time the engine, not the scan."""
    t = time.perf_counter()
    plan = [(p, sp, seed) for seed in range(n_runs) for p in ("exp3", "exp1") for sp in (0.2, 0.4, 0.6, 0.8, 1.0)]
    done = set(tirl_logging.open_store(root).runs(status="complete")["run_id"]) if root.exists() else set()
    for preset, sp, seed in plan[:n_runs]:
        cfg = load_config(preset, sets=SCAN_GUARD, sparsity=sp, seed=seed)
        if run_id_for(cfg) not in done:
            run(cfg, tirl_logging.make_run_sink(root, rerun=False))
    return time.perf_counter() - t


def scan_query(root: Path) -> pl.DataFrame:
    """A typical cross-run question: mean episode length per experiment and sparsity, episodes 0-50."""
    store = tirl_logging.open_store(root)  # a fresh store: manifests and footers are read again
    return (store.episodes(sort=False).filter(pl.col("episode") <= 50)
            .group_by("experiment", "sparsity").agg(pl.col("length").mean(), pl.len()).collect())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--presets", nargs="*", default=["exp3 sp0.6", "none"], choices=list(PRESETS))
    p.add_argument("--sweep-runs", type=int, default=24, help="Exp 3 runs of the sweep case (0: none)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes of the sweep case")
    p.add_argument("--scan-runs", type=int, default=100)
    p.add_argument("--keep", help="folder for the scan store (reused when it exists; default: a temp folder)")
    p.add_argument("--breakdown", action="store_true",
                   help="also time each preset with parts of the sinks off: where the logged CPU goes")
    args = p.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-logging-"))
    try:
        print(f"load average at start: {', '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
        t = time.perf_counter()
        run(load_config("exp3", sets=["maze.size=12", "teachers.0.zones.0.edge=4"]),
            tirl_logging.make_run_sink(tmp / "warm"))  # compile the kernel, start Rerun once
        print(f"warm-up (kernel compile or cache load, first Rerun recording of the process): "
              f"{time.perf_counter() - t:.2f} s\n")
        results = [compare(preset, args.repeats, tmp / preset) for preset in args.presets]
        print(f"{'60x60 preset':14}{'steps':>11}{'episodes':>9}{'null s':>9}{'parquet':>9}{'rerun':>9}"
              f"{'both':>9}{'ratio':>7}{'median':>8}{'paired':>8}{'cpu':>7}{'cpu med':>8}{'p.cpu':>7}{'main':>7}")
        for r in results:
            b, m = r["best"], r["median"]
            print(f"{r['preset']:14}{r['steps']:>11,}{r['episodes']:>9}{b['null'][0]:>9.3f}{b['parquet'][0]:>9.3f}"
                  f"{b['rerun'][0]:>9.3f}{b['both'][0]:>9.3f}{b['both'][0] / b['null'][0]:>7.2f}"
                  f"{m['both'] / m['null']:>8.2f}{r['paired']:>8.2f}{b['both'][1] / b['null'][1]:>7.2f}"
                  f"{r['median_cpu']['both'] / r['median_cpu']['null']:>8.2f}{r['paired_cpu']:>7.2f}"
                  f"{b['both'][2] / b['null'][2]:>7.2f}")
        print("ratio = best logged / best null wall time (both sinks); median = the same on medians; paired = "
              "median over repeats of (logged / null) of the same repeat; cpu = best "
              "process CPU (all threads), cpu med = on medians, p.cpu = paired; main = main-thread CPU, what the "
              "ratio tends to when the writer threads have a core of their own")
        if args.breakdown:
            for preset in args.presets:
                print_breakdown(preset, breakdown(preset, args.repeats, tmp / f"parts-{preset.replace(' ', '')}"))
        if args.sweep_runs:
            sw = sweep_case(args.sweep_runs, args.jobs, args.repeats, tmp)
            (nw, nc), (bw, bc) = sw["median"]["null"], sw["median"]["both"]
            print(f"\nsweep of {sw['runs']} Exp 3 runs (sparsity {', '.join(map(str, SWEEP_SPARSITIES))}), --jobs "
                  f"{sw['jobs']}, median of {args.repeats}: null {nw:.2f} s wall / {nc:.2f} s CPU, Parquet + Rerun "
                  f"{bw:.2f} s / {bc:.2f} s: wall {bw / nw:.2f}x (paired {sw['paired']:.2f}), "
                  f"CPU {bc / nc:.2f}x (paired {sw['paired_cpu']:.2f})")
        if not results:
            print(f"load average at end: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
            return 0
        print(f"\n{'bytes per step':14}" + "".join(f"{t:>18}" for t in TABLES))
        per_table = {r["preset"]: r["bytes"] for r in results}
        for preset in PRESETS:  # the other presets: one logged run each, for their bytes per step
            if preset not in per_table:
                name, sparsity = PRESETS[preset]
                per_table[preset] = sizes(load_config(name, sparsity=sparsity), tmp / "sizes")
        for preset, b in per_table.items():
            print(f"{preset:14}" + "".join(f"{b.get(t, float('nan')):>18.2f}" for t in TABLES))
        print("targets: steps <= 3.0 B/step with a teacher (Exp 2-4 sp0.6), <= 1.2 without; maps and rrd <= 10 on "
              "Exp 3; wall and CPU <= 1.5x (Exp 3), <= 1.15x (no teacher); a --jobs 2 sweep of 24 Exp 3 runs <= 1.4x")
        if args.scan_runs:
            root = Path(args.keep) if args.keep else tmp / "scan"
            built = build_scan_store(root, args.scan_runs)
            n = tirl_logging.open_store(root).runs(status="complete").height
            times = []
            for _ in range(5):
                t = time.perf_counter()
                out = scan_query(root)
                times.append(time.perf_counter() - t)
            print(f"\nscan of a {n}-run store (built in {built:.1f} s): episodes <= 50, mean length per experiment "
                  f"x sparsity ({out.height} groups): median {statistics.median(times) * 1e3:.0f} ms, "
                  f"best {min(times) * 1e3:.0f} ms (fresh Store each time: manifests, footers, scan)")
        print(f"load average at end: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
