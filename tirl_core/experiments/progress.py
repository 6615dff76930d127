"""The one progress line of the CLI: ``tirl run`` (episodes), ``tirl sweep`` and ``tirl reproduce`` (runs).

A self-rewriting stderr line, drawn only on a terminal and at most every ``min_interval`` seconds
(the last update always), so progress never slows a run nor litters a log file.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """``label [#####    ] done/total unit  detail  elapsed  ETA``."""

    WIDTH = 24

    def __init__(self, total: int, label: str, unit: str, *, enabled: bool = True, eta: bool = False,
                 min_interval: float = 0.1, stream: TextIO | None = None) -> None:
        self.total, self.label, self.unit, self.eta = max(1, int(total)), label, unit, eta
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and self.stream.isatty()
        self.min_interval = min_interval
        self.t0 = time.perf_counter()
        self.last = float("-inf")
        self.first_done: int | None = None   # what was already done at the first update (ETA rate)
        self.drawn = False

    def update(self, done: int, detail: str = "") -> None:
        if self.first_done is None:
            self.first_done = done
        now = time.perf_counter()
        if not self.enabled or (now - self.last < self.min_interval and done < self.total):
            return
        self.last = now
        elapsed = now - self.t0
        frac = min(1.0, done / self.total)
        line = (f"\r{self.label} [{'#' * int(frac * self.WIDTH):<{self.WIDTH}}] {done}/{self.total} {self.unit}"
                + (f"  {detail}" if detail else "") + f"  elapsed {elapsed:5.1f}s")
        if self.eta:
            fresh = done - self.first_done
            eta = elapsed / fresh * (self.total - done) if fresh > 0 else float("nan")
            line += f"  ETA {eta:5.0f}s"
        self.stream.write(line + " ")
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        if self.enabled and self.drawn:
            self.stream.write("\n")
            self.stream.flush()
