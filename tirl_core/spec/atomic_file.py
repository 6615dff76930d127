"""Writing a file whole: into a temporary file created exclusively beside it, then renamed over it.

The temporary file's name is random and it is created with ``O_CREAT | O_EXCL | O_NOFOLLOW``, so a
name planted in advance (``config.toml.tmp`` as a symlink to a file elsewhere, under a
deterministic design id) is never opened, let alone written through; the rename replaces the
final name itself (a symlink planted there is replaced, never followed). A reader sees the old
file or the new one, never half of one; a failed write leaves no temporary file behind.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

TEMP_MARK = ".tmp-"     # ".<name>.tmp-<random>": hidden, and never a name the store's readers glob for
FILE_MODE = 0o644


def exclusive_temp(path: str | Path) -> tuple[int, Path]:
    """A new, empty file beside ``path`` under a random name, opened for writing: (descriptor, path)."""
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
    for _ in range(16):
        tmp = path.with_name(f".{path.name}{TEMP_MARK}{secrets.token_hex(8)}")
        try:
            return os.open(tmp, flags, FILE_MODE), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """``data`` (text is UTF-8) as the whole content of ``path``, written then renamed."""
    path = Path(path)
    fd, tmp = exclusive_temp(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def replace_from_temp(path: str | Path, write) -> None:
    """For writers that need a path (pyarrow, DuckDB, matplotlib): ``write(tmp_path)`` fills the
    exclusively created temporary file, which is then renamed over ``path``."""
    path = Path(path)
    fd, tmp = exclusive_temp(path)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def open_append(path: str | Path):
    """A log file opened for appending (binary), created if missing: never through a symlink
    planted at its name (``O_NOFOLLOW``: an OSError instead)."""
    return open(path, "ab", opener=lambda p, flags: os.open(p, flags | os.O_NOFOLLOW, FILE_MODE))
