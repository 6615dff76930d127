"""The engine's environment: a tabular model (states, actions, outcome tables), from the maze or any
model given as ``P[s][a] = [(probability, next_state, reward, terminated), ...]`` (Gymnasium's toy-text
convention, ``env.unwrapped.P``).

Everything past the environment's builder sees a ``TabularEnv``: the kernel reads its tables, the
teachers its optimal actions and Q*, the zones its grid (an env without a grid is drawn and zoned as
one row of states: cell ``(0, s)`` is state ``s``, so every reader that reshapes a table to the
grid's ``shape`` works on it unchanged), the run's sinks its layout. The maze is one implementation
(``from_maze``); what only a maze has (walls between cells, the detour around a zone) is its
``maze``, the env's layout, ``None`` for a model env.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from tirl_core.spec.state_layout import StateLayout

from .layouts import maze_layout, model_layout
from .maze import Maze

VALUE_ITERATION_TOL = 1e-10     # stop when no Q value moves more than this
OPTIMAL_TOL = 1e-9              # an action is optimal when its Q* is this close to the best (relative)


@dataclass
class TabularEnv:
    """Outcome tables (S states, A actions, M outcomes at most) and what drawing and teachers need."""

    name: str                      # "maze" or the Gymnasium id
    next_state: np.ndarray         # (S, A, M) int32
    p_cum: np.ndarray              # (S, A, M) float64 cumulative outcome probabilities
    n_outcomes: np.ndarray         # (S, A) int64, >= 1
    reward: np.ndarray             # (S, A, M) float64
    terminal: np.ndarray           # (S, A, M) bool: the outcome ends the episode
    starts: np.ndarray             # (n,) int64 start states
    start_cum: np.ndarray          # (n,) float64 cumulative start probabilities
    goal_states: np.ndarray        # (S,) bool: entering one by a terminating outcome is reaching the goal
    opt: np.ndarray                # (S, A) bool optimal actions (the expert's choices)
    success_steps: int             # an episode succeeds when it reaches the goal within this many steps
    cut_steps: int                 # ... and is cut after this many
    shape: tuple[int, int]         # the grid (rows, cols), or (1, S) for an env without a grid
    has_grid: bool
    walls: np.ndarray              # (rows, cols) bool: cells where the agent never acts (walls, holes, cliff)
    start: tuple[int, int]         # the reference start cell (zones and the optimal path are placed from it)
    goal: tuple[int, int]          # the goal cell the optimal path ends in
    path: list                     # the optimal path as cells, start to goal
    action_names: tuple
    cells: list = field(default_factory=list)   # rows of letters for drawing: S start, G goal, H hole, X never entered
    maze: Maze | None = None       # the layout of a maze env (thin walls, zone reports, the recording); None for a model
    stochastic: bool = False
    q: np.ndarray | None = None    # (S, A) Q*: a model env's (its rewards at its gamma); None: in steps, on first use
    layout: StateLayout | None = None   # how the states are drawn (spec.state_layout); every builder sets it

    # ------------------------------------------------------------------ what the teachers and sinks read
    @property
    def n_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def n_actions(self) -> int:
        return self.next_state.shape[1]

    @property
    def size(self) -> int:
        """The maze edge for a square grid (maps reshape on it), else 0."""
        rows, cols = self.shape
        return rows if self.has_grid and rows == cols else 0

    @property
    def free_states(self) -> np.ndarray:
        return ~self.walls.ravel()

    def cell(self, s: int) -> tuple[int, int]:
        return divmod(int(s), self.shape[1])

    @property
    def grid_name(self) -> str:
        """What the grid is called in a message: '11x11 maze', '4x12 grid of CliffWalking-v1'."""
        rows, cols = self.shape
        return f"{rows}x{cols} maze" if self.maze is not None else f"{rows}x{cols} grid of {self.name}"

    def optimal_q(self) -> np.ndarray:
        """(S, A) Q*, what the Boltzmann and adversarial teachers read; value iteration (``q_values``).

        A model env's is in its own rewards at agent.gamma (``from_model`` needs it for the expert).
        Otherwise (the maze) it is in steps, computed here on first use: reward -1 per move,
        undiscounted, the goal states absorbing at 0, so Q*(s, a) = -(1 + the distance to the goal
        after the move) and a teacher's ``beta`` is per step. States that reach no goal get a row of 0.
        """
        if self.q is None:
            prob = np.diff(self.p_cum, axis=2, prepend=0.0)
            prob[np.arange(prob.shape[2])[None, None, :] >= self.n_outcomes[:, :, None]] = 0.0
            term = self.terminal.copy()
            term[self.goal_states] = True
            cost = np.full(prob.shape, -1.0)
            cost[self.goal_states] = 0.0
            self.q = q_values(self.next_state, prob, cost, term, gamma=1.0)
        return self.q

    def kernel_tables(self) -> dict:
        """The arrays of kernel.Env that describe the environment (names as in kernel.Env)."""
        return dict(nxt=self.next_state, p_cum=self.p_cum, n_out=self.n_outcomes, rew=self.reward,
                    term=self.terminal, opt=self.opt)

    def neighbourhood(self, centre: int, radius: int) -> np.ndarray:
        """(S,) bool: the states at most ``radius`` moves from ``centre`` (any action, any outcome)."""
        dist = np.full(self.n_states, -1, dtype=np.int64)
        dist[centre] = 0
        queue = deque([centre])
        while queue:
            s = queue.popleft()
            if dist[s] == radius:
                continue
            for a in range(self.n_actions):
                for m in range(self.n_outcomes[s, a]):
                    s2 = int(self.next_state[s, a, m])
                    if dist[s2] < 0 and not self.terminal[s, a, m]:
                        dist[s2] = dist[s] + 1
                        queue.append(s2)
        return dist >= 0

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_maze(cls, maze: Maze, step_cut_factor: int) -> TabularEnv:
        """The paper's maze: deterministic moves, -0.1/size^2 per step, +1 on the step into the goal."""
        n2 = maze.size ** 2
        nxt = np.ascontiguousarray(maze.transitions()[:, :, None], dtype=np.int32)
        term = nxt == maze.goal_state
        goal = np.zeros(maze.n_states, dtype=bool)
        goal[maze.goal_state] = True
        return cls(
            name="maze", next_state=nxt, p_cum=np.ones(nxt.shape), n_outcomes=np.ones(nxt.shape[:2], np.int64),
            reward=np.where(term, 1.0, -0.1 / n2), terminal=term,
            starts=np.array([maze.start_state], np.int64), start_cum=np.ones(1), goal_states=goal,
            opt=maze.optimal_actions(), success_steps=n2, cut_steps=step_cut_factor * n2,
            shape=(maze.size, maze.size), has_grid=True, walls=maze.walls, start=maze.start, goal=maze.goal,
            path=maze.optimal_path(), action_names=("up", "right", "down", "left"), maze=maze,
            layout=maze_layout(maze))

    @classmethod
    def from_model(cls, name: str, P: dict, n_states: int, n_actions: int, initial: np.ndarray, *,
                   gamma: float, step_cut_factor: int, grid: tuple[int, int] | None = None,
                   action_names: tuple | None = None, reward_scale: float = 1.0,
                   layout_of=model_layout) -> TabularEnv:
        """Any model ``P[s][a] = [(p, s', r, terminated), ...]`` with start distribution ``initial``,
        rewards times ``reward_scale``, drawn by ``layout_of(n_states, grid, cells, start_state, goal_states)``
        (``layouts.model_layout``: the grid, or a strip of states).

        The expert's actions are greedy in Q* (value iteration with discount ``gamma``). The goal is
        where the best-rewarded termination leads (a FrozenLake hole ends the episode too, with 0).
        """
        m_max = max(len(P[s][a]) for s in range(n_states) for a in range(n_actions))
        nxt = np.zeros((n_states, n_actions, m_max), np.int32)
        prob = np.zeros((n_states, n_actions, m_max))
        rew = np.zeros((n_states, n_actions, m_max))
        term = np.zeros((n_states, n_actions, m_max), bool)
        n_out = np.zeros((n_states, n_actions), np.int64)
        for s in range(n_states):
            for a in range(n_actions):
                outcomes = [o for o in P[s][a] if o[0] > 0]
                for m, (p, s2, r, done) in enumerate(outcomes):
                    nxt[s, a, m], prob[s, a, m], term[s, a, m] = int(s2), float(p), bool(done)
                    rew[s, a, m] = float(r) * reward_scale
                n_out[s, a] = len(outcomes)
                nxt[s, a, len(outcomes):] = nxt[s, a, 0]
        p_cum = np.cumsum(prob, axis=2)
        p_cum /= p_cum[:, :, -1:]                            # probabilities that sum to 1 - 1e-16 still end at 1
        initial = np.asarray(initial, dtype=np.float64)
        starts = np.flatnonzero(initial > 0).astype(np.int64)
        start_cum = np.cumsum(initial[starts]) / initial[starts].sum()

        ended = term & (np.arange(m_max)[None, None, :] < n_out[:, :, None])
        goal = np.zeros(n_states, bool)
        if ended.any():
            best = rew[ended].max()
            goal[nxt[ended & (rew >= best)]] = True
        q = q_values(nxt, prob, rew, term, gamma)
        best_q = q.max(axis=1, keepdims=True)
        opt = q >= best_q - OPTIMAL_TOL * (1.0 + np.abs(best_q))

        occupied = _occupied(starts, nxt, term, n_out)
        rows, cols = grid if grid is not None else (1, n_states)
        walls = (~occupied & ~goal).reshape(rows, cols)
        ref_start = int(starts[int(np.argmax(initial[starts]))])
        path_states = _greedy_path(ref_start, opt, nxt, prob, term, goal, n_out)
        path = [divmod(s, cols) for s in path_states]
        cells = [["." for _ in range(cols)] for _ in range(rows)]
        for s in range(n_states):
            r, c = divmod(s, cols)
            if goal[s]:
                cells[r][c] = "G"
            elif not occupied[s]:
                cells[r][c] = "H" if term[nxt == s].any() else "X"
        for s in starts:
            r, c = divmod(int(s), cols)
            cells[r][c] = "S"
        cells = ["".join(row) for row in cells]
        return cls(
            name=name, next_state=nxt, p_cum=p_cum, n_outcomes=n_out, reward=rew, terminal=term,
            starts=starts, start_cum=start_cum, goal_states=goal, opt=opt,
            success_steps=int(occupied.sum()), cut_steps=step_cut_factor * int(occupied.sum()),
            shape=(rows, cols), has_grid=grid is not None, walls=walls, start=divmod(ref_start, cols),
            goal=path[-1], path=path, action_names=tuple(action_names or (f"a{a}" for a in range(n_actions))),
            cells=cells, stochastic=bool((n_out > 1).any()), q=q,
            layout=layout_of(n_states, grid, cells, ref_start, goal))


def q_values(nxt: np.ndarray, prob: np.ndarray, rew: np.ndarray, term: np.ndarray, gamma: float,
             max_iterations: int = 100_000) -> np.ndarray:
    """Q* by value iteration from V = 0: Q(s, a) = sum_m p (r + gamma V(s') [not terminated]).

    Undiscounted (gamma = 1), a state from which no termination can be reached has no finite value:
    an action that may lead there has Q* -inf, and the state's own row is 0 (no one acts there: a
    maze's walled-in cells). Iterations stop when no V moves by more than VALUE_ITERATION_TOL.
    """
    n_s = nxt.shape[0]
    go_on = ~term
    endless = ~_reaches_termination(nxt, prob, term) if gamma >= 1.0 else np.zeros(n_s, dtype=bool)
    into_endless = (prob > 0) & go_on & endless[nxt]
    into_endless = into_endless.any(axis=2)
    discount = gamma * go_on                   # (S, A, M): gamma where the episode goes on, else 0
    v = np.zeros(n_s)
    q = np.zeros(nxt.shape[:2])
    for _ in range(max_iterations):
        q = (prob * (rew + discount * v[nxt])).sum(axis=2)
        q[into_endless] = -np.inf
        v_new = q.max(axis=1)
        v_new[endless] = 0.0                   # never read: every move into it is -inf above
        if np.max(np.abs(v_new - v)) <= VALUE_ITERATION_TOL:
            break
        v = v_new
    q[endless] = 0.0
    return q


def _reaches_termination(nxt: np.ndarray, prob: np.ndarray, term: np.ndarray) -> np.ndarray:
    """(S,) bool: some sequence of possible outcomes leads from the state to a terminating one
    (a breadth-first search back from the terminating outcomes)."""
    possible = prob > 0
    reach = (possible & term).any(axis=(1, 2))
    src, a, m = np.nonzero(possible & ~term)
    dst = nxt[src, a, m]
    order = np.argsort(dst, kind="stable")
    preds = src[order].tolist()                 # plain lists: the loop below is Python
    bounds = np.searchsorted(dst[order], np.arange(nxt.shape[0] + 1)).tolist()
    seen = reach.tolist()
    queue = deque(np.flatnonzero(reach).tolist())
    while queue:
        s = queue.popleft()
        for p in preds[bounds[s]:bounds[s + 1]]:
            if not seen[p]:
                seen[p] = True
                queue.append(p)
    return np.array(seen, dtype=bool)


def _occupied(starts: np.ndarray, nxt: np.ndarray, term: np.ndarray, n_out: np.ndarray) -> np.ndarray:
    """States where the agent can act: the starts and whatever a non-terminating outcome reaches."""
    seen = np.zeros(nxt.shape[0], bool)
    seen[starts] = True
    queue = deque(int(s) for s in starts)
    while queue:
        s = queue.popleft()
        for a in range(nxt.shape[1]):
            for m in range(n_out[s, a]):
                s2 = int(nxt[s, a, m])
                if not term[s, a, m] and not seen[s2]:
                    seen[s2] = True
                    queue.append(s2)
    return seen


def _greedy_path(start: int, opt: np.ndarray, nxt: np.ndarray, prob: np.ndarray, term: np.ndarray,
                 goal: np.ndarray, n_out: np.ndarray) -> list[int]:
    """Start to goal along the first optimal action and its most likely outcome (at most S moves)."""
    path, s = [start], start
    for _ in range(nxt.shape[0]):
        a = int(np.argmax(opt[s]))
        m = int(np.argmax(prob[s, a, :n_out[s, a]]))
        s2 = int(nxt[s, a, m])
        path.append(s2)
        if term[s, a, m] or s2 == s:
            break
        s = s2
    return path
