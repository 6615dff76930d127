"""Minigrid tasks as tabular models: ``env.id = "minigrid:<ID>"`` (``tirl run --env minigrid:MiniGrid-Empty-8x8-v0``).

Minigrid (``minigrid==3.2.0``) has no model ``P``: this module builds one by enumerating the task's
reachable states, and ``gym_tasks`` turns it into the engine's ``TabularEnv`` the way it does every
Gymnasium model (``tabular_from_gym``: the expert from value iteration at ``agent.gamma``).

**Which tasks.** Only ids that Minigrid registers (``MiniGrid-*``, ``BabyAI-*``: the registry entry's
entry point is in ``minigrid``), never ``module:Name`` (an id with ``:`` would import a module). A task
must be deterministic and have at most ``MAX_STATES`` reachable states; otherwise a one-line
``ConfigError`` says which.

**The layout** is the one ``reset(seed=...)`` builds with the seed ``env.kwargs["seed"]`` (default
``LAYOUT_SEED``), not the run's seed: FourRooms' agent and goal, DoorKey's wall, door and key,
LavaGap's gap are drawn at reset, and every run (every seed of a sweep) of a config learns on the
same layout. The other ``env.kwargs`` go to ``gymnasium.make`` (``size``, ``max_steps``, ...).

**A state** is what Minigrid's ``step`` reads: the agent's cell, its direction (0 east, 1 south,
2 west, 3 north: Minigrid's ``agent_dir``), and the *object configuration* (a *layer*): every
non-wall object's cell, type, colour and state (a door open, closed or locked; a box's contents) and
what the agent carries. DoorKey's layers are, e.g., "key on the floor, door locked", "carrying the
key, door locked", "carrying the key, door open", and wherever the key can be dropped. Empty,
FourRooms and LavaGap have one layer.

**What is enumerated**: a breadth-first search from the reset state over every action, each step
Minigrid's own ``step`` on a private copy of the whole env per layer (a task's step may read its own
objects: Unlock ends when *its* door opens), set to the state's cell and direction with
``step_count`` 0; its observation is not rendered. A step that changes the objects (pickup, drop,
toggle) leads into another layer, and the copy it changed is restored. A step that
ends the episode (the goal, lava) leads to a *terminal* state, which is not expanded (the model's
moves from it end at once, like FrozenLake's holes). A step that draws from the env's random
generator (DynamicObstacles moves its obstacles) makes the task stochastic: refused. The search
stops as soon as it finds more than ``MAX_STATES`` states.

**State index**: states sorted by (layer, row, col, direction), layers numbered in the order the
search met them (0: the reset's). ``cell[s]`` is ``[row, col]`` (Minigrid's ``(x, y)`` is
``(col, row)``), ``direction[s]``, ``layer[s]``; ``layers`` describes each layer.

**Action table**: Minigrid's actions (0 left, 1 right, 2 forward, 3 pickup, 4 drop, 5 toggle,
6 done) less those that change nothing in any state the search met (``done`` always; ``pickup``,
``drop``, ``toggle`` on a task without objects). Model action ``a`` is Minigrid action ``actions[a]``:
Empty, FourRooms and LavaGap keep (left, right, forward), DoorKey keeps (left, right, forward,
pickup, drop, toggle).

**Reward**: what Minigrid's step returns with the step count at 1: ``1 - 0.9 / max_steps`` on the
step into the goal, 0 on every other step (lava, a bump, a turn). Minigrid pays
``1 - 0.9 * step_count / max_steps`` at the goal, and no tabular state holds the step count; the
discount (``agent.gamma``, 0.99) is what makes a shorter way worth more here (the expert of value
iteration takes a shortest way, as Minigrid's reward asks). Lava and a timeout return 0 in both.
(A per-step cost with the goal's 1, whose undiscounted return would be Minigrid's exactly, makes the
lava an early exit worth more than the wandering before the goal is found: measured on LavaGapS5,
the agent without a teacher then ran 2,000 episodes in 2,017 steps, nearly all one step into the
lava.) The engine's own step cut replaces ``max_steps``' truncation.

**The bound**: ``MAX_STATES`` states, about three times the paper's 60x60 maze: the learned tables
and every episode's maps grow with S x A, and the search takes about 0.2 ms per state (six or seven
steps). Measured with seed 0 (docs/gymnasium.md): LavaGapS5 20 states, Empty-8x8 142, DoorKey-5x5
270, FourRooms 1,040, DoorKey-8x8 9,210 (85 layers: wherever the key can be dropped, the door
locked, closed or open); DoorKey-16x16 passes the bound and is refused.
"""

from __future__ import annotations

import copy
import difflib
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from tirl_core.spec.config import MINIGRID_PREFIX, ZoneConfig
from tirl_core.spec.text import ConfigError

MAX_STATES = 10_000          # the largest model enumerated: its search stops past this many states
ID_STARTS = ("MiniGrid-", "BabyAI-")   # how the ids Minigrid registers begin
LAYOUT_SEED = 0              # the reset seed that fixes a task's layout unless env.kwargs["seed"] says another
ACTION_NAMES = ("left", "right", "forward", "pickup", "drop", "toggle", "done")   # Minigrid's Actions
ARROWS = ">v<^"                # agent_dir 0..3: east, south, west, north (Minigrid's DIR_TO_VEC: +x, +y, -x, -y)
# How a layer's map draws each object (a door: '/' open, 'D' closed, 'L' locked); an unlisted type: '?'
LETTERS = {"wall": "#", "goal": "G", "lava": "~", "key": "K", "ball": "o", "box": "B", "floor": "."}
STATIC = ("wall", "goal", "lava", "floor")   # objects no step moves or changes: not named in a layer's description


@dataclass(frozen=True)
class MinigridModel:
    """The enumerated model of one Minigrid task: ``P`` in Gymnasium's toy-text convention
    (``P[s][a] = [(1.0, s', r, terminated)]``), the start, and what each state is."""

    env_id: str
    seed: int                      # the reset seed of the layout
    P: dict
    initial: np.ndarray            # (S,) the start distribution: 1 at the reset state
    actions: tuple                 # Minigrid action of each model action
    cell: np.ndarray               # (S, 2) [row, col] of the agent
    direction: np.ndarray          # (S,) 0 east, 1 south, 2 west, 3 north
    layer: np.ndarray              # (S,) the object configuration
    terminal: np.ndarray           # (S,) reached only by a step that ends the episode (never acted in)
    layers: tuple                  # a description of each layer ("carrying yellow key; yellow door at [1, 2] open")
    maps: tuple                    # per layer: rows of letters (LETTERS, '.' empty)
    max_steps: int
    seconds: float                 # how long the enumeration took

    @property
    def n_states(self) -> int:
        return len(self.direction)

    @property
    def shape(self) -> tuple[int, int]:
        """The Minigrid grid (rows, cols), its outer walls included."""
        return len(self.maps[0]), len(self.maps[0][0])

    @property
    def action_names(self) -> tuple:
        return tuple(ACTION_NAMES[a] for a in self.actions)

    @property
    def initial_state_distrib(self) -> np.ndarray:
        return self.initial

    def render_text(self, s: int) -> str:
        """The layer's map with the agent's arrow on its cell."""
        rows = [list(r) for r in self.maps[int(self.layer[s])]]
        r, c = self.cell[s]
        rows[r][c] = ARROWS[int(self.direction[s])]
        return "\n".join("".join(row) for row in rows)

    def states_at(self, cells: np.ndarray) -> np.ndarray:
        """The states whose agent stands on a cell of the (rows, cols) bool mask ``cells``, sorted."""
        return np.flatnonzero(cells[self.cell[:, 0], self.cell[:, 1]])


def check_task(env_id: str) -> None:
    """A ConfigError unless ``env_id`` is a task Minigrid registers (never a ``module:Name`` import)."""
    import gymnasium
    import minigrid  # noqa: F401  (registers its tasks)
    ids = sorted(k for k, spec in gymnasium.registry.items() if _is_minigrid(spec))
    if ":" not in env_id and env_id in ids:
        return
    close = difflib.get_close_matches(env_id, ids, n=3)
    hint = f"did you mean {', '.join(close)}?" if close else f"e.g. {', '.join(ids[:3])}"
    raise ConfigError(f"env.id={MINIGRID_PREFIX}{env_id}: not a task Minigrid registers ({len(ids)} are: {hint})")


def enumerate_env(env, env_id: str, seed: int = LAYOUT_SEED, max_states: int = MAX_STATES) -> MinigridModel:
    """The model of the Minigrid env ``env`` (from ``gymnasium.make``) laid out by ``reset(seed=seed)``;
    a one-line ConfigError for a stochastic task or one with more than ``max_states`` states."""
    where = f"env.id={MINIGRID_PREFIX}{env_id}"
    began = time.perf_counter()
    u = env.unwrapped
    u.reset(seed=seed)
    u.gen_obs = lambda: None      # the observation is never read here, and rendering it is most of a step
    shared = _unchanging(u)

    def clone(e):                 # the whole env: a task's step may read its own objects (Unlock's self.door)
        return copy.deepcopy(e, dict(shared))

    live, pristine = [clone(u)], [clone(u)]   # per layer: the env stepped on, and an untouched copy to restore
    start = (_cell(u), int(u.agent_dir))
    layer_of = {_signature(u): 0}
    maps = [_map(u.grid)]
    described = [_describe(u)]
    index = {(0, *start): 0}
    keys = [(0, *start)]
    outcomes: list = [None]                           # per state: [(next id, reward, terminated)] per action
    queue, queued = deque([0]), {0}
    while queue:
        sid = queue.popleft()
        k, cell, d = keys[sid]
        row = []
        for a in range(len(ACTION_NAMES)):
            e = live[k]
            e.agent_pos, e.agent_dir, e.step_count = (cell[1], cell[0]), d, 0
            before = e.np_random.bit_generator.state
            try:
                _, reward, terminated, _, _ = e.step(a)
            except Exception as exc:   # a task's own step code, on a state its episodes may never reach
                raise ConfigError(f"{where}: Minigrid's step ({ACTION_NAMES[a]} at {list(cell)}) failed: "
                                  f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
            if e.np_random.bit_generator.state != before:
                raise ConfigError(f"{where}: the task is stochastic ({ACTION_NAMES[a]} draws from the env's random "
                                  "generator); TIRL enumerates deterministic Minigrid tasks only")
            sig = _signature(e)
            k2 = layer_of.get(sig)
            if k2 != k:                      # the step changed the objects: the layer's own stay as they were
                if k2 is None:
                    k2 = layer_of[sig] = len(live)
                    live.append(clone(e))
                    pristine.append(clone(e))
                    maps.append(_map(e.grid))
                    described.append(_describe(e))
                live[k] = clone(pristine[k])
            key = (k2, _cell(e), int(e.agent_dir))
            nid = index.get(key)
            if nid is None:
                nid = index[key] = len(keys)
                keys.append(key)
                outcomes.append(None)
                if len(keys) > max_states:
                    raise ConfigError(f"{where}: more than {max_states:,} reachable states (the bound of an "
                                      "enumerated Minigrid model, minigrid_tasks.MAX_STATES); take a smaller task")
            if not terminated and nid not in queued:
                queued.add(nid)
                queue.append(nid)
            row.append((nid, float(reward), bool(terminated)))
        outcomes[sid] = row
    return _model(env_id, seed, keys, outcomes, maps, described, int(u.max_steps), began)


def zone_states(zone: ZoneConfig, model: MinigridModel, path_states: list[int], where: str) -> list[int]:
    """A zone drawn on the Minigrid grid as the states it covers: every state whose agent stands on
    one of its cells (any direction, any layer). ``kind = "states"`` is kept as given; a square with
    ``row = col = -1`` is centred on the cell at ``path_fraction`` of the optimal path ``path_states``.

    The geometry is ``teachers.zones.zone_mask``'s on a grid (same placement, same messages), drawn
    here on Minigrid's grid, which is not the states' grid: the env room cannot import the teachers'."""
    if zone.kind == "states":
        return list(zone.states)
    rows, cols = model.shape
    mask = np.zeros((rows, cols), dtype=bool)
    grid = f"{rows}x{cols} grid of {model.env_id}"
    if zone.kind == "mask":
        for i, cell in enumerate(zone.cells):
            if not (isinstance(cell, (list, tuple)) and len(cell) == 2 and all(isinstance(v, int) for v in cell)):
                raise ConfigError(f"{where}.cells.{i}={cell!r}: a cell is [row, col]")
            if not (0 <= cell[0] < rows and 0 <= cell[1] < cols):
                raise ConfigError(f"{where}.cells.{i}={cell!r} is outside the {grid}")
            mask[cell[0], cell[1]] = True
    elif zone.kind == "square":
        edge = zone.edge
        if edge > min(rows, cols):
            raise ConfigError(f"{where}: edge {edge} is larger than the {grid}")
        path = _cell_path(model, path_states)
        pr, pc = path[min(len(path) - 1, int(round(zone.path_fraction * (len(path) - 1))))]
        row = int(np.clip(pr - edge // 2, 0, rows - edge)) if zone.row < 0 else zone.row
        col = int(np.clip(pc - edge // 2, 0, cols - edge)) if zone.col < 0 else zone.col
        if row + edge > rows or col + edge > cols:
            raise ConfigError(f"{where}: square at row {row}, col {col} with edge {edge} extends outside the {grid}")
        mask[row:row + edge, col:col + edge] = True
    else:   # diagonal
        r, c = np.indices((rows, cols))
        diff = c - r - zone.offset
        mask = (diff >= -(zone.width // 2)) & (diff < zone.width - zone.width // 2)
    states = model.states_at(mask)
    if model.terminal[states].all():
        raise ConfigError(f"{where}: the zone covers no cell the agent acts on in the {grid}")
    return states.tolist()


# ----------------------------------------------------------------------------- the search's pieces

def _is_minigrid(spec) -> bool:
    entry = spec.entry_point
    module = entry.split(":")[0] if isinstance(entry, str) else getattr(entry, "__module__", "")
    return module.split(".")[0] == "minigrid"


def _unchanging(u) -> dict:
    """A deepcopy memo that shares what no step changes (walls, goal, lava, floor; the spaces; the
    random generator, which no step of an enumerated task may draw from) among the env's copies."""
    kept = [o for o in u.grid.grid if o is not None and o.type in STATIC]
    kept += [u.observation_space, u.action_space, u.np_random, u.spec]
    return {id(o): o for o in kept if o is not None}


def _cell(u) -> tuple[int, int]:
    x, y = u.agent_pos
    return int(y), int(x)


def _signature(u) -> tuple:
    """The layer of the env's present state: every non-wall object (cell, encoding, a box's contents)
    and what the agent carries."""
    objects = tuple((i, o.encode(), o.contains.encode() if o.contains is not None else None)
                    for i, o in enumerate(u.grid.grid) if o is not None and o.type != "wall")
    return objects, _encoded(u.carrying)


def _encoded(obj) -> tuple | None:
    if obj is None:
        return None
    return obj.encode(), _encoded(obj.contains)


def _letter(obj) -> str:
    if obj is None:
        return "."
    if obj.type == "door":
        return "/" if obj.is_open else "L" if obj.is_locked else "D"
    return LETTERS.get(obj.type, "?")


def _map(grid) -> tuple:
    return tuple("".join(_letter(grid.get(x, y)) for x in range(grid.width)) for y in range(grid.height))


def _describe(u) -> str:
    """The objects a step can move or change, and what the agent carries: a layer's name."""
    parts = []
    for i, o in enumerate(u.grid.grid):
        if o is not None and o.type not in STATIC:
            state = (" open" if o.is_open else " locked" if o.is_locked else " closed") if o.type == "door" else ""
            parts.append(f"{o.color} {o.type} at [{i // u.grid.width}, {i % u.grid.width}]{state}")
    if u.carrying is not None:
        parts.insert(0, f"carrying {u.carrying.color} {u.carrying.type}")
    return "; ".join(parts) or "no objects"


def _cell_path(model: MinigridModel, path_states: list[int]) -> list[tuple[int, int]]:
    """The cells the agent crosses along a path of states (turning on a cell counts it once)."""
    cells: list[tuple[int, int]] = []
    for s in path_states:
        cell = (int(model.cell[s, 0]), int(model.cell[s, 1]))
        if not cells or cells[-1] != cell:
            cells.append(cell)
    return cells


def _model(env_id: str, seed: int, keys: list, outcomes: list, maps: list, described: list, max_steps: int,
           began: float) -> MinigridModel:
    """Index the searched states by (layer, row, col, direction), keep the actions that do something,
    and write P."""
    order = sorted(range(len(keys)), key=lambda i: (keys[i][0], *keys[i][1], keys[i][2]))
    new = np.empty(len(keys), dtype=np.int64)
    new[order] = np.arange(len(keys))
    actions = tuple(a for a in range(len(ACTION_NAMES))
                    if any(row is not None and row[a] != (sid, 0.0, False) for sid, row in enumerate(outcomes)))
    P: dict = {}
    for old in order:
        s = int(new[old])
        row = outcomes[old]
        if row is None:     # terminal: every move ends the episode where it is
            P[s] = {a: [(1.0, s, 0.0, True)] for a in range(len(actions))}
        else:
            P[s] = {a: [(1.0, int(new[row[m][0]]), row[m][1], row[m][2])] for a, m in enumerate(actions)}
    initial = np.zeros(len(keys))
    initial[new[0]] = 1.0
    ordered = [keys[i] for i in order]
    return MinigridModel(
        env_id=env_id, seed=seed, P=P, initial=initial, actions=actions,
        cell=np.array([k[1] for k in ordered], dtype=np.int64).reshape(-1, 2),
        direction=np.array([k[2] for k in ordered], dtype=np.int64),
        layer=np.array([k[0] for k in ordered], dtype=np.int64),
        terminal=np.array([outcomes[i] is None for i in order], dtype=bool),
        layers=tuple(described), maps=tuple(maps), max_steps=max_steps, seconds=time.perf_counter() - began)
