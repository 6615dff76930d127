"""Sweep points in this process (``jobs=1``) or in a pool of spawned worker processes.

Ctrl-C, the same in both: the first one (SIGINT) lets the runs in flight finish and land and starts
no other (in the pool, "in flight" includes the few already handed to the pool's call queue, which
it cannot take back: at most ``jobs + 1`` units besides the running ones); a second one stops the
runs in flight where they are (their half-written attempts are removed by the resumed sweep). Either
way ``run`` returns ``interrupted`` when points were left.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from multiprocessing import get_context
from typing import Callable, Iterator

from tirl_core.experiments.sweep import GridPoint, RunOutcome, unit_failed

# How often the pool loop looks at the Ctrl-C flag while no run lands (a signal handler that does
# not raise cannot wake a blocked wait).
POLL_S = 0.2
STOPPING = b"tirl: stopping after the runs already started or queued (Ctrl-C again stops them now)\n"


def _worker_init(parent_pid: int) -> None:
    # Ctrl-C goes to the whole process group: the parent decides, workers must not die mid-write.
    # (A worker is born ignoring it, see _sigint_held; this keeps it so whatever it imports.)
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


class _StopFlag:
    asked = False


@contextmanager
def _stop_on_ctrl_c() -> Iterator[_StopFlag]:
    """The first SIGINT sets ``asked`` (and says so on stderr); a second raises KeyboardInterrupt.
    Off the main thread signals cannot be caught: Ctrl-C then interrupts at once, as Python does."""
    stop = _StopFlag()

    def handler(signum, frame):
        if stop.asked:
            raise KeyboardInterrupt
        stop.asked = True
        os.write(2, STOPPING)   # not print: a handler may run while the main thread is printing

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:
        previous = None
    try:
        yield stop
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


@contextmanager
def _sigint_held() -> Iterator[None]:
    """Around a submit that may spawn a worker: SIGINT blocked, and ignored by what starts meanwhile.

    A spawned child starts with Python's default handler, so a Ctrl-C during its seconds of imports,
    before ``_worker_init`` runs, killed it with a traceback and broke the pool. A disposition of
    SIG_IGN survives exec and Python keeps it, so the worker is born ignoring Ctrl-C. The block keeps
    a Ctrl-C that reaches this thread meanwhile pending until the handler is back; one the kernel
    hands to another thread of this process in these milliseconds is ignored (a second press
    stops the sweep as a first one would)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _failed(unit: GridPoint, exc: BaseException) -> list[RunOutcome]:
    """Every point of ``unit`` failed with the pool's own reason (the task itself never raises)."""
    return unit_failed(unit, f"worker process failed: {type(exc).__name__}: {exc}")


def _landed(fut: Future, unit: GridPoint) -> list[RunOutcome]:
    """The unit's outcome, or its failure when the pool failed it (a worker killed by the OOM killer)."""
    try:
        return fut.result()
    except Exception as exc:
        return _failed(unit, exc)


class LocalExecutor:
    """``jobs`` processes at a time (default: all cores); ``jobs=1`` runs in this process."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = jobs or os.cpu_count() or 1

    def run(self, task: Callable[[GridPoint], RunOutcome], points: list[GridPoint],
            on_outcome: Callable[[RunOutcome], None]) -> tuple[list[RunOutcome], bool]:
        if not points:
            return [], False
        with _stop_on_ctrl_c() as stop:
            if self.jobs == 1:   # in-process: no pool start-up, easiest to debug
                return self._in_process(task, points, on_outcome, stop)
            return self._pool(task, points, on_outcome, stop)

    @staticmethod
    def _in_process(task, points, on_outcome, stop: _StopFlag) -> tuple[list[RunOutcome], bool]:
        outcomes: list[RunOutcome] = []
        try:
            for p in points:
                if stop.asked:
                    break
                outcomes.append(task(p))
                on_outcome(outcomes[-1])
        except KeyboardInterrupt:   # the second Ctrl-C: the run in flight is left unfinished
            pass
        return outcomes, len(outcomes) < len(points)

    def _pool(self, task, points, on_outcome, stop: _StopFlag) -> tuple[list[RunOutcome], bool]:
        outcomes: list[RunOutcome] = []
        jobs = self.jobs
        ours_before = set(multiprocessing.active_children())
        # spawn, not fork: the parent may hold polars/arrow thread pools that fork would corrupt.
        pool = ProcessPoolExecutor(max_workers=min(jobs, len(points)), mp_context=get_context("spawn"),
                                   initializer=_worker_init, initargs=(os.getpid(),))
        pending: dict[Future, GridPoint] = {}
        queue = list(points)
        try:
            while (queue and not stop.asked) or pending:
                while queue and not stop.asked and len(pending) < 2 * jobs:   # a short queue stops soon
                    unit = queue.pop(0)
                    try:
                        with _sigint_held():
                            pending[pool.submit(task, unit)] = unit
                    except BrokenProcessPool as exc:   # a worker died: the pool takes nothing more
                        for left in (unit, *queue):
                            outcomes.append(_failed(left, exc))
                            on_outcome(outcomes[-1])
                        queue.clear()
                finished, _ = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
                for fut in finished:
                    outcomes.append(_landed(fut, pending.pop(fut)))
                    on_outcome(outcomes[-1])
                if stop.asked:   # what has not started yet never will; what runs finishes and lands
                    for fut in [f for f in pending if f.cancel()]:
                        del pending[fut]
            pool.shutdown(wait=True)
        except KeyboardInterrupt:   # the second Ctrl-C: stop the runs in flight now
            for worker in set(multiprocessing.active_children()) - ours_before:
                worker.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
        return outcomes, len(outcomes) < len(points)
