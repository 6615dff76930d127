"""Engine benchmark (`make bench`): compiled kernel vs the same step in plain Python, side by side.

Prints steps/s of the numba kernel and of ``tests/reference.py::python_steps`` (the test oracle) on the default
60x60 maze, the ratio, and the wall time of a whole no-teacher run. Then runs the logging
benchmark if present. Figures, not assertions: nothing here fails on a slow machine.
"""

from __future__ import annotations

import argparse
import os
import runpy
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))  # the plain-Python reference step lives beside the tests

from reference import python_steps  # noqa: E402
from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.engine.runner import Engine, NullSink, run  # noqa: E402


def kernel_rate(cfg, min_steps: int) -> tuple[float, int]:
    """Steps/s of the kernel alone (episode after episode on one engine), timing only kernel calls."""
    eng = Engine.build(cfg)
    eng.step()  # compile / load the cache outside the timing
    steps, elapsed, episode = 0, 0.0, 0
    while steps < min_steps:
        eng.arrays["behaviour"][:] = eng.teachers.behaviours(episode)
        t0 = time.perf_counter()
        written, ended = eng.step()
        elapsed += time.perf_counter() - t0
        steps += written
        episode += int(ended)
    return steps / elapsed, steps


def python_rate(cfg, n_steps: int) -> float:
    eng = Engine.build(cfg)
    done, t0 = 0, time.perf_counter()
    while done < n_steps:
        done += len(python_steps(eng, n_steps - done))
    return done / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--kernel-steps", type=int, default=3_000_000, help="steps timed per kernel case")
    ap.add_argument("--python-steps", type=int, default=20_000, help="steps timed per plain-Python case")
    ap.add_argument("--skip-logging", action="store_true", help="do not run bench/bench_logging.py")
    args = ap.parse_args()

    cases = [
        ("sparsity 0   (default reading)", load_config("exp3", sparsity=0.0)),
        ("sparsity 0   (literal reading: H+trust update on every sample)",
         load_config("exp3", sparsity=0.0, sets=["reading.no_feedback=zero", "reading.td_gate=none"])),
        ("sparsity 0.6 (default reading)", load_config("exp3", sparsity=0.6)),
        ("no teacher", load_config("none")),
    ]
    print(f"machine: {os.cpu_count()} cores, numpy {np.__version__}; maze 60x60 dfs, batch 10, one thread")
    print(f"{'case':64} {'kernel steps/s':>15} {'python steps/s':>15} {'ratio':>8}")
    for label, cfg in cases:
        k_rate, _ = kernel_rate(cfg, args.kernel_steps)
        p_rate = python_rate(cfg, args.python_steps)
        print(f"{label:64} {k_rate:15,.0f} {p_rate:15,.0f} {k_rate / p_rate:7.0f}x")

    cfg = load_config("none")
    run(load_config("none", sets=["train.max_episodes=1"]))  # warm the compile cache
    t0 = time.perf_counter()
    result = run(cfg, NullSink())
    wall = time.perf_counter() - t0
    print(f"\nwhole no-teacher run (preset none, seed 0): {result.total_steps:,} steps, {result.episodes} episodes, "
          f"{wall:.2f} s ({result.total_steps / wall / 1e6:.2f} M steps/s), status {result.status}  [target <= 5 s]")
    for sp in (0.0, 0.6):
        t0 = time.perf_counter()
        result = run(load_config("exp3", sparsity=sp), NullSink())
        wall = time.perf_counter() - t0
        print(f"whole exp3 run, sparsity {sp}: {result.total_steps:,} steps, {result.episodes} episodes, {wall:.2f} s")

    logging_bench = Path(__file__).with_name("bench_logging.py")
    if logging_bench.exists() and not args.skip_logging:
        print()
        sys.argv = [str(logging_bench)]
        runpy.run_path(str(logging_bench), run_name="__main__")


if __name__ == "__main__":
    main()
