"""How the dashboard starts a ``tirl`` command: never able to run code the store holds.

``python -m tirl`` puts its working directory first on ``sys.path``: started inside a store, it
would import a planted ``<store>/argparse.py`` (or ``tirl.py``) before the standard library. Every
process the page starts therefore runs

- with ``-I`` (isolated mode: neither the working directory nor the script's folder nor
  ``PYTHONPATH`` reaches ``sys.path``; the project is found through its installation), and
- in a private empty working directory of this server's own (``neutral_cwd``), never the store,
  so a relative path it might open lands nowhere a store file could be.

The sweep's worker processes inherit both (``multiprocessing`` passes ``-I`` on).
"""

from __future__ import annotations

import functools
import sys
import tempfile


def tirl_command(argv: list[str]) -> list[str]:
    """The argv list that runs ``tirl ARGV`` with this interpreter, isolated."""
    return [sys.executable, "-I", "-m", "tirl", *argv]


@functools.lru_cache(maxsize=1)
def neutral_cwd() -> str:
    """An empty folder (mode 0700) created once per server: the working directory of its children."""
    return tempfile.mkdtemp(prefix="tirl-dashboard-cwd-")
