"""Rerun viewer processes bound to 127.0.0.1: the one ``tirl run --live`` spawns, the live server the
dashboard's Launch view starts for a sweep, the replay viewer of the dashboard.

``rerun --bind 127.0.0.1 --port G`` is the native viewer listening for SDKs on gRPC port G;
``rerun --serve-web --bind 127.0.0.1 --port G --web-viewer-port P`` hosts a gRPC proxy on G and the
web viewer on P, whose page ``http://127.0.0.1:P/?url=rerun+http://127.0.0.1:G/proxy`` shows what
the proxy receives (it buffers up to ``--server-memory-limit`` for late viewers). Rerun's servers
bind 0.0.0.0 unless told otherwise: every command here says ``--bind 127.0.0.1``. ``CI=1`` switches
Rerun's analytics off (they can stall the first call on a machine without network).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote, urlsplit

from tirl_core.spec.atomic_file import open_append

from .errors import StoreError

HOST = "127.0.0.1"
START_TIMEOUT_S = 20.0


def rerun_env() -> dict[str, str]:
    """The environment of every Rerun process this project starts: ``CI=1`` turns Rerun's analytics
    off (they phone home and can stall the first call on a machine without network)."""
    return {**os.environ, "CI": "1"}


def rerun_executable() -> str | None:
    """The native viewer binary when rerun-sdk ships one (one process to stop, no wrapper), else the
    ``rerun`` command beside this Python, else on PATH."""
    try:
        import rerun_cli
        native = Path(rerun_cli.__file__).parent / "rerun"
        if native.is_file() and os.access(native, os.X_OK):
            return str(native)
    except ImportError:
        pass
    beside = Path(sys.executable).parent / "rerun"   # the venv's own, matching the SDK that wrote the file
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    return shutil.which("rerun")


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def listening(port: int, host: str = HOST) -> bool:
    with socket.socket() as s:
        s.settimeout(0.3)
        return s.connect_ex((host, port)) == 0


def grpc_url(port: int) -> str:
    return f"rerun+http://{HOST}:{port}/proxy"


def web_page(web_port: int, grpc_port: int) -> str:
    return f"http://{HOST}:{web_port}/?url=" + quote(grpc_url(grpc_port), safe="")


def check_live_url(url: str) -> str:
    """A viewer URL ``--connect`` accepts (rerun+http(s)://host:port/proxy) whose port answers; else StoreError."""
    parts = urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or parts.path != "/proxy" or not parts.hostname:
        raise StoreError(f"--connect {url!r}: expected rerun+http://HOST:PORT/proxy")
    try:
        port = parts.port or 9876
    except ValueError:
        raise StoreError(f"--connect {url!r}: the port is not a number") from None
    if not listening(port, parts.hostname):
        raise StoreError(f"--connect {url}: no Rerun viewer or server answers there "
                         f"(start one with `rerun --bind 127.0.0.1 --port {port}`)")
    return url


@dataclass
class Viewer:
    proc: subprocess.Popen
    grpc_port: int
    web_port: int | None

    @property
    def live(self) -> dict:
        """What a run streaming here publishes in its progress (``make_run_sink(live=...)``)."""
        return {"grpc": grpc_url(self.grpc_port),
                "web": web_page(self.web_port, self.grpc_port) if self.web_port else None}

    @property
    def stays_open(self) -> str:
        return f"   (viewer pid {self.proc.pid}: it stays open; stop it with kill {self.proc.pid})"

    def stop(self, wait_s: float = 3.0) -> None:
        """Stop the viewer (its process group: a ``rerun`` wrapper and its native child alike)."""
        import signal
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                return
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                return
            try:
                self.proc.wait(wait_s)
                return
            except subprocess.TimeoutExpired:
                continue


def spawn_viewer(*, web: bool, log: Path | None = None, memory_limit: str = "25%", popen=subprocess.Popen) -> Viewer:
    """A new viewer in its own session (it outlives whoever started it until stopped), bound to
    127.0.0.1 on free ports; returns once its ports answer. ``web``: the web viewer and a gRPC
    proxy (headless machines, the dashboard), else the native viewer (needs a display). ``popen``:
    how to start it (the dashboard's spawner makes it die with the server)."""
    exe = rerun_executable()
    if exe is None:
        raise StoreError("the `rerun` command is not installed (pip install rerun-sdk)")
    grpc = free_port()
    cmd = [exe, "--bind", HOST, "--port", str(grpc)]
    web_port = None
    if web:
        web_port = free_port()
        while web_port == grpc:
            web_port = free_port()
        cmd = [exe, "--serve-web", "--bind", HOST, "--port", str(grpc), "--web-viewer-port", str(web_port),
               "--server-memory-limit", memory_limit]
    try:
        out = open_append(log) if log is not None else subprocess.DEVNULL     # never through a planted link
    except OSError as exc:
        raise StoreError(f"{log}: cannot open the viewer's log ({exc.strerror or exc}); a symlink there is "
                         "never followed") from None
    try:
        proc = popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                     env=rerun_env(), start_new_session=True)
    finally:
        if log is not None:
            out.close()
    viewer = Viewer(proc, grpc, web_port)
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise StoreError(f"the Rerun viewer exited at start (status {proc.returncode})"
                             + (f"; see {log}" if log is not None else ""))
        if listening(grpc) and (web_port is None or listening(web_port)):
            return viewer
        time.sleep(0.1)
    viewer.stop()
    raise StoreError(f"the Rerun viewer did not start within {START_TIMEOUT_S:.0f} s")


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def live_target(live: str | None, connect: str | None, out: str | Path, *, quiet: bool = False):
    """What ``--live [auto|native|web]`` / ``--connect URL`` ask for: ``(live, viewer)`` with
    ``live = {"grpc": ..., "web": ...}`` (what the run publishes and streams to) and the viewer
    spawned for it (None with ``--connect``), or ``(None, None)``."""
    if not (live or connect):
        return None, None
    if live and connect:
        raise StoreError("--live spawns a viewer, --connect uses a running one: give one of them")
    if connect:
        return {"grpc": check_live_url(connect), "web": None}, None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    viewer = spawn_viewer(web=live == "web" or (live == "auto" and not has_display()), log=out / ".rerun-viewer.log")
    if not quiet:
        print(f"tirl: live viewer at {viewer.live.get('web') or viewer.live['grpc']} (pid {viewer.proc.pid})",
              file=sys.stderr)
    return viewer.live, viewer
