"""The field of the config tree: a dataclass field with its one-line doc and allowed range
(``param``); the validator, the CLI help and docs/config.md read that metadata."""

from __future__ import annotations

import dataclasses
from dataclasses import field
from typing import Any

# Upper bounds that several fields share (each field's doc says why it has its bound).
MAX_MAZE_SIZE = 1000        # the kernel's tables grow with size^2 (~100 MB of learned values at 1000)
MAX_TEACHERS = 8            # one int8 chooser code per teacher; the readers refuse more
MAX_EPISODES = 1_000_000    # episode numbers are int32 columns; a million episodes is far beyond any budget
MAX_NAME_LENGTH = 100       # names reach folder names, plots and legends


def param(default: Any = dataclasses.MISSING, doc: str = "", *, factory: Any = None,
          ge: float | None = None, gt: float | None = None, le: float | None = None,
          lt: float | None = None, choices: tuple | None = None, optional: bool = False,
          max_len: int | None = None, models: tuple | None = None):
    """A dataclass field with its one-line doc and allowed range stored in metadata (``max_len``:
    most characters of a string, most items of a list; ``models``: an ErrorConfig parameter's error
    models, setting it for another model is an error)."""
    meta = {"doc": doc, "ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices,
            "optional": optional, "max_len": max_len, "models": models}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)
