"""``tirl teach``: a person teaches the agent (part of the composition root, beside ``cli.py``).

``tirl teach serve`` is the engine side of the Teach view: one process per teaching session,
talking JSON lines on stdin/stdout (one request line, one reply line):

- first reply (unasked): ``{"ok": true, "hello": {...run id, teacher names, Tthr, ifr}, "view": {...}}``
- ``{"op": "advance", "events": [{"kind": "instruction"|"feedback", "value": v, "shown": g, "t": ms,
  "source": "key"|"click"}...], "n": N}`` applies the events and plays up to N steps (``TeachSession``);
- ``{"op": "stop"}`` stores the session as a run (the log replayed into the store's sink) and exits.
Every reply is ``{"ok": true, ...}`` or ``{"ok": false, "error": "one line"}``. End of input (the
dashboard went away) or ``--idle-timeout`` seconds without a request store the session too. While
it runs, the log is journalled every few seconds in ``<store>/.teach/<run_id>.json``, from which
``--resume`` rebuilds a session whose process died before storing it.

``tirl teach verify RUN_ID`` replays a stored session's signals through the Session and checks the
stored steps, episodes and maps are those of the replay, bit for bit.
"""

from __future__ import annotations

import contextlib
import json
import select
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import CliError
from tirl_core.spec.config import RunConfig, from_dict, to_dict
from tirl_core.spec.signal_log import MAX_SIGNALS, MAX_TEACH_STEPS, signals_from_rows, valid_rows
from tirl_core.spec.records import ACTION_NAMES      # a person teaches on the maze: its four moves
from tirl_core.spec.text import one_line

if TYPE_CHECKING:   # the engine (numba) loads when a sitting starts, not with every `tirl` command
    from tirl_core.engine.teach_session import TeachSession

JOURNAL_EVERY_S = 3.0
MAX_EVENTS = 1000       # key presses in one request (a person gives a few per second)


class _Terminated(Exception):
    """SIGTERM while waiting for a request."""


def add_teach_parser(sub) -> None:
    t = sub.add_parser("teach", help="a person teaches the agent (the Teach view's engine; verify a stored session)")
    tsub = t.add_subparsers(dest="teach_command", required=True, parser_class=type(t))
    s = tsub.add_parser("serve", help="a teaching session over JSON lines on stdin/stdout (the Teach view starts it)")
    s.add_argument("--preset", help="the preset whose maze, agent and teachers are used")
    s.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of the preset, e.g. --set maze.size=15")
    s.add_argument("--keep", type=int, action="append", default=[], metavar="K",
                   help="keep the preset's teacher K beside the person (MTIS); repeatable")
    s.add_argument("--zones-of", type=int, metavar="K", help="the person plays where the preset's teacher K errs: "
                                                             "its zones become theirs (geometry only)")
    s.add_argument("--seed", type=int, default=0, help="run seed")
    s.add_argument("--blind", action="store_true", help="record that the person saw neither the optimal path nor "
                                                       "the simulated zones (the page hides them)")
    s.add_argument("--resume", metavar="RUN_ID", help="carry on a stopped session (its run, or its journal)")
    s.add_argument("--out", default="runs", help="store root")
    s.add_argument("--idle-timeout", type=float, default=1800.0, help="seconds without a request before the "
                                                                      "session is stored and the process ends")
    s.set_defaults(func=cmd_teach_serve)
    v = tsub.add_parser("verify", help="replay a stored teaching session's signals and compare with its tables")
    v.add_argument("run_id")
    v.add_argument("--out", default="runs", help="store root")
    v.set_defaults(func=cmd_teach_verify)


# ----------------------------------------------------------------------------- rebuilding from the store

def load_session(root: Path, run_id: str) -> tuple[TeachSession, dict]:
    """A stopped session rebuilt: from its journal when one is left (the process died), else from the
    stored run. Returns (live session in its next sitting, where it came from)."""
    from tirl_core.engine.teach_session import TeachSession
    from tirl_logging import open_store
    from tirl_logging.human_signals import read_journal, read_signals
    journal = read_journal(root, run_id)
    if journal is not None:
        cfg, seed, steps, rows, blind = _checked_journal(journal, run_id)
        source = {"from": "journal"}
    else:
        store = open_store(root)
        manifest = store.manifest(run_id)
        if (manifest.get("teaching") or {}).get("kind") != "human":
            raise CliError(f"run {run_id!r} is not a teaching session (no teaching section in its manifest)")
        cfg, seed = from_dict(RunConfig, manifest["config"]), int(manifest["seed"])
        steps, rows = int(manifest["total_steps"]), read_signals(root, store.run_dir(run_id))
        blind = bool(manifest["teaching"].get("blind"))
        source = {"from": "run"}
    rows, dropped = valid_rows(rows, steps, len(ACTION_NAMES))
    if dropped:
        source["dropped"] = dropped
    signals = signals_from_rows(rows)
    session = TeachSession.replayed(cfg, seed, run_id, signals, steps, blind=blind)
    session.sitting = max((s.sitting for s in signals), default=-1) + 1
    return session, source


def _checked_journal(journal: dict, run_id: str) -> tuple:
    """A journal's fields, each typed and ranged (a journal is anyone's file), or one CliError line."""
    where = f"teach: the journal of {run_id}"
    config, seed, steps, rows = (journal.get(k) for k in ("config", "seed", "steps", "signals"))
    if not isinstance(config, dict):
        raise CliError(f"{where}: config is not a table")
    cfg = from_dict(RunConfig, config)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise CliError(f"{where}: seed {one_line(repr(seed), 40)} is not an integer >= 0")
    if isinstance(steps, bool) or not isinstance(steps, int) or not 0 <= steps <= MAX_TEACH_STEPS:
        raise CliError(f"{where}: steps {one_line(repr(steps), 40)} is not an integer in [0, {MAX_TEACH_STEPS:,}]")
    if not isinstance(rows, list) or len(rows) > MAX_SIGNALS:
        raise CliError(f"{where}: signals is not a list of at most {MAX_SIGNALS:,} events")
    if journal.get("run_id") != run_id:
        raise CliError(f"{where}: it names another run ({one_line(repr(journal.get('run_id')), 60)})")
    return cfg, seed, steps, rows, bool(journal.get("blind"))


def store_session(root: Path, live: TeachSession) -> dict:
    """Store ``live`` as a run: its log replayed through a fresh Session into the store's sink (the
    stored tables are the replay's), the signal table beside them, the teaching summary in the
    manifest. Returns where it went and the live session's fingerprints (equal to the replay's)."""
    from tirl_core.engine.teach_session import TeachSession, now_ms
    from tirl_logging import make_run_sink
    from tirl_logging.human_signals import HumanSignalsWriter, remove_journal
    rows, dropped = valid_rows([s.row() for s in live.signals], live.session.steps, len(ACTION_NAMES))
    sink = make_run_sink(root, progress=False)
    from tirl_core.spec.toml_file import config_toml
    sink.writers["human"] = HumanSignalsWriter(lambda: rows, config_toml(live.counterpart_config()))
    signals = signals_from_rows(rows) if dropped else live.signals    # what is valid is stored, never nothing
    stored = TeachSession.replayed(live.stored_config(), live.cfg.seed, live.run_id, signals,
                                   live.session.steps, sink=sink, sitting=live.sitting, blind=live.blind)
    # the live session's learned tables (sha256 of float64 bytes): a replay of the stored signals gives them
    sink.manifest["teaching"] = {**live.teaching_summary(), "fingerprints": live.fingerprints(),
                                 "sitting_wall_time_s": round((now_ms() - live.started_ms) / 1000, 3)}
    result = stored.session.close()
    if not dropped and stored.fingerprints() != live.fingerprints():   # cannot happen: the Session is deterministic
        raise CliError(f"teach: the replay of {live.run_id} differs from the live session")
    remove_journal(root, live.run_id)
    return {"run_id": live.run_id, "run_dir": str(sink.run_dir), "status": result.status,
            "episodes": result.episodes, "total_steps": result.total_steps, "fingerprints": stored.fingerprints(),
            "dropped": dropped}


def journal(root: Path, live: TeachSession) -> None:
    from tirl_logging.human_signals import write_journal
    write_journal(root, {"run_id": live.run_id, "seed": live.cfg.seed, "config": to_dict(live.cfg), "blind": live.blind,
                         "steps": live.session.steps, "signals": [s.row() for s in live.signals]})


# ----------------------------------------------------------------------------- the commands

_REPLIES = None     # the protocol's stream: the process's stdout, kept apart from anything a library prints


def _replies():
    """The real stdout for replies; fd 1 and ``sys.stdout`` then go to stderr, so no print of a
    library (numba, rerun) can break a reply line."""
    global _REPLIES
    if _REPLIES is None:
        import os
        sys.stdout.flush()
        _REPLIES = os.fdopen(os.dup(1), "w", buffering=1)
        os.dup2(2, 1)
        sys.stdout = sys.stderr
    return _REPLIES


def _view(live, view: dict) -> dict:
    """The session's view with ``used``: the signals the run used, the count its stored run holds
    (``signals`` counts every press, replaced ones and stops too)."""
    return {**view, "used": live.used()}


def _reply(doc: dict) -> None:
    out = _replies()
    out.write(json.dumps(doc, separators=(",", ":")) + "\n")
    out.flush()


def _hold_session(stack: contextlib.ExitStack, root: Path, run_id: str) -> None:
    """One live session per run: this process holds ``run_id``'s session lock until it ends, or
    refuses in one line naming the process that holds it."""
    from tirl_logging.locks import session_lock
    holder = stack.enter_context(session_lock(root, run_id))
    if holder is not None:
        raise CliError(f"teach: run {run_id} is being taught by another session ({holder}): one live session per run")


def cmd_teach_serve(args) -> int:
    with contextlib.ExitStack() as stack:
        return _serve(args, stack)


def _serve(args, stack: contextlib.ExitStack) -> int:
    from tirl_core.engine.teach_session import TeachSession, teaching_config
    root = Path(args.out)
    _replies()
    try:
        if args.resume:
            _hold_session(stack, root, args.resume)
            live, source = load_session(root, args.resume)
        else:
            if not args.preset:
                raise CliError("teach serve: give --preset (a new session) or --resume RUN_ID")
            live = TeachSession(teaching_config(args.preset, args.sets, keep=args.keep, zones_of=args.zones_of),
                                args.seed, blind=args.blind)
            _hold_session(stack, root, live.run_id)
            source = {"from": "new"}
    except Exception as exc:  # noqa: BLE001 - the page shows the reason
        _reply({"ok": False, "error": one_line(exc)})
        raise
    agent = live.cfg.agent
    _reply({"ok": True, "hello": {"run_id": live.run_id, "teachers": live.session.names, "sitting": live.sitting,
                                  "blind": live.blind,
                                  "trust_threshold": agent.trust_threshold, "ifr": agent.ifr,
                                  "config": to_dict(live.cfg), **source}, "view": _view(live, live.view([]))})
    last_journal, journalled = time.monotonic(), (live.session.steps, len(live.signals))
    waiting = {"now": False, "terminated": False}

    def on_terminate(*_):       # SIGTERM (the dashboard's server stopping): store, then end
        waiting["terminated"] = True
        if waiting["now"]:
            raise _Terminated   # only while waiting for a request: a step in progress finishes first

    signal.signal(signal.SIGTERM, on_terminate)
    while True:
        line = ""
        if not waiting["terminated"]:
            try:
                waiting["now"] = True
                ready, _, _ = select.select([sys.stdin], [], [], args.idle_timeout)
                line = sys.stdin.readline() if ready else ""
            except _Terminated:
                line = ""
            finally:
                waiting["now"] = False
        if not line:   # end of input, idle or terminated: keep what was taught
            if live.session.steps:
                live.stop()
                store_session(root, live)
            return 0
        try:
            request = json.loads(line)
            op = request.get("op") if isinstance(request, dict) else None
            if op == "advance":
                events = request.get("events") or []
                if not isinstance(events, list) or not all(isinstance(e, dict) for e in events):
                    raise CliError("teach: events must be a list of objects")
                if len(events) > MAX_EVENTS:
                    raise CliError(f"teach: {len(events)} events in one request, at most {MAX_EVENTS}")
                _reply({"ok": True, "view": _view(live, live.advance(events, request.get("n", 0)))})
            elif op == "stop":
                live.stop()
                if live.session.steps == 0:      # nothing was played: nothing to store
                    from tirl_logging.human_signals import remove_journal
                    remove_journal(root, live.run_id)
                    _reply({"ok": True, "stored": None})
                    return 0
                _reply({"ok": True, "stored": store_session(root, live)})
                return 0
            else:
                raise CliError(f"teach: unknown op {op!r} (advance or stop)")
        except Exception as exc:  # noqa: BLE001 - one bad request is refused, the session goes on
            _reply({"ok": False, "error": one_line(exc)})
        now, state = time.monotonic(), (live.session.steps, len(live.signals))
        if state != journalled and now - last_journal >= JOURNAL_EVERY_S:
            journal(root, live)
            last_journal, journalled = now, state


def cmd_teach_verify(args) -> int:
    from tirl_core.engine.teach_session import TeachSession
    import tempfile
    from tirl_logging import open_store
    from tirl_logging.human_signals import differing_tables, read_signals
    root = Path(args.out)
    store = open_store(root)
    manifest = store.manifest(args.run_id)
    cfg = from_dict(RunConfig, manifest["config"])
    signals = signals_from_rows(read_signals(root, store.run_dir(args.run_id)))
    with tempfile.TemporaryDirectory(prefix="tirl-teach-verify-") as tmp:
        from tirl_logging import make_run_sink
        sink = make_run_sink(tmp, progress=False, rerun=False)
        replay = TeachSession.replayed(cfg, int(manifest["seed"]), args.run_id, signals,
                                       int(manifest["total_steps"]), sink=sink)
        replay.session.close()
        bad = differing_tables(root, Path(tmp), args.run_id)
    if bad:
        raise CliError(f"teach verify: {args.run_id}: {'; '.join(bad)} differ from the replay of its signals")
    print(f"{args.run_id}: {len(signals)} signals, {manifest['total_steps']} steps: the replay of the stored "
          "signals gives the stored steps, episodes and maps bit for bit")
    return 0
