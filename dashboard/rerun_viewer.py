"""One Rerun web viewer child process per dashboard server, serving one recording at a time.

``rerun --serve-web --bind 127.0.0.1 --web-viewer-port P --port G FILE.rrd`` hosts the viewer's
web app on P and the recording on gRPC port G; the page embeds
``http://127.0.0.1:P/?url=rerun+http://127.0.0.1:G/proxy`` in an iframe (this renders the full
viewer, also in headless Chromium).

Why a module-level singleton and not ``st.cache_resource``: "Reload store" clears caches, and a
cleared resource would leak its process. The viewer is reused while the same file is shown,
replaced (old one stopped) when another recording is asked for, and stopped at exit. ``rerun`` is
a Python wrapper around a native child: the native binary is started directly when rerun-sdk
ships it, in its own session, and stopped by its process-group id (wrapper and child alike when
only the wrapper exists). A server that dies without running atexit (SIGKILL, OOM) takes the
viewer with it: the child asks Linux for SIGKILL when its parent dies (PR_SET_PDEATHSIG, as the
sweep workers do). That signal fires when the forking *thread* ends, and Streamlit runs each
script run in a thread of its own, so viewers are forked by one spawner thread that lives as long
as the server. ``CI=1`` switches Rerun's analytics off (they can stall offline).
"""

from __future__ import annotations

import atexit
import ctypes
import os
import queue
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from tirl_core.spec.atomic_file import open_append

from tirl_logging.viewer import HOST, START_TIMEOUT_S, rerun_env, rerun_executable
from tirl_logging.viewer import free_port as _free_port
from tirl_logging.viewer import listening as _listening

PR_SET_PDEATHSIG = 1


def _die_with(parent: int):
    """The child's pre-exec step: SIGKILL when ``parent`` dies, and none of it if that already happened."""
    try:
        prctl = ctypes.CDLL("libc.so.6", use_errno=True).prctl   # looked up before the fork
    except (OSError, AttributeError):   # not Linux: the viewer lives until stopped
        return None

    def pre_exec() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent:
            os._exit(1)
    return pre_exec


class _Spawner:
    """Starts child processes from one daemon thread that lives as long as the process, so a
    parent-death signal means "the server died", not "a script run ended"."""

    def __init__(self) -> None:
        self._jobs: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def popen(self, cmd: list[str], **kwargs) -> subprocess.Popen:
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._loop, name="tirl-viewer-spawner", daemon=True)
                self._thread.start()
        done: queue.Queue = queue.Queue(maxsize=1)
        self._jobs.put((cmd, kwargs, done))
        ok, value = done.get()
        if not ok:
            raise value
        return value

    def _loop(self) -> None:
        while True:
            cmd, kwargs, done = self._jobs.get()
            try:
                done.put((True, subprocess.Popen(cmd, preexec_fn=_die_with(os.getpid()), **kwargs)))
            except BaseException as exc:  # handed to the caller's thread
                done.put((False, exc))


SPAWNER = _Spawner()


@dataclass
class Served:
    file: Path
    web_port: int
    grpc_port: int
    pid: int

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.web_port}/?url=" + quote(f"rerun+http://{HOST}:{self.grpc_port}/proxy", safe="")


class RerunViewer:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._served: Served | None = None
        self._log = Path(tempfile.gettempdir()) / f"tirl-dashboard-rerun-{os.getpid()}.log"

    @property
    def served(self) -> Served | None:
        with self._lock:
            return self._served if self._alive() else None

    def _alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def serve(self, rrd: Path) -> Served:
        """The viewer for ``rrd``: the running one if it shows that file, else a fresh one."""
        rrd = Path(rrd).resolve()
        with self._lock:
            if self._alive() and self._served is not None and self._served.file == rrd:
                return self._served
            self._stop_locked()
            exe = rerun_executable()
            if exe is None:
                raise RuntimeError("the `rerun` command is not installed (pip install rerun-sdk)")
            web, grpc = _free_port(), _free_port()
            while grpc == web:
                grpc = _free_port()
            cmd = [exe, "--serve-web", "--bind", HOST, "--web-viewer-port", str(web), "--port", str(grpc), str(rrd)]
            log = open_append(self._log)
            self._proc = SPAWNER.popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                       env=rerun_env(), start_new_session=True)
            log.close()
            deadline = time.monotonic() + START_TIMEOUT_S
            while time.monotonic() < deadline:
                if self._proc.poll() is not None:
                    tail = self._log.read_text(errors="replace")[-600:]
                    self._proc = None
                    raise RuntimeError(f"the Rerun viewer exited at start: {tail.strip().splitlines()[-1:] or ''}")
                if _listening(web) and _listening(grpc):
                    self._served = Served(rrd, web, grpc, self._proc.pid)
                    return self._served
                time.sleep(0.1)
            self._stop_locked()
            raise RuntimeError(f"the Rerun viewer did not start within {START_TIMEOUT_S:.0f} s")

    def stop(self) -> None:
        with self._lock:
            self._stop_locked()

    def _stop_locked(self) -> None:
        proc, self._proc, self._served = self._proc, None, None
        if proc is None or proc.poll() is not None:
            return
        for sig, wait in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
            try:
                os.killpg(proc.pid, sig)   # the wrapper's own group: wrapper and native viewer
            except ProcessLookupError:
                return
            try:
                proc.wait(wait)
                return
            except subprocess.TimeoutExpired:
                continue


VIEWER = RerunViewer()
atexit.register(VIEWER.stop)
