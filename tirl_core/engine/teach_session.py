"""Teaching sessions: a person teaches the agent through ``Session`` (``tirl teach``, the Teach view).

``TeachSession`` keeps the signal log (``tirl_core.spec.signal_log``) of a live session and plays batches
of steps for the page: ``advance(events, n)`` applies the person's events (feedback to the last
step played, an instruction to the next step) and plays up to ``n`` steps. The log, the seed, the
config and the number of steps determine everything: ``TeachSession.replayed`` rebuilds a session
from them (resume), and the CLI stores a session by replaying it into the store's sink, so the
stored tables are those of a replay by construction, and a replay of the stored signals gives the
same tables bit for bit (tests/test_teach.py).
"""

from __future__ import annotations

import base64
import copy
import hashlib
import time
import uuid

import numpy as np

from tirl_core.spec.config import HUMAN, SIMULATED, RunConfig, TeacherConfig, load_config, validate
from tirl_core.spec.text import ConfigError
from tirl_core.spec.records import NO_TRUST_CODE, trust_codes
from .runner import NullSink, Sink, run_id_for
from .session import Session, SessionError
from tirl_core.spec.signal_log import (FEEDBACK, HUMAN_TEACHER, INSTRUCTION, MAX_TEACH_STEPS, STOP, Signal, explain,
                                      measured_sparsity, replay_plan, wall_clock_ms)

MAX_BATCH = 64              # steps per request (the page asks for ~speed x round trip)
HUMAN_NAME = "human"


def now_ms() -> int:
    return int(time.time() * 1000)


def teaching_config(preset: str, sets: list[str] | tuple = (), *, keep: list[int] | tuple = (),
                    zones_of: int | None = None, name: str = HUMAN_NAME) -> RunConfig:
    """The preset's maze and agent with the person as teacher 0 (kind human) and the preset's teachers
    at the indices ``keep`` beside them (MTIS). ``zones_of``: the person plays where the preset's
    teacher k errs: its zones become the person's (geometry only: ``in_zone_t0``, the zone maps and
    the in/out-of-zone figures then measure the person there; the engine still never speaks for
    them). Stored as experiment ``<preset's experiment>-human``, so the paper's claims, which read
    their own experiments, never pool a person's runs."""
    cfg = load_config(preset, sets=list(sets))
    for k in list(keep) + ([] if zones_of is None else [zones_of]):
        if not (isinstance(k, int) and 0 <= k < len(cfg.teachers)):
            raise ConfigError(f"teach: the preset {preset!r} has no teacher {k} (it has {len(cfg.teachers)})")
    zones = [] if zones_of is None else copy.deepcopy(cfg.teachers[zones_of].zones)
    cfg.teachers = ([TeacherConfig(name=name, kind=HUMAN, zones=zones)]
                    + [copy.deepcopy(cfg.teachers[k]) for k in keep])
    if not cfg.experiment.endswith("-human"):
        cfg.experiment = f"{cfg.experiment}-human"
    if cfg.env.is_gym:
        raise ConfigError("teach: a person teaches on the maze (a gym env has no maze to draw)")
    return validate(cfg)


def fingerprint(array: np.ndarray) -> str:
    """sha256 of an array's float64 bytes: the live session's tables, compared with a replay's."""
    return hashlib.sha256(np.ascontiguousarray(array, dtype=np.float64).tobytes()).hexdigest()


class TeachSession:
    """A live teaching session (see the module docstring). ``sitting``: 0, +1 per resume."""

    def __init__(self, cfg: RunConfig, seed: int, *, run_id: str | None = None, sink: Sink | None = None,
                 sitting: int = 0, blind: bool = False) -> None:
        if not cfg.teachers or cfg.teachers[HUMAN_TEACHER].kind != HUMAN:
            raise ConfigError("teach: teacher 0 of a teaching session must be of kind human")
        cfg = copy.deepcopy(cfg)
        cfg.seed = seed
        run_id = run_id or f"{run_id_for(cfg)}-human-{uuid.uuid4().hex[:8]}"
        self.session = Session(cfg, sink=sink or NullSink(), run_id=run_id)
        self.cfg, self.run_id, self.sitting = self.session.cfg, run_id, sitting
        self.blind = blind            # the person saw neither the optimal path nor the simulated zones
        self.signals: list[Signal] = []
        self._judged: dict[int, Signal] = {}        # global step -> its applied feedback (O(1) replacement)
        self._instructed: set[int] = set()          # global steps played with an applied instruction
        self._spoken: set[int] = set()              # global steps with either
        self.visited = np.zeros(self.session.engine.env.n_states, dtype=bool)   # cells with a trust worth reading
        self.pending: Signal | None = None            # the instruction waiting for the next step
        self.started_ms = now_ms()

    # ------------------------------------------------------------------ rebuilding
    @classmethod
    def replayed(cls, cfg: RunConfig, seed: int, run_id: str, signals: list[Signal], steps: int, *,
                 sink: Sink | None = None, sitting: int | None = None, blind: bool = False) -> TeachSession:
        """A session rebuilt from its log: ``steps`` steps with the logged signals, the stops cutting
        their episodes, exactly as they happened (the Session is deterministic)."""
        last_sitting = max((s.sitting for s in signals), default=0)
        self = cls(cfg, seed, run_id=run_id, sink=sink, sitting=last_sitting if sitting is None else sitting,
                   blind=blind)
        if not 0 <= int(steps) <= MAX_TEACH_STEPS:
            raise ConfigError(f"teach: {steps} steps, outside [0, {MAX_TEACH_STEPS:,}] (a session a person plays)")
        plan = replay_plan(signals)
        session = self.session
        if -1 in plan.stops:
            plan.stops.discard(-1)
        for g in range(int(steps)):
            a = plan.instruction.get(g)
            step = session.step(instruction={HUMAN_TEACHER: a} if a is not None else None)
            self.visited[[step.state, step.obs]] = True
            for f in plan.feedback.get(g, ()):
                session.give_feedback({HUMAN_TEACHER: f})
            if g in plan.stops:
                session.reset()
        self.signals = list(signals)
        self._judged = {s.step: s for s in self.signals if s.kind == FEEDBACK and s.applied}
        self._instructed = set(plan.instruction)
        self._spoken = self._instructed | self._judged.keys()
        return self

    # ------------------------------------------------------------------ the live loop
    @property
    def last_step(self) -> int:
        """Global index of the last step played (-1 before the first)."""
        return self.session.steps - 1

    def advance(self, events: list[dict], n: int) -> dict:
        """Apply the page's ``events`` (in press order), then play up to ``n`` steps; returns what the
        page draws: the steps played, the trust map, the counts."""
        received = now_ms()
        for e in events:
            self._event(e, received)
        played = []
        room = MAX_TEACH_STEPS - self.session.steps     # what a resume can replay (signal_log.MAX_TEACH_STEPS)
        if n and room <= 0:
            raise SessionError(f"teach: the session holds {MAX_TEACH_STEPS:,} steps, the most a session can: "
                               "stop it and start another")
        for _ in range(max(0, min(int(n), MAX_BATCH, room))):
            played.append(self._play())
            if self.session.done:
                break
        return self.view(played)

    def _event(self, e: dict, received: int) -> None:
        kind = e.get("kind")
        if kind not in (INSTRUCTION, FEEDBACK):
            raise SessionError(f"teach: unknown event kind {kind!r} (instruction or feedback)")
        value = e.get("value")
        if isinstance(value, bool) or not isinstance(value, int):
            raise SessionError(f"teach: event value {value!r} is not an integer")
        n_actions = self.session.engine.env.n_actions
        if kind == INSTRUCTION and not 0 <= value < n_actions:
            raise SessionError(f"teach: instruction {value} is not an action 0..{n_actions - 1}")
        if kind == FEEDBACK and value not in (-1, 1):
            raise SessionError(f"teach: feedback {value} is not +1 or -1")
        shown = e.get("shown")
        sig = Signal(seq=len(self.signals), kind=kind, value=value,
                     shown_step=shown if isinstance(shown, int) and not isinstance(shown, bool)
                     and -1 <= shown <= self.session.steps else -1,
                     source="click" if e.get("source") == "click" else "key", sitting=self.sitting,
                     pressed_at=wall_clock_ms(e.get("t"), received), received_at=received)
        self.signals.append(sig)
        if kind == INSTRUCTION:
            self.pending = sig                  # the last press before the next step applies
            return
        g = self.last_step
        if g < 0 or self.session._fill == 0:
            return       # nothing played yet, or since the stop (its episode was cut): nothing to judge
        old = self._judged.get(g)
        if old is not None:
            old.applied = False                 # replaced by this one
        self.session.give_feedback({HUMAN_TEACHER: value})
        self._place(sig, g)
        self._judged[g] = sig
        self._spoken.add(g)

    def _place(self, sig: Signal, g: int) -> None:
        rows = self.session._rows
        row = self.session._fill - 1            # the step just played is the buffer's last row
        sig.step, sig.applied = g, True
        sig.episode, sig.episode_step = int(rows["episode"][row]), int(rows["step"][row])

    def _play(self) -> dict:
        sig, self.pending = self.pending, None   # an instruction replaced before any step stays applied=False
        step = self.session.step(instruction={HUMAN_TEACHER: sig.value} if sig is not None else None)
        if sig is not None:
            self._place(sig, self.last_step)
            self._instructed.add(self.last_step)
            self._spoken.add(self.last_step)
        self.visited[[step.state, step.obs]] = True
        return self._describe(step)

    def _describe(self, step) -> dict:
        agent = self.cfg.agent
        k = HUMAN_TEACHER
        pi = self.session.engine.arrays["pi"]
        instr = int(step.instructions[k])
        return {"g": self.last_step, "episode": step.episode, "step": step.step, "state": step.state,
                "action": step.action, "next": step.obs, "terminal": step.terminated, "truncated": step.truncated,
                "chooser": step.chooser, "instruction": instr, "instructions": step.instructions.tolist(),
                "feedback": int(step.feedback[k]), "trust": round(float(step.trust[k]), 4),
                "why": explain(instr, step.action, step.chooser, float(step.trust[k]), k=k,
                               trust_threshold=agent.trust_threshold, ifr=agent.ifr,
                               n_teachers=len(self.session.names), trust_mode=self.cfg.reading.trust),
                "probs": [round(float(p), 4) for p in pi[step.obs]]}

    def stop(self) -> None:
        """The person stopped: logged, and the episode in progress is cut (what a replay does there)."""
        received = now_ms()
        self.signals.append(Signal(seq=len(self.signals), kind=STOP, value=0, step=self.last_step, applied=True,
                                   source="key", sitting=self.sitting, pressed_at=received, received_at=received))
        if self.pending is not None:
            self.pending.applied, self.pending = False, None
        self.session.reset()

    # ------------------------------------------------------------------ what the page and the store see
    def view(self, played: list[dict]) -> dict:
        s = self.session
        trust = s.engine.arrays["trust"][HUMAN_TEACHER]
        codes = trust_codes(trust)
        codes[~self.visited] = NO_TRUST_CODE       # never visited: its trust is the initial value, nothing learned
        tally = s.tally
        return {"steps": played, "state": s.state, "global": s.steps, "episodes": tally.episodes, "streak": tally.streak,
                "done": s.done, "trust_codes": base64.b64encode(codes.tobytes()).decode("ascii"),
                "probs": [round(float(p), 4) for p in s.engine.arrays["pi"][s.state]],
                "signals": len(self.signals), **self.rates()}

    def rates(self) -> dict:
        """``measured_sparsity`` of the log, from the counts kept as it grows (O(1) per request)."""
        n = max(int(self.session.steps), 1)
        return {"instruction_sparsity": round(len(self._instructed) / n, 6),
                "feedback_sparsity": round(len(self._judged) / n, 6),
                "sparsity": round(len(self._spoken) / n, 6)}

    def used(self) -> int:
        """``used_signals`` of the log, from the same counts."""
        return len(self._instructed) + len(self._judged)

    def fingerprints(self) -> dict:
        s = self.session
        return {"trust": fingerprint(s.trust), "h": fingerprint(s.h), "v": fingerprint(s.v),
                "policy": fingerprint(s.policy)}

    def stored_config(self) -> RunConfig:
        """The config to store: the person's measured sparsities on teacher 0 (the engine never draws
        for a human teacher, so the stored config replays the same run)."""
        cfg = copy.deepcopy(self.cfg)
        rates = measured_sparsity(self.signals, self.session.steps)
        human = cfg.teachers[HUMAN_TEACHER]
        human.sparsity, human.instruction_sparsity, human.feedback_sparsity = (
            rates["sparsity"], rates["instruction_sparsity"], rates["feedback_sparsity"])
        return validate(cfg)

    def counterpart_config(self) -> RunConfig:
        """The stored config with teacher 0 simulated: an expert teaching as often as the person did
        (their measured sparsities), on the same maze, agent and simulated teachers."""
        cfg = self.stored_config()
        cfg.teachers[HUMAN_TEACHER].kind = SIMULATED
        return validate(cfg)

    def teaching_summary(self) -> dict:
        """The manifest's ``teaching`` section."""
        counts = {kind: sum(1 for s in self.signals if s.kind == kind and s.applied)
                  for kind in (INSTRUCTION, FEEDBACK)}
        stamps = [s.pressed_at for s in self.signals]
        return {"kind": HUMAN, "teacher": HUMAN_TEACHER, "steps": self.session.steps,
                "instructions": counts[INSTRUCTION], "feedback": counts[FEEDBACK],
                "events": len(self.signals), "sittings": self.sitting + 1, "blind": self.blind,
                "first_signal_at_ms": min(stamps, default=None), "last_signal_at_ms": max(stamps, default=None),
                **measured_sparsity(self.signals, self.session.steps)}



