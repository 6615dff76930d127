"""Run configuration: one dataclass tree, TOML loading, ``--set`` overrides, validation.

Every field carries a one-line doc and its allowed values (``param``); those two facts drive the
validator, the CLI help and ``docs/config.md``. Table I of the paper gives the agent defaults.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, get_type_hints

from .text import ConfigError, parse_value, read_toml
from .text import shown as _shown
from .fields import MAX_EPISODES, MAX_MAZE_SIZE, MAX_NAME_LENGTH, MAX_TEACHERS, param
from .maze_file import described_size
from .error_config import ErrorConfig, check_error

PRESET_DIR = Path(__file__).parent / "presets"
# What a teacher's schedule phase can make it: the names config, manifests and tables hold. A
# behaviour's kernel code is its index here (records.BEHAVIOUR_CODES); what each does:
# teachers.BEHAVIOURS (the table) and teacher_signals.teacher_behaviour (the code).
BEHAVIOURS = ("expert", "erroneous", "silent")
SIMULATED, HUMAN = "simulated", "human"     # teacher kinds (a human teaches through the Session)
TEACHER_KINDS = (SIMULATED, HUMAN)
# How a teacher's signals are used (agent.advice); each model's rule: tirl_core.engine.kernel, its paper and
# assumptions: docs/advice-models.md. The first is the paper's and the default.
ADVICE_MODELS = ("tirl", "advise", "advise_online", "bayes", "bayes_threshold", "coach")
# The runs table's column of a run's advice model; null in a run stored before the field existed (TIRL's).
ADVICE_FIELD = "agent.advice"
# What each advice model keeps in the per-state trust map (trust_t* columns, maps.parquet's trust; its value
# before any signal: kernel.initial_trust). None: no trust, the map is NaN. The Trust and Teachers views and
# the teachers suite's detection AUC read it.
ADVICE_TRUST_MAP = {"tirl": "trust T(s) = Bhattacharyya coefficient of softmax H(s, .) and pi(s, .)",
                    "advise": "max_a P(a | s) of the teacher's label policy",
                    "advise_online": "max_a P(a | s) of the teacher's label policy",
                    "bayes": "posterior mean of the teacher's Beta reliability at s",
                    "bayes_threshold": "posterior mean of the teacher's Beta reliability at s",
                    "coach": None}



@dataclass
class MazeConfig:
    size: int = param(60, "edge of the square maze in cells (Table I: 60); the learned tables grow with size^2",
                      ge=3, le=MAX_MAZE_SIZE)
    model: str = param("thin", "wall model: thin (every cell a state, walls between cells: the paper's 60x60 cells) "
                               "or cells (walls are cells, the first wave's maze; kept for comparison and old stores)",
                       choices=("thin", "cells"))
    generator: str = param("dfs", "maze generator: dfs (depth-first + loops), walls (random wall cells; model=cells), "
                                  "open, file (the file's format sets the model)",
                           choices=("dfs", "walls", "open", "file"))
    loops: float = param(0.1, "dfs: fraction of remaining interior walls knocked down (alternative routes)", ge=0, le=1)
    wall_ratio: float = param(0.25, "walls: fraction of cells that are walls", ge=0, lt=0.9)
    seed: int = param(0, "seed of the maze generator (fixed per preset; independent of the run seed); 32 bits like "
                         "the run seed", ge=0, lt=2**32)
    file: str = param("", "generator=file: path of a maze file: .txt ('+--+' thin walls, or # . S G wall cells) "
                          "or .npy (next_state, or wall cells); see tirl_core/env/maze_formats.py (a path: at most 4096 "
                          "characters)", max_len=4096)


GYM_PREFIX = "gym:"               # a Gymnasium env with a known model P (tirl_core/env/gym_tasks.py)
MINIGRID_PREFIX = "minigrid:"     # a Minigrid task, enumerated into a model (tirl_core/env/minigrid_tasks.py)


@dataclass
class EnvConfig:
    id: str = param("maze", "the environment: maze (the paper's maze, the [maze] table), gym:<ID>, a Gymnasium env "
                            "with discrete observations and actions and a known model env.unwrapped.P, or "
                            "minigrid:<ID>, a deterministic Minigrid task Minigrid registers, enumerated into a model "
                            "(docs/gymnasium.md)", max_len=MAX_NAME_LENGTH)
    kwargs: str = param("{}", "gym:<ID>, minigrid:<ID>: keyword arguments of gymnasium.make, a JSON object (at most "
                              "4096 characters); for minigrid:<ID> also seed, the reset seed of the layout (default 0)",
                        max_len=4096)
    reward_scale: float = param(1.0, "gym:<ID>, minigrid:<ID>: the env's rewards times this (Table I's agent expects returns of "
                                     "order 1; CliffWalking learns with 0.01; above 1e6 the values only overflow)",
                                gt=0, le=1e6)

    @property
    def is_gym(self) -> bool:
        """A Gymnasium env (gym:<ID>, or a Minigrid task, which is one): not the maze."""
        return self.id.startswith((GYM_PREFIX, MINIGRID_PREFIX))

    @property
    def is_minigrid(self) -> bool:
        return self.id.startswith(MINIGRID_PREFIX)

    @property
    def gym_id(self) -> str:
        """The Gymnasium id, without its prefix."""
        return self.id[len(MINIGRID_PREFIX if self.is_minigrid else GYM_PREFIX):]


@dataclass
class ZoneConfig:
    kind: str = param("square", "zone geometry: square, diagonal (strip along the main diagonal), mask (explicit "
                                "cells), states (explicit state indices, for envs without a grid)",
                      choices=("square", "diagonal", "mask", "states"))
    row: int = param(-1, "square: top row of the zone; -1 = place it on the optimal path at path_fraction "
                         "(a row of the largest maze)", ge=-1, lt=MAX_MAZE_SIZE)
    col: int = param(-1, "square: left column of the zone; -1 = place it on the optimal path at path_fraction "
                         "(a column of the largest maze)", ge=-1, lt=MAX_MAZE_SIZE)
    edge: int = param(10, "square: edge length in cells (paper: 10; at most the largest maze)", ge=1,
                      le=MAX_MAZE_SIZE)
    path_fraction: float = param(0.5, "square with row/col -1: the zone is centred on the optimal-path cell this far along the path", ge=0, le=1)
    width: int = param(10, "diagonal: strip width in cells (at most twice the largest maze: wider covers it all)",
                       ge=1, le=2 * MAX_MAZE_SIZE)
    offset: int = param(0, "diagonal: shift of the strip (col - row) from the main diagonal (beyond the largest "
                           "maze's edge the strip misses every maze; larger values overflow the cell arithmetic)",
                        ge=-2 * MAX_MAZE_SIZE, le=2 * MAX_MAZE_SIZE)
    cells: list = param(factory=list, doc="mask: list of [row, col] cells of the zone (at most every cell of the "
                                          "largest maze)", max_len=MAX_MAZE_SIZE ** 2)
    states: list = param(factory=list, doc="states: list of state indices of the zone (at most as many as the "
                                           "largest maze has cells)", max_len=MAX_MAZE_SIZE ** 2)


@dataclass
class PhaseConfig:
    start_episode: int = param(0, "first episode (0-based) of this behaviour phase (an episode number: at most "
                                  "the episode bound)", ge=0, le=MAX_EPISODES)
    behaviour: str = param("erroneous", "expert (always right), erroneous (wrong inside its zones), silent (no signals)",
                           choices=BEHAVIOURS)


@dataclass
class TeacherConfig:
    name: str = param("teacher", "label of the teacher in logs and plots (it reaches legends and the store's key "
                                 "columns)", max_len=MAX_NAME_LENGTH)
    kind: str = param("simulated", "who gives the signals: simulated (the engine draws them) or human (a person in the "
                                   "Teach view: the engine never speaks for it, its sparsities are the measured ones)",
                      choices=TEACHER_KINDS)
    sparsity: float = param(0.0, "probability per step of a teaching signal (0 = silent, 1 = every step)", ge=0, le=1)
    instruction_sparsity: float = param(-1.0, "probability per step of an instruction; -1 = use sparsity", ge=-1, le=1)
    feedback_sparsity: float = param(-1.0, "probability per step of evaluative feedback; -1 = use sparsity", ge=-1, le=1)
    zones: list = param(factory=list, doc="erroneous zones (ZoneConfig tables): wrong instructions, flipped feedback "
                                          "(at most 64: each is a full-maze mask)", max_len=64)
    schedule: list = param(factory=lambda: [PhaseConfig()],
                           doc="behaviour phases by episode (PhaseConfig tables), sorted by start_episode (at most "
                               "1000 phases)", max_len=1000)
    error: ErrorConfig = param(factory=ErrorConfig, doc="how the teacher is wrong in its erroneous phases")

    @property
    def p_instruction(self) -> float:      # what the engine draws with: never for a person
        if self.kind == HUMAN:
            return 0.0
        return self.sparsity if self.instruction_sparsity < 0 else self.instruction_sparsity

    @property
    def p_feedback(self) -> float:
        if self.kind == HUMAN:
            return 0.0
        return self.sparsity if self.feedback_sparsity < 0 else self.feedback_sparsity


@dataclass
class AgentConfig:
    gamma: float = param(0.99, "environment discount factor gamma (Table I: 0.99)", ge=0, le=1)
    tau: float = param(2.5, "exploration temperature of the actor softmax (Table I: 2.5; above 1e6 every policy is "
                            "uniform)", gt=0, le=1e6)
    alpha_actor: float = param(6.0, "actor learning rate (Table I: 6; larger steps only overflow the learned tables)",
                               gt=0, le=1e3)
    alpha_critic: float = param(0.6, "critic learning rate (Table I: 0.6; larger steps only overflow the learned "
                                     "tables)", gt=0, le=1e3)
    alpha_teacher: float = param(0.7, "teacher value H learning rate (Table I: 0.7; larger steps only overflow the "
                                      "learned tables)", gt=0, le=1e3)
    gamma_teacher: float = param(0.75, "teacher discount factor for feedback credit (Table I: 0.75)", ge=0, le=1)
    batch_size: int = param(10, "mini-batch size N of replayed transitions per step (Table I: 10)", ge=1, le=1000)
    buffer_size: int = param(5000, "experience replay buffer size R (Table I: 5000; at most 1e6 transitions, "
                                   "~50 MB of buffer)", ge=1, le=1_000_000)
    ifr: float = param(0.6, "instruction-following ratio: chance to play a valid instruction (Table I: 0.6)", ge=0, le=1)
    trust_threshold: float = param(0.6, "trust threshold Tthr for following an instruction (Table I: 0.6)", ge=0, le=1)
    delta_agent_threshold: float = param(1e-4, "agent TD-error threshold of the trust gate (Table I: 1e-4; TD errors "
                                               "are bounded by the rewards, 1e6 lets every one pass)", ge=0, le=1e6)
    delta_teacher_threshold: float = param(1e-3, "teacher TD-error threshold of the trust gate (Table I: 1e-3; 1e6 "
                                                 "lets every one pass)", ge=0, le=1e6)
    advice: str = param("tirl", "how the teacher's signals are used (docs/advice-models.md): tirl (the paper: H by "
                                "SAFSA, trust = Bhattacharyya(softmax H, pi), instructions followed at T(s) >= Tthr), "
                                "advise (policy shaping, Griffith et al. 2013: label counts, the teacher's policy "
                                "C^D (1-C)^-D multiplied into pi, C = advice_c), advise_online (advise with C "
                                "estimated online from agreement with the agent's TD evidence), bayes (a Beta "
                                "reliability per state from that agreement; an instruction followed with "
                                "probability its posterior mean), bayes_threshold (followed at posterior mean >= "
                                "Tthr, with the ifr coin), coach (MacGlashan et al. 2017: feedback as the actor's "
                                "advantage, instructions unused, no trust)", choices=ADVICE_MODELS)
    advice_c: float = param(0.8, "advice=advise: the teacher's consistency C, the probability a label is right "
                                 "(Griffith et al. 2013; 0.5 ignores the teacher; 1 is taken as 1 - 1e-12)",
                            gt=0, le=1)


@dataclass
class ReadingConfig:
    """The points the paper leaves open (docs/readings.md), one option each.

    Defaults are the readings that reproduce the paper's figures in our measurements (see
    docs/readings.md); ``literal()`` returns the most literal reading of the text.
    """

    td_gate: str = param("signed", "trust gate: signed (delta <= thr, as Algorithm 4 prints it), abs (|delta| <= thr), none",
                         choices=("signed", "abs", "none"))
    no_feedback: str = param("skip", "a sample without feedback: skip (no H/trust update) or zero (used as f = 0)",
                             choices=("skip", "zero"))
    trust_state: str = param("s", "state whose trust is rewritten after a sample: s (s_j) or s_prev (whose H changed)",
                             choices=("s", "s_prev"))
    wrong_instruction: str = param("fixed", "an erroneous instruction: fixed (one wrong action per state) or random (each time)",
                                   choices=("fixed", "random"))
    replay_sampling: str = param("with_replacement", "mini-batch draw: with_replacement or without_replacement",
                                 choices=("with_replacement", "without_replacement"))
    replay_apply: str = param("sequential", "mini-batch updates: sequential (one after another) or batch (TD errors from pre-batch values)",
                              choices=("sequential", "batch"))
    trust: str = param("model", "trust source: model (Algorithm 4), off (instructions always valid), oracle (0 in zone, 1 outside)",
                       choices=("model", "off", "oracle"))


@dataclass
class TrainConfig:
    episodes: int = param(0, "fixed number of episodes; 0 = train until success_streak consecutive successes "
                             "(episode numbers are int32 columns)", ge=0, le=MAX_EPISODES)
    success_streak: int = param(100, "consecutive successful episodes that end training (paper: 100; at most the "
                                     "episode bound)", ge=1, le=MAX_EPISODES)
    max_episodes: int = param(3000, "guard: stop (reported as max_episodes) after this many episodes (episode "
                                    "numbers are int32 columns)", ge=1, le=MAX_EPISODES)
    step_cut_factor: int = param(100, "an episode is cut after step_cut_factor * size^2 steps (paper: 100; a gym env: "
                                      "x its number of states; the step within an episode is an int32 column: "
                                      "1000 * 1000^2 fits)", ge=1, le=1000)
    stop_after_cut_episodes: int = param(0, "guard: stop after this many consecutive cut episodes, outcome 'trapped'; "
                                            "0 = never (an agent held by wrong instructions can cost 1e8+ steps; at "
                                            "most the episode bound)", ge=0, le=MAX_EPISODES)
    chunk_steps: int = param(65536, "steps per kernel call (buffer size); results do not depend on it (the step "
                                    "buffers take ~130 bytes per step with 8 teachers)", ge=1, le=2**20)


@dataclass
class RunConfig:
    experiment: str = param("custom", "experiment name (the store folder under runs/)", max_len=MAX_NAME_LENGTH)
    seed: int = param(0, "seed of the run (agent, teachers, replay)", ge=0, lt=2**32)
    env: EnvConfig = param(factory=EnvConfig, doc="which environment: the maze or a Gymnasium env")
    maze: MazeConfig = param(factory=MazeConfig, doc="the maze (env.id = maze)")
    agent: AgentConfig = param(factory=AgentConfig, doc="actor-critic, teacher value and trust hyper-parameters")
    reading: ReadingConfig = param(factory=ReadingConfig, doc="named readings of the paper's open points")
    train: TrainConfig = param(factory=TrainConfig, doc="episode budget and stopping rule")
    teachers: list = param(factory=list, doc="simulated teachers (TeacherConfig tables); empty = no teacher")


# Lists of tables and the dataclass of their items.
LIST_ITEM_TYPES = {(TeacherConfig, "zones"): ZoneConfig, (TeacherConfig, "schedule"): PhaseConfig,
                   (RunConfig, "teachers"): TeacherConfig}


def literal_reading() -> ReadingConfig:
    """The most literal reading of the paper's text (|delta| gate, f = 0 when silent, T(s_j), random wrong)."""
    return ReadingConfig(td_gate="abs", no_feedback="zero", trust_state="s", wrong_instruction="random")


# ----------------------------------------------------------------------------- building

def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(path: str, value: Any, tp: Any) -> Any:
    """Convert a TOML/CLI value to the field's type, or raise a one-line ConfigError."""
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                return float(value)
            except OverflowError:  # a TOML integer beyond the float range
                raise ConfigError(f"{path}={_shown(value)} is too large for a float") from None
    elif tp is str:
        if isinstance(value, str):
            return value
    elif tp is list:
        if isinstance(value, list):
            return value
    raise ConfigError(f"{path}: expected {_type_name(tp)}, got {_shown(value)}")


@lru_cache(maxsize=None)
def _hints(cls: type) -> dict:
    """get_type_hints of a config dataclass, once (the store checks every manifest's config with it)."""
    return get_type_hints(cls)


def from_dict(cls: type, data: dict, path: str = "") -> Any:
    """Build dataclass ``cls`` from a nested dict; unknown keys and wrong types are errors."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: expected a table, got {_shown(data)}")
    hints = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            where = f"{path}." if path else ""
            name = f"{where}{key}"
            shown = name if name.isprintable() else repr(name)  # the message stays one line
            raise ConfigError(f"unknown config key {shown} (known: {', '.join(sorted(names))})")
    obj = cls()
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        fpath = f"{path}.{f.name}" if path else f.name
        tp = hints[f.name]
        value = data[f.name]
        if dataclasses.is_dataclass(tp):
            setattr(obj, f.name, from_dict(tp, value, fpath))
        elif (cls, f.name) in LIST_ITEM_TYPES:
            item_cls = LIST_ITEM_TYPES[(cls, f.name)]
            items = _coerce(fpath, value, list)
            setattr(obj, f.name, [item if isinstance(item, item_cls) else from_dict(item_cls, item, f"{fpath}.{i}")
                                  for i, item in enumerate(items)])
        else:
            setattr(obj, f.name, _coerce(fpath, value, tp))
    return obj


def to_dict(cfg: Any) -> dict:
    """Plain nested dict (TOML/JSON-ready) of a config."""
    return dataclasses.asdict(cfg)


def _check_field(path: str, value: Any, meta: dict) -> None:
    longest = meta.get("max_len")
    if isinstance(value, str):
        if longest is not None and len(value) > longest:
            raise ConfigError(f"{path}: {len(value):,} characters, at most {longest:,} allowed")
        if not value.isprintable():
            raise ConfigError(f"{path}={_shown(value)} holds a control character (newline, tab, ...)")
    if isinstance(value, list) and longest is not None and len(value) > longest:
        raise ConfigError(f"{path}: {len(value):,} items, at most {longest:,} allowed")
    if meta.get("choices") and value not in meta["choices"]:
        raise ConfigError(f"{path}={_shown(value)} is not one of {', '.join(map(str, meta['choices']))}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{path}={_shown(value)} must be a finite number")
        bounds = [("ge", ">=", lambda v, b: v >= b), ("gt", ">", lambda v, b: v > b),
                  ("le", "<=", lambda v, b: v <= b), ("lt", "<", lambda v, b: v < b)]
        for key, sym, ok in bounds:
            bound = meta.get(key)
            if bound is not None and not ok(value, bound):
                raise ConfigError(f"{path}={_shown(value)} out of range: must be {sym} {_num(bound)}")


def _validate_tree(obj: Any, path: str) -> None:
    for f in dataclasses.fields(obj):
        fpath = f"{path}.{f.name}" if path else f.name
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            _validate_tree(value, fpath)
        elif isinstance(value, list) and value and dataclasses.is_dataclass(value[0]):
            _check_field(fpath, value, f.metadata)
            for i, item in enumerate(value):
                _validate_tree(item, f"{fpath}.{i}")
        else:
            _check_field(fpath, value, f.metadata)


def validate(cfg: RunConfig) -> RunConfig:
    """Check every field against its range and the cross-field rules; return cfg or raise ConfigError.

    Rules that need the maze itself (zones inside the maze, start/goal free, goal reachable) are
    checked when the environment is built (``tirl_core.teachers.behaviours.build_teachers``, ``maze.build_maze``).
    """
    _validate_tree(cfg, "")
    if cfg.maze.generator == "file" and not cfg.maze.file:
        raise ConfigError("maze.file is required when maze.generator='file'")
    if cfg.maze.model == "thin" and cfg.maze.generator == "walls":
        raise ConfigError("maze.generator='walls' builds wall cells: use it with maze.model='cells'")
    for k, t in enumerate(cfg.teachers):
        starts = [p.start_episode for p in t.schedule]
        if not t.schedule:
            raise ConfigError(f"teachers.{k}.schedule is empty: give at least one phase")
        if starts != sorted(starts) or len(set(starts)) != len(starts) or starts[0] != 0:
            raise ConfigError(f"teachers.{k}.schedule start_episode values {starts} must start at 0 and increase")
        for z, zone in enumerate(t.zones):
            if zone.kind == "mask" and not zone.cells:
                raise ConfigError(f"teachers.{k}.zones.{z}: a mask zone needs cells")
            if zone.kind == "states" and not zone.states:
                raise ConfigError(f"teachers.{k}.zones.{z}: a states zone needs states")
        check_error(t.error, f"teachers.{k}.error")
    _validate_env(cfg.env)
    if len(cfg.teachers) > MAX_TEACHERS:
        raise ConfigError(f"teachers: {len(cfg.teachers)} teachers given, at most {MAX_TEACHERS} are supported")
    if cfg.train.episodes > cfg.train.max_episodes:
        raise ConfigError(f"train.episodes={cfg.train.episodes} exceeds train.max_episodes={cfg.train.max_episodes}")
    return cfg


def env_kwargs(env: EnvConfig) -> dict:
    """env.kwargs as a dict, or a one-line ConfigError."""
    try:
        value = json.loads(env.kwargs)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"env.kwargs={_shown(env.kwargs)} is not JSON: {exc.msg} (give an object like "
                          "'{\"map_name\": \"8x8\"}')") from None
    except RecursionError:
        raise ConfigError(f"env.kwargs={_shown(env.kwargs)} is nested too deeply") from None
    if not isinstance(value, dict):
        raise ConfigError(f"env.kwargs={_shown(env.kwargs)} must be a JSON object")
    return value


def check_registered_id(gym_id: str, shown: str) -> str:
    """A Gymnasium id as the registry names it (``FrozenLake-v1``, ``ns/Name-v0``), never ``module:Name``:
    ``gymnasium.make`` imports the module before the colon, so a config, a Launch axis or ``--env``
    would run any importable module (a planted ``<store>/evil.py`` included)."""
    if ":" in gym_id:
        raise ConfigError(f"env.id={_shown(shown)}: a Gymnasium env is a registered id such as FrozenLake-v1 or "
                          "MiniGrid-Empty-8x8-v0, never module:Name")
    return gym_id


def _validate_env(env: EnvConfig) -> None:
    if env.id != "maze" and not (env.is_gym and env.gym_id.strip()):
        raise ConfigError(f"env.id={_shown(env.id)}: expected maze, {GYM_PREFIX}<ID> or {MINIGRID_PREFIX}<ID>, e.g. "
                          f"{GYM_PREFIX}FrozenLake-v1, {MINIGRID_PREFIX}MiniGrid-Empty-8x8-v0")
    if env.is_gym:
        check_registered_id(env.gym_id, env.id)
    env_kwargs(env)
    if env.id == "maze" and (env.kwargs.strip() not in ("", "{}") or env.reward_scale != 1.0):
        raise ConfigError("env.kwargs and env.reward_scale apply to gym:<ID> and minigrid:<ID> envs; the maze is "
                          "configured in the [maze] table")



# ----------------------------------------------------------------------------- presets, TOML, --set

def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def merge(base: dict, update: dict) -> dict:
    """Recursive dict merge: tables merge, everything else (lists included) is replaced."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def apply_set(data: dict, assignment: str) -> dict:
    """Apply one ``key.path=value`` override (list items by index: teachers.0.sparsity=0.2)."""
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected key=value")
    key, raw = assignment.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(f"--set {assignment!r}: empty key segment")
    data = copy.deepcopy(data)
    node: Any = data
    # Walk the dataclass schema alongside the data so unknown keys fail before the value is used.
    cls: Any = RunConfig
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(f"--set {key}: index {part!r} out of range (list has {len(node)} items)")
            idx = int(part)
            if last:
                node[idx] = parse_value(raw)
            else:
                node = node[idx]
            continue
        if not isinstance(node, dict):  # an earlier --set put a value where a table belongs
            raise ConfigError(f"--set {key}: {'.'.join(parts[:i])} holds {_shown(node)}, not a table")
        names = {f.name: f for f in dataclasses.fields(cls)} if cls else {}
        if cls is not None and part not in names:
            raise ConfigError(f"--set {key}: unknown config key {part!r} (known: {', '.join(sorted(names))})")
        if last:
            node[part] = parse_value(raw)
            break
        hints = _hints(cls)
        tp = hints[part]
        if dataclasses.is_dataclass(tp):
            node = node.setdefault(part, {})
            cls = tp
        else:
            item_cls = LIST_ITEM_TYPES.get((cls, part))
            if item_cls is None:
                raise ConfigError(f"--set {key}: {part!r} is a value, not a table")
            node = node.setdefault(part, [])
            # Items of a list are tables of item_cls; the next segment is the index.
            cls = item_cls
    return data


def load_config(preset: str | None = None, config_file: str | None = None,
                sets: list[str] | tuple = (), sparsity: float | None = None,
                seed: int | None = None) -> RunConfig:
    """Resolve preset < TOML file < --set < (sparsity, seed) into a validated RunConfig."""
    data: dict = {}
    if preset:
        if preset not in preset_names():
            raise ConfigError(f"unknown preset {preset!r} (known: {', '.join(preset_names())})")
        data = read_toml(PRESET_DIR / f"{preset}.toml")
    if config_file:
        data = merge(data, read_toml(config_file))
    for assignment in sets:
        data = apply_set(data, assignment)
    cfg = from_dict(RunConfig, data)
    if sparsity is not None:
        _check_field("sparsity", sparsity, {"ge": 0.0, "le": 1.0})
        for t in cfg.teachers:
            t.sparsity = float(sparsity)
    if seed is not None:
        cfg.seed = seed
    cfg = validate(cfg)
    if cfg.maze.generator == "file":  # the file, not the default, says how large the maze is
        cfg.maze.size = described_size(cfg.maze.file)
    return cfg


def _num(bound: float) -> str:
    return str(int(bound)) if float(bound).is_integer() else f"{bound:g}"
