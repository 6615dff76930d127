"""Bitwise identity of the kernel's results across a change of the kernel (issue 26, the kernel).

``--save DIR`` runs a fixed set of configs and stores, per config, every output the run produces:
each step column (as the sink gets it), each episode summary (length, return, counters, the float32
maps) and the run's final float64 tables and RNG state, as ``DIR/<name>.npz``. ``--check DIR`` runs
the same configs and compares every array bitwise (NaN payloads included: the bytes are compared).

The set: Exp 1-4 at sparsity 0, 0.6 and 1.0 on small mazes, three seeds, and the no-teacher preset;
every reading variant; every advice model; every level of the teachers suite's error models under
each trust source; a FrozenLake run (an environment with several outcomes per action); chunks of 7
and of 1 step (a kernel call per step, as a Session makes); the paper's 60x60 maze at sparsity 0.6
(and 0 with ``--big``, stored as hashes).
A check script, not a test: it needs a baseline saved from the commit before the change.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tirl_core.engine.runner import Engine, MemorySink, _train, run_id_for  # noqa: E402
from tirl_core.experiments.teacher_suite import ADVICE, MODELS, TRUST_SOURCES  # noqa: E402
from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.spec.records import VARIANTS  # noqa: E402

SMALL = ["maze.size=20", "train.max_episodes=150"]
SUITE = ["maze.size=15", "train.max_episodes=120"]
FINAL = ("prefs", "pi", "v", "h", "h_dist", "trust", "labels", "beta", "agree", "rng", "ctx", "counters",
         "rb_i", "rb_r", "rb_f", "rb_fg", "lag_sa")


def configs(big: bool) -> list[tuple[str, tuple, bool]]:
    """(name, load_config arguments, store as hashes) of every checked run."""
    out = []
    for exp in ("exp1", "exp2", "exp3", "exp4"):
        for sp in (0.0, 0.6, 1.0):
            for seed in (0, 1, 2):
                sets = SMALL + (["train.max_episodes=240"] if exp == "exp2" else [])
                out.append((f"{exp}-sp{sp}-s{seed}", (exp, sets, sp, seed), False))
    for seed in (0, 1):
        out.append((f"none-s{seed}", ("none", SMALL, None, seed), False))
    for exp in ("exp3", "exp4"):
        for variant, sets in VARIANTS.items():
            for sp in (0.6, 1.0):
                out.append((f"{exp}-{variant}-sp{sp}", (exp, SMALL + sets, sp, 0), False))
        for advice in ADVICE:
            for sp in (0.2, 0.6, 1.0):
                out.append((f"{exp}-advice={advice}-sp{sp}", (exp, SMALL + [f"agent.advice={advice}"], sp, 0), False))
    for m in MODELS:
        for li, level in enumerate(m.levels):
            for trust in TRUST_SOURCES:
                sets = SUITE + [f"teachers.0.error={level}", f"reading.trust={trust}"]
                out.append((f"teachers-{m.name.replace(' ', '_')}{li}-{trust}", ("teachers", sets, 0.6, 1), False))
        sets = SUITE + [f"teachers.0.error={m.levels[0]}", "agent.advice=bayes"]
        out.append((f"teachers-{m.name.replace(' ', '_')}0-bayes", ("teachers", sets, 0.6, 2), False))
    out.append(("frozenlake-none", ("none", ["env.id=gym:FrozenLake-v1", "train.max_episodes=300"], None, 0), False))
    out.append(("exp3-chunk7", ("exp3", SMALL + ["train.chunk_steps=7"], 0.6, 3), False))
    out.append(("exp4-chunk1", ("exp4", SMALL + ["train.chunk_steps=1", "train.max_episodes=40"], 0.6, 4), False))
    out.append(("exp3-coach-chunk1", ("exp3", SMALL + ["train.chunk_steps=1", "train.max_episodes=40",
                                                      "agent.advice=coach"], 0.6, 4), False))
    out.append(("paper-exp3-sp0.6", ("exp3", [], 0.6, 0), False))
    out.append(("paper-exp4-sp0.6", ("exp4", [], 0.6, 0), False))
    if big:
        out.append(("paper-exp3-sp0", ("exp3", [], 0.0, 0), True))
    return out


def outputs(args: tuple) -> dict[str, np.ndarray]:
    """Every output of one run as named arrays."""
    preset, sets, sp, seed = args
    cfg = load_config(preset, sets=sets, sparsity=sp, seed=seed)
    eng, sink = Engine.build(cfg), MemorySink()
    sink.start(eng.meta(run_id_for(cfg)))
    result = _train(cfg, eng, sink, None, "check", time.perf_counter())
    out = {f"steps/{k}": v for k, v in sink.steps.items()}
    eps = sink.episodes
    for field in ("length", "success", "reached_goal", "episode_return", "steps_total"):
        out[f"episodes/{field}"] = np.array([getattr(e, field) for e in eps])
    for field in ("counters", "phase", "trust_in_zone", "trust_out_zone", "trust", "h", "v", "policy"):
        out[f"episodes/{field}"] = np.stack([getattr(e, field) for e in eps])
    for name in FINAL:
        out[f"final/{name}"] = eng.arrays[name]
    out["result/status"] = np.array(result.status)
    out["result/episodes"] = np.array(result.episodes)
    return out


def hashed(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.array(hashlib.sha256(np.ascontiguousarray(v).tobytes() + str(v.dtype).encode()
                                       + str(v.shape).encode()).hexdigest()) for k, v in arrays.items()}


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--save", type=Path, help="store the outputs here")
    mode.add_argument("--check", type=Path, help="compare with the outputs stored here")
    ap.add_argument("--big", action="store_true", help="also the paper maze at sparsity 0 (~6.5 M steps)")
    ap.add_argument("--only", default="", help="only configs whose name contains this")
    args = ap.parse_args()
    folder = args.save or args.check
    folder.mkdir(parents=True, exist_ok=True)
    bad, total_steps, t0 = [], 0, time.perf_counter()
    cases = [c for c in configs(args.big) if args.only in c[0]]
    for name, cargs, as_hash in cases:
        got = outputs(cargs)
        total_steps += len(got["steps/state"])
        if as_hash:
            got = hashed(got)
        path = folder / f"{name}.npz"
        if args.save:
            np.savez_compressed(path, **got)
            continue
        if not path.exists():
            bad.append(f"{name}: no baseline")
            continue
        with np.load(path) as ref:
            diff = sorted(set(ref.files) ^ set(got))
            diff += [k for k in ref.files if k in got and not same(ref[k], got[k])]
        if diff:
            bad.append(f"{name}: {', '.join(diff[:6])}")
        print(f"{'DIFF' if diff else 'same'}  {name}", flush=True)
    verb = "saved" if args.save else "checked"
    print(f"{verb} {len(cases)} runs, {total_steps:,} steps, {time.perf_counter() - t0:.0f} s, "
          f"load {os.getloadavg()[0]:.2f}")
    if args.check:
        print("ALL BITWISE IDENTICAL" if not bad else f"{len(bad)} DIFFER:\n  " + "\n  ".join(bad))
        sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
