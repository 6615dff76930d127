"""The recording file of a run: Rerun's file writer kept quiet, and closed in a way that cannot hang.

On a full disk Rerun's file writer dies, prints coloured log lines of its own before the run's
one-line error, and its ``flush`` and ``disconnect`` then wait forever (seen in about one run in
five on a full tmpfs). The failure reaches the sink anyway, so those log targets are off (read
once, when rerun is first imported; a RUST_LOG the user sets wins), and ``finish`` closes the
recording on a helper thread, waited for only while the file still grows.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from .errors import StoreError

os.environ.setdefault("RUST_LOG", "warn,re_log_encoding=off,re_sdk=off")

FLUSH_WAIT_S = 5.0
LIVE_PATIENCE = 4    # waits without growth tolerated when a live viewer may be timing out (see finish)
_ABANDONED: list = []  # recordings whose file writer hung (kept referenced: never flushed again)


def finish(rec, path: Path, live_url: str | None = None) -> str | None:
    """Flush and close ``rec``, and never hang. Rerun's flush and disconnect wait forever when its
    file writer died (a full disk: about one run in five there), so they run on a helper thread and
    are waited for only while the recording still grows; a writer that stopped is left behind (and
    rerun's exit handler, which would wait for it too, is dropped) with a one-line error.

    ``live_url``: the recording also streams to a viewer there (``live.open_recording``). A viewer
    that went away fails the flush after the SDK's own connect timeouts (~6 s, then ~5 s more in
    disconnect, the file not growing meanwhile): that costs the stream, not the file, and the reason
    is returned (None when all went well)."""
    errors: list[BaseException] = []
    lost: list[str] = []
    done = threading.Event()

    def close() -> None:
        try:
            rec.flush(timeout_sec=1e9)
        except RuntimeError as exc:
            if not live_url:
                errors.append(exc)
            else:   # the gRPC sink gave up; the file sink got everything (disconnect writes its footer)
                lost.append(f"live stream to {live_url} lost: {(str(exc).splitlines() or [''])[0]}")
        except BaseException as exc:  # noqa: BLE001 - reported by the caller
            errors.append(exc)
        try:
            rec.disconnect()  # closes the file (footer included)
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)
        done.set()

    threading.Thread(target=close, name="rerun-close", daemon=True).start()
    size, patience = -1, (LIVE_PATIENCE if live_url else 1)
    while not done.wait(FLUSH_WAIT_S):
        now = path.stat().st_size if path.exists() else -1
        patience = patience - 1 if now <= size else (LIVE_PATIENCE if live_url else 1)
        if patience <= 0:
            import rerun as rr
            _ABANDONED.append(rec)
            rr.unregister_shutdown()
            raise StoreError(f"the Rerun recording stopped growing while it was closed ({path.name}, "
                             f"{max(now, 0):,} bytes): its file writer hung")
        size = now
    if errors:
        exc = errors[0]
        raise StoreError(f"the Rerun recording could not be closed ({type(exc).__name__}: "
                         f"{(str(exc).splitlines() or [''])[0]})") from exc
    return lost[0] if lost else None
