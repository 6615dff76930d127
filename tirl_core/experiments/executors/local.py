"""Sweep points in this process (``jobs=1``) or in a pool of spawned worker processes."""

from __future__ import annotations

import os
import signal
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from multiprocessing import get_context
from typing import Callable

from tirl_core.experiments.sweep import GridPoint, RunOutcome


def _worker_init(parent_pid: int) -> None:
    # Ctrl-C goes to the whole process group: the parent decides, workers must not die mid-write.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A worker outliving a killed sweep would keep its run's lock and make the resumed sweep skip
    # that run: ask Linux to kill us with the parent (PR_SET_PDEATHSIG), then close the race.
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:
        os._exit(1)


def _stop_after_run():
    """In-process runs, like the pool's: the first Ctrl-C (SIGINT) lets the run in flight finish and
    land and starts no other; a second one interrupts it. Off the main thread signals cannot be
    caught: Ctrl-C then interrupts at once, as before."""
    stop = {"asked": False}

    def handler(signum, frame):
        if stop["asked"]:
            raise KeyboardInterrupt
        stop["asked"] = True

    try:
        return stop, signal.signal(signal.SIGINT, handler)
    except ValueError:
        return stop, None


class LocalExecutor:
    """``jobs`` processes at a time (default: all cores); ``jobs=1`` runs in this process."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = jobs or os.cpu_count() or 1

    def run(self, task: Callable[[GridPoint], RunOutcome], points: list[GridPoint],
            on_outcome: Callable[[RunOutcome], None]) -> tuple[list[RunOutcome], bool]:
        outcomes: list[RunOutcome] = []
        if not points:
            return outcomes, False
        if self.jobs == 1:  # in-process: no pool start-up, easiest to debug
            stop, previous = _stop_after_run()
            try:
                for p in points:
                    if stop["asked"]:
                        return outcomes, True
                    outcomes.append(task(p))
                    on_outcome(outcomes[-1])
            except KeyboardInterrupt:  # the second Ctrl-C: the run in flight is stored as failed
                return outcomes, True
            finally:
                if previous is not None:
                    signal.signal(signal.SIGINT, previous)
            return outcomes, stop["asked"]
        jobs = self.jobs
        # spawn, not fork: the parent may hold polars/arrow thread pools that fork would corrupt.
        pool = ProcessPoolExecutor(max_workers=min(jobs, len(points)), mp_context=get_context("spawn"),
                                   initializer=_worker_init, initargs=(os.getpid(),))
        pending: set[Future] = set()
        queue = list(points)
        try:
            while queue or pending:
                while queue and len(pending) < 2 * jobs:  # a short queue keeps Ctrl-C responsive
                    pending.add(pool.submit(task, queue.pop(0)))
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    outcomes.append(fut.result())
                    on_outcome(outcomes[-1])
        except KeyboardInterrupt:
            for fut in pending:
                fut.cancel()
            pool.shutdown(wait=True, cancel_futures=True)  # running runs finish and land whole
            for fut in pending:
                if fut.done() and not fut.cancelled():
                    outcomes.append(fut.result())
            return outcomes, True
        pool.shutdown(wait=True)
        return outcomes, False
