"""Run locks: two sweeps on one store never run the same run at once.

A run holds an exclusive ``flock`` on ``<root>/.locks/<run_id>.lock`` while it runs; the kernel
releases it if the process dies, so a killed sweep never leaves a run locked. Sweeps receive
``functools.partial(run_lock, root)`` from the composition root (picklable: worker processes and
Ray tasks take the lock themselves), as they receive ``is_complete_in``.
"""

from __future__ import annotations

import fcntl
import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from tirl_core.spec.text import one_line

from .errors import StoreError
from .layout import SYMLINK_RULE, check_name, make_store_folder, now_iso, process_identity, store_folder

LOCKS_DIR = ".locks"   # hidden: the store lists <root>/<experiment>/<run>/ folders only


def lock_path(root: str | Path, run_id: str) -> Path:
    return Path(root) / LOCKS_DIR / f"{run_id}.lock"


LAUNCH_LOCK = ".launch.lock"   # starts with a dot: no run id can name it


@contextmanager
def run_lock(root: str | Path, point) -> Iterator[bool]:
    """Hold the lock of ``point.run_id`` (anything with a run_id) for the ``with`` body.

    Yields True when held, False when another process holds it (the caller skips the run).
    Raises StoreError when the lock file cannot be created.
    """
    with _flock(lock_path(root, point.run_id)) as held:
        yield held


@contextmanager
def launch_lock(root: str | Path) -> Iterator[bool]:
    """The store's launch lock: one ``tirl sweep --exclusive`` (what the dashboard's Launch view
    starts) at a time per store. Yields whether it is held, like ``run_lock``."""
    with _flock(Path(root) / LOCKS_DIR / LAUNCH_LOCK) as held:
        yield held


def launch_running(root: str | Path) -> bool:
    """Is an exclusive sweep running on the store now? (Takes and drops the lock when it is free.)"""
    with launch_lock(root) as held:
        return not held


TEACH_LOCK_PREFIX = ".teach-"   # a dot again: never a run's own lock
HOLDER_MAX_BYTES = 4096


@contextmanager
def session_lock(root: str | Path, run_id: str) -> Iterator[str | None]:
    """One live teaching session per run: the lock of ``run_id``'s session for the ``with`` body.
    Yields None when this process holds it (its identity is written into the lock file), else one
    line naming the process that does (host, pid, since when)."""
    path = Path(root) / LOCKS_DIR / f"{TEACH_LOCK_PREFIX}{check_name(run_id, 'run id')}.lock"
    with _flock(path, keep_fd=True) as (held, fd):
        if held:
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps({**process_identity(), "since": now_iso()}).encode(), 0)
            yield None
            return
        try:
            holder = json.loads(os.pread(fd, HOLDER_MAX_BYTES, 0).decode("utf-8", "replace") or "{}")
        except ValueError:
            holder = {}
        holder = holder if isinstance(holder, dict) else {}
        yield one_line(f"pid {holder.get('pid', '?')} on {holder.get('host', '?')} since {holder.get('since', '?')}",
                       200)


@contextmanager
def _flock(path: Path, keep_fd: bool = False) -> Iterator:
    if path.parent.is_symlink():  # the store's rule: no symlink inside it (the locks would land elsewhere)
        raise StoreError(f"{path.parent} is a symlink: {SYMLINK_RULE}")
    make_store_folder(path.parent.parent, path.parent)
    try:
        fd = os.open(path, os.O_CREAT | os.O_RDWR | os.O_NOFOLLOW, 0o644)   # a planted link is refused
    except OSError as exc:
        raise StoreError(f"cannot create lock {path}: {exc.strerror}; {SYMLINK_RULE}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield (False, fd) if keep_fd else False
            return
        yield (True, fd) if keep_fd else True
    finally:
        os.close(fd)  # closing drops the flock


def check_writable(root: str | Path, experiments) -> None:
    """Refuse, in one line, a store whose experiment or lock folders are symlinks (the writer and
    the readers share that rule): a sweep says so once before running anything."""
    root = Path(root).resolve()
    for folder in sorted(set(experiments)) + [LOCKS_DIR]:
        store_folder(root, root / folder)
