"""Ray executor overhead against local processes on the quick reproduce grid, side by side.

Usage: python bench/bench_ray.py [--set maze.size=30 ...] [--jobs 2]
Both executors run the same points with the same sinks into two fresh stores; the tables are
identical (tests/test_sweep_ray.py), so the difference is scheduling, start-up and transport.
"""

from __future__ import annotations

import argparse
import functools
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import tirl_logging  # noqa: E402
from tirl_core.experiments.executors.local import LocalExecutor  # noqa: E402
from tirl_core.experiments.executors.ray_cluster import RayExecutor  # noqa: E402
from tirl_core.experiments.reproduce import reproduction_points  # noqa: E402
from tirl_core.experiments.sweep import run_sweep  # noqa: E402


def sweep_all(root: Path, executor: str, jobs: int, sets: list[str]) -> tuple[float, int]:
    store = tirl_logging.open_store(root, create=True)
    points = reproduction_points(quick=True, sets=sets)
    factory = functools.partial(tirl_logging.make_run_sink, str(root.resolve()), parquet=True)
    t0 = time.perf_counter()
    result = run_sweep(points, LocalExecutor(jobs) if executor == "local" else RayExecutor(), sink_factory=factory,
                       is_complete=functools.partial(tirl_logging.is_complete_in, store.root),
                       lock=functools.partial(tirl_logging.run_lock, str(root.resolve())))
    assert not result.failed, result.failed[:3]
    return time.perf_counter() - t0, len(points)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--jobs", type=int, default=os.cpu_count())
    args = ap.parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    tmp = Path(tempfile.mkdtemp(prefix="tirl-bench-ray-"))
    try:
        local_s, n = sweep_all(tmp / "local", "local", args.jobs, args.sets)
        t0 = time.perf_counter()
        import ray
        ray.init(num_cpus=args.jobs, include_dashboard=False, log_to_driver=False)
        ray_start = time.perf_counter() - t0
        ray_s, _ = sweep_all(tmp / "ray", "ray", args.jobs, args.sets)
        ray.shutdown()
        print(f"quick reproduce grid: {n} runs, {args.jobs} CPUs {' '.join(args.sets)}")
        print(f"{'executor':24} {'wall s':>8} {'ratio':>7}")
        print(f"{'local processes':24} {local_s:8.1f} {1.0:7.2f}")
        print(f"{'ray (cluster running)':24} {ray_s:8.1f} {ray_s / local_s:7.2f}")
        print(f"{'ray incl. ray.init':24} {ray_s + ray_start:8.1f} {(ray_s + ray_start) / local_s:7.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
