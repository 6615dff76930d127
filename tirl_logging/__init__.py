"""tirl_logging: the run store (manifest now; Parquet and Rerun land with the logging issue)."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import polars as pl


class StoreError(Exception):
    """A store path or run cannot be read or written (one-line message)."""


class ManifestSink:
    """Writes runs/<experiment>/<run_id>/run.json, into a temporary folder renamed into place."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.run_dir: Path | None = None

    def start(self, meta) -> None:
        from tirl_core.config import to_dict
        self.meta = meta
        self.final = self.root / meta.config.experiment / meta.run_id
        self.tmp = self.root / meta.config.experiment / f".tmp-{meta.run_id}-{os.getpid()}"
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir(parents=True)
        self.manifest = {"run_id": meta.run_id, "experiment": meta.config.experiment, "seed": meta.config.seed,
                         "config": to_dict(meta.config), "status": "running", "started": time.time()}
        self._write()

    def chunk(self, columns) -> None: ...
    def episode(self, summary) -> None: ...

    def end(self, status: str, info: dict) -> None:
        self.manifest.update(status=status, finished=time.time(), **info)
        self._write()
        if self.final.exists():
            shutil.rmtree(self.final)
        os.replace(self.tmp, self.final)
        self.run_dir = self.final

    def _write(self) -> None:
        tmp = self.tmp / "run.json.tmp"
        tmp.write_text(json.dumps(self.manifest, indent=2))
        os.replace(tmp, self.tmp / "run.json")


def make_run_sink(root: str | Path, *, parquet: bool = True, rerun: bool = True) -> ManifestSink:
    return ManifestSink(root)


class Store:
    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def runs(self) -> pl.DataFrame:
        rows = [json.loads(p.read_text()) for p in sorted(self.root.glob("*/*/run.json"))]
        return pl.DataFrame([{k: v for k, v in r.items() if k != "config"} for r in rows])

    def recording_path(self, run_id: str) -> Path | None:
        hits = [p for p in self.root.glob(f"*/{run_id}/recording.rrd")]
        return hits[0] if hits else None


def open_store(root: str | Path) -> Store:
    return Store(root)
