"""The Teach view's engine process, without Streamlit: ``tirl teach serve`` started with this
interpreter (``python -m tirl``, an argv list built here from validated values, never a
shell), spoken to in JSON lines. The dashboard never runs the engine itself (import contracts):
each teaching session is its own process, which stores the session as a run when told to stop,
when this server goes away (end of its input) or after its idle timeout.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import tempfile
import threading
from pathlib import Path

from tirl_core.spec.config import preset_names
from tirl_core.spec.text import one_line

from tirl_logging import layout as L

from .processes import neutral_cwd, tirl_command

REPLY_TIMEOUT_S = 120.0        # the first reply waits for numba's cached kernels to load
SET_KEYS = ("maze.size", "maze.seed", "maze.loops")   # what the page lets a person change in a preset


_LIVE: dict[str, "TeachProcess"] = {}     # this server's sessions in flight, by run id (a reloaded page reconnects)
_LIVE_LOCK = threading.Lock()


def in_flight() -> dict[str, "TeachProcess"]:
    """The teaching processes this server started that are still teaching."""
    with _LIVE_LOCK:
        for run_id in [r for r, p in _LIVE.items() if not p.alive()]:
            del _LIVE[run_id]
        return dict(_LIVE)


class TeachError(Exception):
    """One-line reason shown in the page."""


def serve_argv(root: Path, *, preset: str | None = None, sets: dict | None = None, keep: list[int] = (),
               zones_of: int | None = None, seed: int = 0, blind: bool = False, resume: str | None = None,
               idle_timeout_s: float = 1800.0) -> list[str]:
    argv = tirl_command(["teach", "serve", "--out", str(root), "--idle-timeout", f"{float(idle_timeout_s):g}"])
    if resume:
        argv += ["--resume", L.check_name(resume, "run id")]
        return argv
    if preset not in preset_names():
        raise TeachError(f"unknown preset {preset!r}")
    for key, value in (sets or {}).items():
        if key not in SET_KEYS or isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TeachError(f"cannot set {key}={value!r} from the page")
        argv += ["--set", f"{key}={value:g}"]
    for k in keep:
        argv += ["--keep", str(int(k))]
    if zones_of is not None:
        argv += ["--zones-of", str(int(zones_of))]
    return argv + ["--preset", preset, "--seed", str(int(seed))] + (["--blind"] if blind else [])


class TeachProcess:
    """One ``tirl teach serve`` process. ``hello`` is its first reply (run id, teachers, the view)."""

    def __init__(self, argv: list[str]) -> None:
        self.stderr = tempfile.TemporaryFile()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.stderr,
                                     env=env, cwd=neutral_cwd(), start_new_session=True)
        self.lock = threading.Lock()
        self.closed = False
        self.stored: dict | None = None
        first = self._read()
        self.hello, self.view = first["hello"], first["view"]
        with _LIVE_LOCK:
            _LIVE[self.run_id] = self

    @property
    def run_id(self) -> str:
        return self.hello["run_id"]

    def alive(self) -> bool:
        return not self.closed and self.proc.poll() is None

    def _read(self) -> dict:
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        try:
            if not sel.select(REPLY_TIMEOUT_S):
                self.kill()     # blocked (a replay that never ends): it and its children, never left spinning
                raise TeachError(f"the teaching process gave no reply within {REPLY_TIMEOUT_S:g} s: it was stopped")
        finally:
            sel.close()
        line = self.proc.stdout.readline()
        if not line:
            self.closed = True
            raise TeachError(f"the teaching process ended: {self._stderr_tail()}")
        try:
            doc = json.loads(line)
        except ValueError:
            raise TeachError("the teaching process replied with something that is not JSON") from None
        if not doc.get("ok"):
            raise TeachError(str(doc.get("error") or "the teaching process refused the request"))
        return doc

    def _stderr_tail(self) -> str:
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        self.stderr.seek(0)
        lines = [ln for ln in self.stderr.read().decode("utf-8", "replace").splitlines() if ln.strip()]
        return one_line(lines[-1] if lines else f"exit status {self.proc.returncode}", 300)

    def request(self, doc: dict) -> dict:
        with self.lock:
            if not self.alive():
                raise TeachError("the teaching session has ended")
            try:
                self.proc.stdin.write((json.dumps(doc, separators=(",", ":")) + "\n").encode())
                self.proc.stdin.flush()
            except (BrokenPipeError, OSError):
                self.closed = True
                raise TeachError(f"the teaching process ended: {self._stderr_tail()}") from None
            return self._read()

    def advance(self, events: list[dict], n: int) -> dict:
        self.view = self.request({"op": "advance", "events": events, "n": int(n)})["view"]
        return self.view

    def stop(self) -> dict | None:
        """Store the session as a run; returns where (run_dir, status, fingerprints), None when no step
        was played (nothing is stored)."""
        reply = self.request({"op": "stop"})
        self.stored, self.closed = reply["stored"], True
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        return self.stored

    def kill(self) -> None:
        """SIGKILL to the process group (it runs in its own session, see ``__init__``)."""
        self.closed = True
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass

    def abandon(self) -> None:
        """Close its input: the process stores what was taught and ends."""
        self.closed = True
        try:
            self.proc.stdin.close()
        except OSError:
            pass
