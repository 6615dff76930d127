"""Stored trajectories: the steps shared runs read (docs/schema.md, "Shared runs").

Runs whose teachers are all silent share one trajectory (``tirl_core.engine.shared_runs``). It is
computed once and its steps are stored once, outside every experiment::

    runs/.trajectories/<trajectory id>/
      trajectory.json   trajectory id, key, status, episodes, total steps, the computed config, versions
      steps.parquet     its steps (run_id = the trajectory id, no teacher columns)

Each run sharing it is a run folder of its own experiment (manifest, maze, episodes, maps, recording)
whose manifest says ``"shared": {"trajectory": <id>, "key": <trajectory key>}`` and holds no
steps table: its steps are the trajectory's rows of episodes ``< manifest["episodes"]`` (a prefix when
it stopped earlier), ``run_id`` its own, and its silent teachers' columns added
(``silent_columns``). ``reference`` resolves and checks that reference below the store root, never
through a symlink; a reference that does not check out makes the run ``corrupt`` with the reason.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import polars as pl

from tirl_core.spec.config import to_dict
from tirl_core.spec.records import SILENT_TEACHER_VALUES

from . import layout as L
from . import schema as S
from .errors import StoreError

TRAJECTORIES = ".trajectories"    # hidden: never listed as an experiment's runs
DOCUMENT = "trajectory.json"
STEPS = L.TABLE_FILES["steps"]


def folder_of(root: Path, trajectory: str) -> Path:
    return Path(root) / TRAJECTORIES / L.check_name(trajectory, "trajectory id")


class TrajectorySink:
    """A Sink storing one trajectory's steps (the engine's records of a run without teachers).

    Written into a hidden working folder and renamed into place when complete; a complete trajectory
    already in place (the same id: the same steps) is kept and this copy dropped."""

    def __init__(self, root: str | Path, key: str, parquet_options: dict | None = None) -> None:
        from .parquet_sink import ParquetSink
        self.root, self.key = Path(root), key
        self.parquet = ParquetSink(**{**(parquet_options or {}), "tables": ("steps",)})
        self.folder: Path | None = None

    def start(self, meta) -> None:
        self.folder = folder_of(self.root, meta.run_id)
        L.store_folder(self.root, self.folder)
        self.work = self.folder.with_name(f"{L.TMP_PREFIX}{meta.run_id}-{os.getpid()}")
        try:
            shutil.rmtree(self.work, ignore_errors=True)
            self.work.mkdir(parents=True)
        except OSError as exc:
            raise StoreError(f"cannot create trajectory folder {self.work}: {exc.strerror or exc}") from None
        self.doc = {"schema_version": S.SCHEMA_VERSION, "trajectory": meta.run_id,
                    "key": self.key, "status": L.STATUS_RUNNING, "config": to_dict(meta.config),
                    "started": L.now_iso(), "versions": L.versions(), "git": L.git_state(),
                    **L.process_identity()}
        L.write_json(self.work / DOCUMENT, self.doc)   # running, by this process: a resume tells it from a dead one
        self.parquet.directory = self.work
        self.parquet.start(meta)

    def chunk(self, columns) -> None:
        self.parquet.chunk(columns)

    def episode(self, summary) -> None:
        self.parquet.episode(summary)

    def end(self, status: str, info: dict) -> None:
        self.parquet.end(status, info)
        if status == "failed":
            shutil.rmtree(self.work, ignore_errors=True)
            return
        self.doc.update({"status": L.STATUS_COMPLETE, "episodes": info["episodes"], "total_steps": info["total_steps"],
                         "wall_time_s": info.get("wall_time_s"), "finished": L.now_iso(), "parquet": self.parquet.summary})
        try:
            L.write_json(self.work / DOCUMENT, self.doc)
            if _complete(self.root, self.folder):
                shutil.rmtree(self.work, ignore_errors=True)
                L.remove_dead_attempts(self.root, self.folder, DOCUMENT)
                return
            if os.path.lexists(self.folder):   # an unfinished or damaged copy: replaced, never followed
                old = self.folder.with_name(f"{L.OLD_PREFIX}{self.folder.name}-{os.getpid()}")
                os.replace(self.folder, old)
                os.unlink(old) if os.path.islink(old) else shutil.rmtree(old, ignore_errors=True)
            os.replace(self.work, self.folder)
            L.remove_dead_attempts(self.root, self.folder, DOCUMENT)
        except OSError as exc:
            raise StoreError(f"cannot store trajectory {self.folder.name}: {exc.strerror or exc}") from None


def make_trajectory_sink(root: str | Path, key: str) -> TrajectorySink:
    """The sink a sweep stores the shared trajectory of ``key`` with (``sweep.run_sweep(trajectory_sink=...)``)."""
    return TrajectorySink(root, key)


def _complete(root: Path, folder: Path) -> bool:
    try:
        return L.read_json(root, folder / DOCUMENT).get("status") == L.STATUS_COMPLETE
    except StoreError:
        return False


# ----------------------------------------------------------------------------- reading a reference

def shared_of(manifest: dict) -> dict | None:
    """The manifest's ``shared`` reference, or None for a run with its own steps."""
    return manifest.get("shared")


def reference(root: Path, manifest: dict) -> tuple[Path, dict]:
    """(the trajectory's steps file, its document) for a shared run's manifest, checked: the
    trajectory is a folder of the store's ``.trajectories`` (no symlink on the way), its document is
    complete, of this key, and at least as long as the run. A StoreError names the first problem."""
    shared = manifest.get("shared")
    if not (isinstance(shared, dict) and isinstance(shared.get("trajectory"), str) and isinstance(shared.get("key"), str)):
        raise StoreError("run.json: shared must be {\"trajectory\": id, \"key\": key}")
    tid = shared["trajectory"]
    folder = folder_of(root, tid)
    for here in (folder.parent, folder):
        if os.path.islink(here):
            raise StoreError(f"shared trajectory {here} is a symlink: {L.SYMLINK_RULE}")
        if not os.path.isdir(here):
            raise StoreError(f"shares trajectory {tid!r}, which is not in the store")
    doc = L.read_json(root, folder / DOCUMENT)
    if doc.get("trajectory") != tid or doc.get("status") != L.STATUS_COMPLETE:
        raise StoreError(f"shared trajectory {tid!r}: {DOCUMENT} is not a complete trajectory of that id")
    if doc.get("key") != shared["key"]:
        raise StoreError(f"shared trajectory {tid!r} is of another trajectory key")
    for field in ("episodes", "total_steps"):
        have, need = doc.get(field), manifest.get(field)
        if not isinstance(have, int) or isinstance(have, bool) or (isinstance(need, int) and have < need):
            raise StoreError(f"shared trajectory {tid!r} has {have!r} {field}, the run reads {need!r}")
    if not os.path.lexists(folder / STEPS):
        raise StoreError(f"shared trajectory {tid!r} has no {STEPS}")
    return folder / STEPS, doc


def versions(root: Path, manifest: dict) -> tuple:
    """The versions of the files a shared run's reference reads (its checks are kept per version)."""
    shared = manifest.get("shared")
    if not isinstance(shared, dict) or not isinstance(shared.get("trajectory"), str):
        return ()
    try:
        folder = folder_of(root, shared["trajectory"])
    except StoreError:
        return ("bad id",)
    out = []
    for path in (folder.parent, folder, folder / DOCUMENT, folder / STEPS):
        try:
            st = os.lstat(path)
            out.append((st.st_ino, st.st_size, st.st_mtime_ns, st.st_mode))
        except OSError:
            out.append(None)
    return tuple(out)


IN_ZONE = "in_zone"   # the one silent column that is no constant: the zones' geometry at s


def silent_base(col: S.Column) -> str:
    """The records' name of a stored teacher column (``trust_t1`` -> ``trust``)."""
    return col.name[:-len(f"_t{col.teacher}")]


def silent_stored(col: S.Column):
    """What a silent teacher's constant column ``col`` holds on disk (None: null, the engine's NaN)."""
    value = SILENT_TEACHER_VALUES[silent_base(col)]
    return None if col.null_for_nan and np.isnan(value) else value


def silent_value(col: S.Column, zone_cells: np.ndarray) -> pl.Expr:
    """A silent teacher's stored column ``col`` (of the steps table) as an expression of the trajectory's rows."""
    if silent_base(col) == IN_ZONE:
        return pl.col("state").is_in(pl.Series(zone_cells.tolist(), dtype=pl.Int32).implode()).alias(col.name)
    return pl.lit(silent_stored(col), dtype=col.dtype).alias(col.name)


def silent_columns(n_teachers: int, n_max: int, zone_cells: list[np.ndarray]) -> list[pl.Expr]:
    """The stored teacher columns of the steps table for ``n_max`` teachers: the run's ``n_teachers``
    silent teachers' values, nulls for the teachers it lacks (as a scan of a run with fewer teachers)."""
    out = []
    for col in S.STEPS.stored(n_max):
        if col.teacher is None:
            continue
        if col.teacher < n_teachers:
            out.append(silent_value(col, zone_cells[col.teacher]))
        else:
            out.append(pl.lit(None, dtype=col.dtype).alias(col.name))
    return out


def zone_cells(maze: dict) -> list[np.ndarray]:
    """Per teacher of a checked maze document, the states inside its zones (s = row * cols + col)."""
    return [np.flatnonzero(np.asarray(t["zone_mask"]).reshape(-1)) for t in maze["teachers"]]
