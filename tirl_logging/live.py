"""What a run or a sweep in flight publishes, and the live Rerun stream.

A run's ``progress.json`` (written by ``ProgressWriter``, one of the run folder's writers) sits in
its working folder beside the manifest: episodes so far with their lengths and the mean trust in /
out of each teacher's zones, steps, speed, the latest trust map (``layout.encode_map``) and where the
run streams live. A sweep's ``<root>/.sweeps/<sweep_id>.json`` (``SweepPublisher``) holds its grid
(run ids), the outcome of every run finished so far, its process and its final state. Both are
written whole and renamed into place (``layout.write_json``), at most every ``interval_s``
seconds and once at the end: a reader sees the previous version or the next, never half a file,
and publishing costs the engine nothing measurable (docs/dashboard.md gives the numbers).
"""

from __future__ import annotations

import math
import os
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Iterator

import numpy as np

from tirl_core.spec.fields import MAX_EPISODES

from . import layout as L
from .errors import StoreError
from .validate import MAX_STEPS

PROGRESS = "progress.json"
PROGRESS_MAX_BYTES = 64 << 20   # lengths and trust means of up to ~1 M episodes
SWEEPS_DIR = ".sweeps"   # hidden: the store lists <root>/<experiment>/<run>/ folders only
SWEEP_RUNNING, SWEEP_COMPLETE, SWEEP_INTERRUPTED, SWEEP_FAILED, SWEEP_STOPPED = (
    "running", "complete", "interrupted", "failed", "stopped")   # stopped: killed, never said so


def _finite(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), 5)


# ----------------------------------------------------------------------------- a run in flight

class ProgressWriter:
    """A run folder writer that publishes ``progress.json``; ``live`` says where the run streams."""

    def __init__(self, directory: str | Path | None = None, *, interval_s: float = 1.0, live: dict | None = None) -> None:
        self.directory = Path(directory) if directory is not None else None
        self.interval_s, self.live = interval_s, live
        self.summary: dict = {}

    def start(self, meta) -> None:
        cfg, tt = meta.config, meta.teachers
        shape = tuple(meta.env.shape)   # the maze's, or a gym env's grid (1 x S without one)
        self.doc = {
            "run_id": meta.run_id, "experiment": cfg.experiment, "status": L.STATUS_RUNNING,
            "shape": [int(v) for v in shape], "teachers": list(tt.names), "zoned": [bool(z.any()) for z in tt.zone],
            "episode_budget": cfg.train.episodes or cfg.train.max_episodes, "fixed_episodes": cfg.train.episodes > 0,
            "success_streak": cfg.train.success_streak, "started": L.now_iso(), "updated": None,
            "episodes": 0, "total_steps": 0, "steps_in_episode": 0, "wall_time_s": 0.0, "streak": 0,
            "lengths": [], "trust_in_zone": [[] for _ in tt.names], "trust_out_zone": [[] for _ in tt.names],
            "trust_maps": None, "trust_episode": None, "live": self.live, **L.process_identity(),
        }
        self._trust: np.ndarray | None = None
        self._visited = np.zeros(int(np.prod(shape)), dtype=bool)   # states of a step so far (Live hatches the rest)
        self._shape = shape
        self._t0 = time.perf_counter()
        self._last = float("-inf")
        self._publish()

    def chunk(self, columns) -> None:
        self.doc["steps_in_episode"] += len(columns["state"])
        self._visited[columns["state"]] = True   # the engine's integer states index as they are (no int64 copy)
        self._publish_if_due()

    def episode(self, summary) -> None:
        d = self.doc
        d["episodes"] = summary.episode + 1
        d["total_steps"] = int(summary.steps_total)
        d["steps_in_episode"] = 0
        d["lengths"].append(int(summary.length))
        d["streak"] = d["streak"] + 1 if summary.success else 0
        for k in range(len(d["teachers"])):
            d["trust_in_zone"][k].append(_finite(summary.trust_in_zone[k]))
            d["trust_out_zone"][k].append(_finite(summary.trust_out_zone[k]))
        self._trust, d["trust_episode"] = summary.trust, summary.episode  # encoded only when published
        self._seen = self._visited.copy()          # the visits up to the map's episode (later chunks go on)
        self._publish_if_due()

    def end(self, status: str, info: dict) -> None:
        self.doc["status"] = L.STATUS_FAILED if status == "failed" else L.STATUS_COMPLETE
        self.doc["outcome"] = status
        self._publish()
        self.summary = {"file": PROGRESS, "episodes": self.doc["episodes"]}

    def _publish_if_due(self) -> None:
        if time.perf_counter() - self._last >= self.interval_s:
            self._publish()

    def _publish(self) -> None:
        d = self.doc
        d["wall_time_s"] = round(time.perf_counter() - self._t0, 4)
        d["updated"] = L.now_iso()
        if self._trust is not None:
            d["trust_maps"] = [L.encode_map(m) for m in self._trust]
            d["visited"] = L.encode_map(self._seen.reshape(self._shape).astype(np.float32))
            self._trust = None
        L.write_json(self.directory / PROGRESS, d)
        self._last = time.perf_counter()


def read_progress(root: str | Path, run_dir: Path) -> dict | None:
    """The last progress a run of the store at ``root`` published, or None (a run that publishes none,
    or a file that is not one: its fields are checked before anyone draws them)."""
    try:
        doc = L.read_json(Path(root), Path(run_dir) / PROGRESS, PROGRESS_MAX_BYTES, max_depth=4)
    except StoreError:
        return None
    return ranged_progress(doc) if _is_progress(doc) else None


# The numbers of a progress or sweep document, ranged before anything (Arrow, a chart) sees them: a
# document is anyone's file (``total_steps = 10**30`` overflowed Int64 in Live; ``wall_time_s``
# Infinity or NaN broke the sweep bar). A value out of its range reads as unknown (None).
PROGRESS_COUNTS = {"episodes": MAX_EPISODES, "episode_budget": MAX_EPISODES, "total_steps": MAX_STEPS,
                   "steps_in_episode": MAX_STEPS, "streak": MAX_EPISODES, "success_streak": MAX_EPISODES,
                   "trust_episode": MAX_EPISODES}
MAX_SECONDS = 10.0 ** 9          # 31 years of wall time
MAX_SWEEP_JOBS = 100_000


def count_in(value, most: int) -> int | None:
    """``value`` when it is an integer in [0, most], else None."""
    return value if isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= most else None


def seconds_in(value) -> float | None:
    """``value`` when it is a finite number of seconds in [0, MAX_SECONDS], else None."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    return float(value) if ok and 0 <= value <= MAX_SECONDS else None


def ranged_progress(doc: dict) -> dict:
    """A progress document whose counts, times and series hold only values a reader can draw."""
    out = {**doc, **{k: count_in(doc.get(k), most) for k, most in PROGRESS_COUNTS.items()},
           "wall_time_s": seconds_in(doc.get("wall_time_s"))}
    out["lengths"] = [count_in(v, MAX_STEPS) for v in doc["lengths"]]
    for key in ("trust_in_zone", "trust_out_zone"):
        out[key] = [[v if isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 1 else None for v in series]
                    for series in doc[key]]
    return out


DISPLAY_POINTS = 2_000           # points of a series a chart draws (a million lengths never drew)


def decimated(values: list, most: int = DISPLAY_POINTS) -> list[tuple[int, object]]:
    """(index, value) pairs of a long series thinned to at most ``most`` evenly spaced points, the
    last one always kept (what a chart of a run in flight needs)."""
    n = len(values)
    if n <= most:
        return list(enumerate(values))
    picks = np.unique(np.linspace(0, n - 1, most).round().astype(np.int64))
    return [(int(i), values[int(i)]) for i in picks]


def _is_progress(doc: dict) -> bool:
    def ints(v) -> bool:
        return isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v)

    def means(v) -> bool:
        return isinstance(v, list) and all(isinstance(x, list) and all(
            x_ is None or isinstance(x_, (int, float)) and not isinstance(x_, bool) for x_ in x) for x in v)

    maps = doc.get("trust_maps")
    return (ints(doc.get("lengths")) and means(doc.get("trust_in_zone")) and means(doc.get("trust_out_zone"))
            and isinstance(doc.get("shape"), list) and len(doc["shape"]) == 2
            and all(isinstance(v, int) and 0 < v <= 1_000_000 for v in doc["shape"])
            and isinstance(doc.get("teachers"), list) and all(isinstance(t, str) for t in doc["teachers"])
            and (maps is None or isinstance(maps, list) and all(isinstance(m, str) for m in maps))
            and (doc.get("live") is None or isinstance(doc["live"], dict)))


def progress_trust_maps(doc: dict) -> list[np.ndarray] | None:
    """The latest trust map of every teacher on the run's grid (rows, cols) float32 (NaN: no value),
    or None yet. A map that does not fit the grid, or holds a trust outside [0, 1], is a StoreError."""
    maps = doc.get("trust_maps")
    if not maps:
        return None
    out = [L.decode_map(m, tuple(doc["shape"]), f"progress trust map {k}") for k, m in enumerate(maps)]
    for k, m in enumerate(out):
        if not (np.isnan(m) | ((m >= 0) & (m <= 1))).all():
            raise StoreError(f"progress trust map {k}: a trust outside [0, 1]")
    return out


def progress_visited(doc: dict) -> np.ndarray | None:
    """The cells of the run's grid that were the state of a step when its trust maps were published
    (rows, cols) bool, or None (a progress written before the visits were published)."""
    text = doc.get("visited")
    if not text:
        return None
    return L.decode_map(text, tuple(doc["shape"]), "progress visited cells") > 0.5


# ----------------------------------------------------------------------------- a sweep in flight

def sweep_path(root: str | Path, sweep_id: str) -> Path:
    return Path(root) / SWEEPS_DIR / f"{L.check_name(sweep_id, 'sweep id')}.json"


def new_sweep_id() -> str:
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + f"-{os.getpid()}"


class SweepPublisher:
    """``<root>/.sweeps/<sweep_id>.json``: the grid, every outcome so far, the sweep's process and state."""

    def __init__(self, root: str | Path, sweep_id: str, points: list, *, argv: list[str], jobs: int,
                 live: dict | None = None, interval_s: float = 0.5) -> None:
        self.path = sweep_path(root, sweep_id)
        self.interval_s = interval_s
        self.doc = {"sweep_id": sweep_id, "status": SWEEP_RUNNING, "argv": list(argv), "jobs": int(jobs),
                    "live": live, "started": L.now_iso(), "updated": None, "finished": None,
                    "points": [[p.run_id, p.experiment] for p in points], "skipped_complete": [],
                    "outcomes": {}, **L.process_identity()}
        self._last = float("-inf")

    def start(self, skipped_complete: list[str]) -> None:
        try:
            L.make_store_folder(self.path.parent.parent, self.path.parent)   # never through a symlink
        except OSError as exc:
            raise StoreError(f"cannot create {self.path.parent}: {exc.strerror or exc}") from None
        self.doc["skipped_complete"] = list(skipped_complete)
        self._publish()

    def outcome(self, outcome) -> None:
        self.doc["outcomes"][outcome.run_id] = {"status": outcome.status, "wall_time_s": round(outcome.wall_time_s, 4),
                                                "total_steps": outcome.total_steps, "error": outcome.error or None}
        if time.perf_counter() - self._last >= self.interval_s:
            self._publish()

    def finish(self, status: str) -> None:
        self.doc["status"], self.doc["finished"] = status, L.now_iso()
        self._publish()

    def _publish(self) -> None:
        self.doc["updated"] = L.now_iso()
        L.write_json(self.path, self.doc)
        self._last = time.perf_counter()


    def finished(self, result) -> None:
        """The end of the sweep, from its ``SweepResult``."""
        self.finish(SWEEP_INTERRUPTED if result.interrupted else SWEEP_FAILED if result.failed else SWEEP_COMPLETE)


@contextmanager
def published_sweep(root: str | Path, points: list, argv: list[str], jobs: int | None, *, live: dict | None = None,
                    sweep_id: str | None = None, exclusive: bool = False) -> Iterator[SweepPublisher]:
    """A sweep's state file for its whole run (``tirl sweep`` and ``tirl reproduce``); ``exclusive``:
    hold the store's launch lock too, or fail in one line when another sweep holds it."""
    from .locks import launch_lock
    with launch_lock(root) if exclusive else nullcontext(True) as held:
        if not held:
            raise StoreError(f"another exclusive sweep is running on {root} (one launch at a time per store)")
        publisher = SweepPublisher(root, sweep_id or new_sweep_id(), points, argv=argv, jobs=jobs or os.cpu_count() or 1,
                                   live=live)
        publisher.start([])
        try:
            yield publisher
        except KeyboardInterrupt:   # Ctrl-C outside the executor's care (mostly before the runs start)
            if publisher.doc.get("status") == SWEEP_RUNNING:   # a sweep that said it finished stays so
                publisher.finish(SWEEP_INTERRUPTED)
            raise


def read_sweeps(root: str | Path) -> list[dict]:
    """Every sweep document of the store, newest first; a sweep whose process died without saying
    so is ``stopped``. Unreadable documents are left out (they are a sweep's business, not a run's)."""
    folder = Path(root) / SWEEPS_DIR
    docs = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            doc = L.read_json(Path(root), path, max_depth=4)
        except StoreError:
            continue
        if not _is_sweep(doc):
            continue
        doc = ranged_sweep(doc)
        if doc.get("status") == SWEEP_RUNNING and not L.writer_alive(doc):
            doc["status"] = SWEEP_STOPPED
        docs.append(doc)
    return sorted(docs, key=lambda d: str(d.get("started")), reverse=True)


def _is_sweep(doc: dict) -> bool:
    """The fields a reader draws are what a sweep writes (a hand-made file in the store is skipped)."""
    points, outcomes = doc.get("points"), doc.get("outcomes")
    return (isinstance(doc.get("sweep_id"), str) and isinstance(doc.get("status"), str)
            and isinstance(doc.get("jobs"), int) and isinstance(points, list)
            and all(isinstance(p, list) and len(p) == 2 and all(isinstance(v, str) for v in p) for p in points)
            and isinstance(outcomes, dict) and all(
                isinstance(o, dict) and isinstance(o.get("status"), str)
                and isinstance(o.get("wall_time_s"), (int, float)) for o in outcomes.values()))


def ranged_sweep(doc: dict) -> dict:
    """A sweep document whose jobs, times and step counts hold only values a reader can use."""
    outcomes = {run_id: {**o, "wall_time_s": seconds_in(o.get("wall_time_s")),
                         "total_steps": count_in(o.get("total_steps"), MAX_STEPS)}
                for run_id, o in doc["outcomes"].items()}
    return {**doc, "jobs": count_in(doc.get("jobs"), MAX_SWEEP_JOBS) or 1, "outcomes": outcomes}


def sweep_counts(doc: dict, run_status: dict[str, str]) -> dict:
    """done / running / failed / to go over a sweep's grid, and an ETA from its own runs' speed.

    ``run_status``: run id -> status in the store now (``Store.runs()``). A run is done when the
    store holds it complete, failed when this sweep's attempt failed and no complete copy exists,
    running when its writer is alive. ETA: the mean wall time of the runs this sweep finished, times
    the runs left, over the sweep's parallel jobs (None until a run finished or when nothing is left).
    """
    outcomes = doc.get("outcomes") or {}
    done = running = failed = 0
    for run_id, _experiment in doc.get("points") or []:
        status = run_status.get(run_id)
        if status == L.STATUS_COMPLETE:
            done += 1
        elif (outcomes.get(run_id) or {}).get("status") == "failed" or (
                status == L.STATUS_FAILED and doc.get("status") != SWEEP_RUNNING):
            failed += 1
        elif status == L.STATUS_RUNNING:
            running += 1
    total = len(doc.get("points") or [])
    to_go = max(0, total - done - failed - running)
    times = [o["wall_time_s"] for o in outcomes.values() if o.get("status") not in ("failed", "skipped_locked",
                                                                                      "skipped_complete")
             and o.get("wall_time_s") is not None]
    left = to_go + running
    eta = None
    if times and left and doc.get("status") == SWEEP_RUNNING:
        eta = float(np.mean(times)) * left / max(1, min(int(doc.get("jobs") or 1), left))
    return {"total": total, "done": done, "running": running, "failed": failed, "to_go": to_go, "eta_s": eta}


# ----------------------------------------------------------------------------- the live Rerun stream

def open_recording(rec, path: Path, blueprint, live_url: str | None) -> None:
    """Point a RecordingStream at ``recording.rrd`` and, when ``live_url`` is given, at a Rerun
    viewer or server at the same time (one encoding, two sinks: the same entities and blueprint)."""
    import rerun as rr
    if live_url:
        rec.set_sinks(rr.GrpcSink(live_url), rr.FileSink(str(path)), default_blueprint=blueprint)
    else:
        rec.save(path, default_blueprint=blueprint)
