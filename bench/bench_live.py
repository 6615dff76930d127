"""What watching a run costs the engine: the live Rerun stream and the published progress.

``.venv/bin/python bench/bench_live.py [--repeats 7] [--out /tmp/bench-live]``

Each case trains the same runs (60x60 paper maze) with a different sink and reports the median wall
time of a run from the sink's start to its end (kernel + sinks, the closing of the files included),
the same seed each time, every case interleaved with the others; wall time and the CPU time of
every thread of the process (Rerun encodes and sends on its own threads; CPU time is the steadier
figure on a shared machine), and its ratio to the case it adds to:

- engine alone (NullSink);
- recording.rrd only (the Rerun writer, no Parquet, no progress);
- recording.rrd + live stream to a Rerun gRPC proxy on 127.0.0.1 (what ``--live`` / ``--connect``
  add: one encoding, two sinks). The proxy is ``rerun --serve-grpc --bind 127.0.0.1``, the server
  half of the web viewer ``--live web`` spawns;
- progress.json only (what every run publishes while in flight);
- everything ``tirl run`` writes (Parquet + recording + progress), then the same + live.

Figures, not assertions.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import tirl_logging  # noqa: E402
from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.engine.runner import NullSink, run  # noqa: E402
from tirl_logging.viewer import free_port, listening, rerun_executable  # noqa: E402


def proxy() -> tuple[subprocess.Popen, str]:
    port = free_port()
    proc = subprocess.Popen([rerun_executable(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
                             "--server-memory-limit", "2GiB"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ, "CI": "1"}, start_new_session=True)
    while not listening(port):
        time.sleep(0.1)
    return proc, f"rerun+http://127.0.0.1:{port}/proxy"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="bench-live-"))
    server, url = proxy()
    live = {"grpc": url, "web": None}
    configs = [("exp3 sparsity 0.6", load_config("exp3", sparsity=0.6)),
               ("exp2 (240 episodes)", load_config("exp2", sparsity=0.6))]
    cases = [  # (name, sink factory, the case it is compared with)
        ("engine alone", lambda root: NullSink(), None),
        ("recording.rrd", lambda root: tirl_logging.make_run_sink(root, parquet=False, progress=False),
         "engine alone"),
        ("recording.rrd + live stream", lambda root: tirl_logging.make_run_sink(root, parquet=False, progress=False,
                                                                                 live=live), "recording.rrd"),
        ("progress.json only", lambda root: tirl_logging.make_run_sink(root, parquet=False, rerun=False),
         "engine alone"),
        ("tirl run (parquet + rrd + progress)", lambda root: tirl_logging.make_run_sink(root), "engine alone"),
        ("tirl run --connect (the same + live)", lambda root: tirl_logging.make_run_sink(root, live=live),
         "tirl run (parquet + rrd + progress)"),
    ]
    run(load_config("exp3", sets=["train.max_episodes=1"]))   # compile / load the kernel cache outside the timing
    try:
        print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; median of {args.repeats} runs of "
              f"seed 0; live proxy {url}")
        for label, cfg in configs:
            print(f"\n{label}")
            wall: dict[str, list[float]] = {name: [] for name, _, _ in cases}
            cpu: dict[str, list[float]] = {name: [] for name, _, _ in cases}
            for repeat in range(-1, args.repeats):   # -1: a warm-up round (imports, first encodings), not timed
                for name, make, _ in cases:         # interleaved: a busy machine slows every case alike
                    root = out / name.replace(" ", "_").replace("/", "_")
                    t0, c0 = time.perf_counter(), time.process_time()   # start to end, closing included
                    result = run(cfg, make(root))
                    if repeat >= 0:
                        wall[name].append(time.perf_counter() - t0)
                        cpu[name].append(time.process_time() - c0)       # every thread of this process
                    shutil.rmtree(root, ignore_errors=True)
            w = {name: statistics.median(t) for name, t in wall.items()}
            c = {name: statistics.median(t) for name, t in cpu.items()}
            print(f"  {'':40} {'wall s':>8} {'CPU s':>8}   ({result.total_steps:,} steps, {result.episodes} episodes)")
            for name, _, versus in cases:
                ratio = f"wall {w[name] / w[versus]:5.2f}x, CPU {c[name] / c[versus]:5.2f}x {versus}" if versus else ""
                print(f"  {name:40} {w[name]:8.3f} {c[name]:8.3f}   {ratio}")
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(10)
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
