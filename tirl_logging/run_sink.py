"""The store writer: one run folder, its manifest and maze, and the writers that fill it.

``start`` creates ``root/<experiment>/.tmp-<run_id>-<pid>/`` with a manifest saying ``running``;
``end`` closes every writer, writes the final manifest and renames the folder into place. A run
that fails keeps ``status: failed``; a killed one leaves a hidden folder whose manifest says
``running`` and whose process is gone (readers report it ``stale``). Neither is ever a result.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from tirl_core.spec.config import to_dict
from tirl_core.spec.text import one_line

from . import layout as L
from . import schema as S
from .errors import StoreError
from .store import catalog_run


class RunSink:
    """A Sink writing one run folder through ``writers`` (ParquetSink, RerunSink, ...).

    Writers get ``directory`` set to the run's working folder before their ``start``. After
    ``end`` the folder is at ``run_dir``.
    """

    def __init__(self, root: str | Path, writers: dict, shared: dict | None = None) -> None:
        self.root = Path(root)
        self.writers = dict(writers)
        self.shared = shared   # the stored trajectory whose steps this run's are (trajectories.py)
        self.run_dir: Path | None = None
        self.work_dir: Path | None = None
        self.manifest: dict = {}

    # ------------------------------------------------------------------ sink protocol
    def start(self, meta) -> None:
        cfg = meta.config
        exp_dir = self.root / L.check_name(cfg.experiment, "experiment")
        L.check_name(meta.run_id, "run id")
        L.store_folder(self.root, exp_dir)  # the readers' rule: no symlink inside the store
        self.final_dir = exp_dir / meta.run_id
        self.work_dir = exp_dir / f"{L.TMP_PREFIX}{meta.run_id}-{os.getpid()}"
        try:
            if self.work_dir.exists():  # a previous attempt of this very process
                shutil.rmtree(self.work_dir)
            self.work_dir.mkdir(parents=True)
        except OSError as exc:
            raise StoreError(f"cannot create run folder {self.work_dir}: {exc.strerror or exc}") from None
        self.manifest = {
            "schema_version": S.SCHEMA_VERSION, "run_id": meta.run_id, "experiment": cfg.experiment,
            "seed": cfg.seed, "status": L.STATUS_RUNNING, "outcome": None,
            "key": S.key_values(cfg, meta.run_id), "config": to_dict(cfg),
            "n_teachers": meta.n_teachers, "column_names": list(meta.column_names),
            "started": L.now_iso(), "finished": None, **L.process_identity(),
            "versions": L.versions(), "git": L.git_state(), "writers": {name: None for name in self.writers},
            **({"shared": dict(self.shared)} if self.shared else {}),
        }
        try:
            L.write_json(self.work_dir / L.MANIFEST, self.manifest)
            L.write_json(self.work_dir / L.MAZE, L.maze_document(meta))
            for writer in self.writers.values():
                writer.directory = self.work_dir
                writer.start(meta)
        except BaseException as exc:
            # The runner calls end() only after a successful start: clean up here.
            self._abort_writers(f"{type(exc).__name__}: {exc}")
            shutil.rmtree(self.work_dir, ignore_errors=True)
            if isinstance(exc, (StoreError, KeyboardInterrupt)):
                raise
            raise StoreError(f"cannot start writing run {meta.run_id}: {type(exc).__name__}: {exc}") from exc

    def chunk(self, columns) -> None:
        for writer in self.writers.values():
            writer.chunk(columns)

    def episode(self, summary) -> None:
        for writer in self.writers.values():
            writer.episode(summary)

    def end(self, status: str, info: dict) -> None:
        """Close the writers, then finalize; a writer failing turns a finished run into a failed one."""
        failed = status == "failed"
        errors = []
        for name, writer in self.writers.items():  # queue background work first, then close one by one
            if hasattr(writer, "begin_end") and not failed:
                try:
                    writer.begin_end()
                except BaseException as exc:
                    errors.append(f"{name}: {type(exc).__name__}: {exc}")
        # Writers with background work (Parquet) close last, so it overlaps the others' closing.
        for name, writer in reversed(self.writers.items()):
            try:
                writer.end("failed" if (failed or errors) else status, info)
            except BaseException as exc:
                errors.append(f"{name}: {type(exc).__name__}: {exc}")
            self.manifest["writers"][name] = getattr(writer, "summary", None)
        self.manifest.update({k: v for k, v in info.items() if k != "error"})
        self.manifest["finished"] = L.now_iso()
        if failed or errors:
            self.manifest["status"] = L.STATUS_FAILED
            self.manifest["outcome"] = "failed"
            self.manifest["error"] = info.get("error") if failed else "logging failed: " + "; ".join(errors)
            if failed and errors:
                self.manifest["logging_errors"] = errors
        else:
            self.manifest["status"] = L.STATUS_COMPLETE
            self.manifest["outcome"] = status
        if (failed or errors) and _disk_full([info.get("error") or "", *errors], self.work_dir if errors else None):
            self._give_up_disk_full(info.get("error") if failed else errors[0])
        try:
            self._finalize()
        except StoreError as exc:
            if not _disk_full([str(exc)], None):
                raise
            self._give_up_disk_full(str(exc))
        if errors and not failed:
            raise StoreError(f"run {self.manifest['run_id']} was not stored: {errors[0]}")

    def _give_up_disk_full(self, cause: str) -> None:
        """The disk is full: remove the attempt's files (they keep it full and are no result), mark the
        run failed with the reason if its manifest can still be written, and say so in one line."""
        for path in self.work_dir.iterdir():
            if path.name != L.MANIFEST:
                try:
                    path.unlink()
                except OSError:
                    shutil.rmtree(path, ignore_errors=True)
        where = one_line(cause, 200)
        self.manifest.update({"status": L.STATUS_FAILED, "outcome": "failed", "writers": {},
                              "error": f"no space left on device ({where}); the attempt's files were removed"})
        try:
            self._finalize()
            marked = f"marked failed in {self.run_dir.parent}"
        except StoreError:
            shutil.rmtree(self.work_dir, ignore_errors=True)
            self.run_dir, marked = None, "nothing of it is left in the store"
        raise StoreError(f"run {self.manifest['run_id']} failed: no space left on device under {self.root}; "
                         f"its files were removed, {marked}")

    # ------------------------------------------------------------------ finalize
    def _finalize(self) -> None:
        """Manifest first (inside the hidden folder), then one rename makes the run visible."""
        try:
            L.write_json(self.work_dir / L.MANIFEST, self.manifest)
            complete = self.manifest["status"] == L.STATUS_COMPLETE
            if os.path.lexists(self.final_dir):
                if not complete and _is_complete(self.root, self.final_dir):
                    # Never replace a stored result by a failed attempt: the failure stays hidden-named.
                    self.run_dir = self.work_dir
                    return
                old = self.final_dir.with_name(f"{L.OLD_PREFIX}{self.final_dir.name}-{os.getpid()}")
                os.replace(self.final_dir, old)
                os.replace(self.work_dir, self.final_dir)
                if os.path.islink(old):  # a symlink planted where the run belongs: removed, never followed
                    os.unlink(old)
                else:
                    shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(self.work_dir, self.final_dir)
            self.run_dir = self.final_dir
        except OSError as exc:
            raise StoreError(f"cannot finalize run folder {self.work_dir}: {exc.strerror or exc}") from None
        if complete:
            L.remove_dead_attempts(self.root, self.final_dir, L.MANIFEST)
        if self.run_dir == self.final_dir:
            catalog_run(self.root, self.final_dir)

    def _abort_writers(self, error: str) -> None:
        for writer in self.writers.values():
            try:
                writer.end("failed", {"error": error})
            except BaseException:
                pass


DISK_FULL_TEXT = ("No space left on device", "os error 28", "Errno 28", "Disk quota exceeded", "os error 122")
LOW_SPACE_BYTES = 1 << 20


def _disk_full(messages: list[str], folder: Path | None) -> bool:
    """Did a write fail for want of space? The messages say so (Parquet, the manifest), or, given the
    ``folder`` of failed writers, its disk holds less than a megabyte (Rerun's file writer reports
    only that its thread stopped)."""
    if any(t in m for m in messages for t in DISK_FULL_TEXT):
        return True
    try:
        fs = os.statvfs(folder)
    except (OSError, TypeError):
        return False
    return fs.f_bavail * fs.f_frsize < LOW_SPACE_BYTES


def _is_complete(root: Path, folder: Path) -> bool:
    try:
        return L.read_json(root, folder / L.MANIFEST).get("status") == L.STATUS_COMPLETE
    except StoreError:
        return False


def make_run_sink(root: str | Path, *, parquet: bool = True, rerun: bool = True,
                  parquet_options: dict | None = None, rerun_options: dict | None = None,
                  progress: bool = True, live: dict | None = None, progress_options: dict | None = None,
                  shared: dict | None = None) -> RunSink:
    """The sink ``tirl run`` uses: a run folder under ``root`` with Parquet tables, a Rerun recording
    and the progress a reader sees while the run is in flight (``live.ProgressWriter``).

    ``live``: where the run streams, ``{"grpc": rerun+http://.../proxy, "web": viewer page or None}``;
    the recording then goes to that viewer and to ``recording.rrd`` at once. ``shared``: the run's
    steps are those of a stored trajectory (``{"trajectory": id, "key": key}``, written by
    ``trajectories.TrajectorySink``): the run keeps no steps table of its own.
    """
    writers: dict = {}
    if progress:
        from .live import ProgressWriter
        writers["progress"] = ProgressWriter(live=live, **(progress_options or {}))
    if parquet:
        from .parquet_sink import ParquetSink
        own = {"tables": ("episodes", "maps")} if shared else {}
        writers["parquet"] = ParquetSink(**{**(parquet_options or {}), **own})
    if rerun:
        from .rerun_sink import RerunSink
        writers["rerun"] = RerunSink(**{"live_url": (live or {}).get("grpc"), **(rerun_options or {})})
    return RunSink(root, writers, shared)
