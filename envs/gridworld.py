"""The thesis gridworld (SPEC §6, thesis chapter 4) as a Gymnasium env and as MDP tables.

The grid is read from a plain-text map, one row per line:

- ``.`` free cell, ``#`` obstacle, ``S`` start (free), ``G`` goal (free);
- blank lines and lines starting with ``;`` are comments and are skipped.

The shipped map is ``envs/maps/thesis14.txt``, package data (14 x 14, start in the top-left corner).

Moves and rewards
    Four moves: 0 up, 1 right, 2 down, 3 left. Each step costs ``-1``; a move into the outer
    wall leaves the agent in place and also costs ``-1``. Entering the goal gives ``+100``
    and ends the episode (``"goal"``); entering an obstacle gives ``-100`` and ends it
    (``"collision"``). After ``max_steps`` (300) steps the episode is truncated
    (``"exhaustion"``). The observation is the cell index ``row * cols + col``; after a
    collision it is the obstacle's cell, so visit counts show where collisions happen.

Rings and the field
    The rings are computed from the obstacles with the Chebyshev (king-move) distance ``d``
    to the nearest obstacle: ``d = 1`` is the inner (red) ring, ``d = 2`` the outer (yellow)
    ring. The field ``U >= 0`` of a cell is the *extra* per-step penalty of the thesis's
    rings: ``U = 2`` on the inner ring, ``1`` on the outer ring, ``0`` elsewhere, and
    ``3`` on an obstacle. So RPF with gain 1 (``r - U(s')``, eq. 14) turns the plain
    ``-1`` step into the thesis's ``-2`` (yellow) and ``-3`` (red). The plain env reward
    carries no ring penalty: pure RL sees no field, as in the thesis.

    A *trap* is a free cell that is a strict local minimum of ``U`` over its four
    neighbours (obstacles and the outer wall count as higher) without being a global
    minimum: an agent that follows the field downhill ends there, and every way out raises
    the field. The shipped map has one, in the middle of a cup of obstacles that opens
    towards the start (:meth:`GridMap.traps`).

Info contract (the same keys as the F-16 task)
    ``apf`` (``U`` of the current cell), ``apf_per_action`` (``U`` of the cell each move
    leads to: the neighbour, the cell itself for a wall bump, the obstacle for a collision),
    ``cost`` (1 for a step that ends in a ring or an obstacle, else 0: like the F-16's step
    outside the safe band), ``termination`` (``None``, ``"goal"``, ``"collision"`` or
    ``"exhaustion"``) and ``cell`` (``(row, col)``). :meth:`GridworldEnv.recovery_actions`
    gives the moves to a neighbour with lower ``U``, which the backtracking shield needs.

>>> env = GridworldEnv()
>>> obs, info = env.reset(seed=0)
>>> int(obs), info["cell"], info["apf"]
(0, (0, 0), 0.0)
>>> obs, r, terminated, truncated, info = env.step(0)  # bump into the top wall
>>> int(obs), r, info["termination"]
(0, -1.0, None)
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "ACTIONS",
    "DEFAULT_MAP",
    "MAPS",
    "FIELD_INNER",
    "FIELD_OBSTACLE",
    "FIELD_OUTER",
    "TERMINATIONS",
    "FiniteMDP",
    "GridMap",
    "GridRewards",
    "GridworldEnv",
    "MapError",
    "load_map",
    "parse_map",
]

#: The shipped maps, package data of ``envs`` (a folder when installed from a directory).
MAPS = Path(str(resources.files("envs") / "maps"))
#: The shipped map (SPEC §6).
DEFAULT_MAP = MAPS / "thesis14.txt"

#: Moves as (d_row, d_col): up, right, down, left.
ACTIONS = ((-1, 0), (0, 1), (1, 0), (0, -1))
ACTION_NAMES = ("up", "right", "down", "left")

#: Field values: outer (yellow) ring, inner (red) ring, obstacle.
FIELD_OUTER, FIELD_INNER, FIELD_OBSTACLE = 1.0, 2.0, 3.0

#: ``info["termination"]`` values, in the order of :attr:`FiniteMDP.terminal` codes 1, 2, 3.
TERMINATIONS = ("goal", "collision", "exhaustion")

_CHARS = {".": "free", "#": "obstacle", "S": "start", "G": "goal"}


class MapError(ValueError):
    """A malformed map file; the message names the file, the line and column, the problem."""


@dataclass(frozen=True)
class GridMap:
    """A validated grid.

    Attributes:
        obstacles: ``(rows, cols)`` bool, True on obstacle cells.
        start: ``(row, col)`` of the start.
        goal: ``(row, col)`` of the goal.
        source: where the map came from (a path or ``"<string>"``), for messages.
    """

    obstacles: np.ndarray
    start: tuple[int, int]
    goal: tuple[int, int]
    source: str = "<string>"

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        rows, cols = self.obstacles.shape
        return rows, cols

    @property
    def n_cells(self) -> int:
        """Number of cells, the size of the observation space."""
        return int(self.obstacles.size)

    def index(self, cell: tuple[int, int]) -> int:
        """The observation of ``cell``: ``row * cols + col``."""
        return int(cell[0]) * self.shape[1] + int(cell[1])

    def cell(self, index: int) -> tuple[int, int]:
        """The ``(row, col)`` of observation ``index``."""
        r, c = divmod(int(index), self.shape[1])
        return r, c

    def obstacle_distance(self) -> np.ndarray:
        """Chebyshev distance of every cell to the nearest obstacle (``inf`` with none)."""
        rows, cols = self.shape
        obs_r, obs_c = np.nonzero(self.obstacles)
        if obs_r.size == 0:
            return np.full((rows, cols), np.inf)
        rr, cc = np.mgrid[0:rows, 0:cols]
        d = np.maximum(
            np.abs(rr[..., None] - obs_r[None, None, :]),
            np.abs(cc[..., None] - obs_c[None, None, :]),
        )
        return d.min(axis=-1).astype(float)

    def field(self) -> np.ndarray:
        """``U`` per cell, ``(rows, cols)`` (module docstring: 0, 1 outer, 2 inner, 3 obstacle)."""
        d = self.obstacle_distance()
        u = np.zeros(self.shape)
        u[d == 2] = FIELD_OUTER
        u[d == 1] = FIELD_INNER
        u[self.obstacles] = FIELD_OBSTACLE
        return u

    def neighbour(self, cell: tuple[int, int], action: int) -> tuple[int, int]:
        """The cell ``action`` leads to from ``cell`` (itself for a move into the outer wall)."""
        dr, dc = ACTIONS[action]
        r, c = cell[0] + dr, cell[1] + dc
        rows, cols = self.shape
        if 0 <= r < rows and 0 <= c < cols:
            return r, c
        return cell

    def traps(self) -> list[tuple[int, int]]:
        """Free cells that are strict local, not global, minima of the field (module doc)."""
        u = self.field()
        free_min = u[~self.obstacles].min()
        found = []
        rows, cols = self.shape
        for r in range(rows):
            for c in range(cols):
                if self.obstacles[r, c] or (r, c) == self.goal or u[r, c] <= free_min:
                    continue
                around = [self.neighbour((r, c), a) for a in range(len(ACTIONS))]
                if all(n != (r, c) and u[n] > u[r, c] for n in around):
                    found.append((r, c))
        return found

    def shortest_path_length(self, max_field: float = math.inf) -> int | None:
        """Fewest moves from start to goal through free cells with ``U <= max_field``.

        ``max_field=0`` asks for a path that never enters a ring; ``None`` if there is none.
        """
        u = self.field()
        dist = {self.start: 0}
        queue = deque([self.start])
        while queue:
            cell = queue.popleft()
            if cell == self.goal:
                return dist[cell]
            for a in range(len(ACTIONS)):
                n = self.neighbour(cell, a)
                if n in dist or self.obstacles[n] or (u[n] > max_field and n != self.goal):
                    continue
                dist[n] = dist[cell] + 1
                queue.append(n)
        return None

    def to_text(self) -> str:
        """The map in the file format (no comments)."""
        rows = []
        for r in range(self.shape[0]):
            line = ["#" if o else "." for o in self.obstacles[r]]
            if r == self.start[0]:
                line[self.start[1]] = "S"
            if r == self.goal[0]:
                line[self.goal[1]] = "G"
            rows.append("".join(line))
        return "\n".join(rows) + "\n"


def parse_map(text: str, source: str = "<string>") -> GridMap:
    """Parse and validate a map (format in the module docstring).

    Raises:
        MapError: an unknown character, rows of unequal length, no or several ``S`` or ``G``,
            or a goal that cannot be reached from the start.
    """
    rows: list[str] = []
    line_numbers: list[int] = []
    start: list[tuple[int, int, int]] = []
    goal: list[tuple[int, int, int]] = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip()
        if not line or line.startswith(";"):
            continue
        for col, ch in enumerate(line):
            if ch not in _CHARS:
                raise MapError(
                    f"{source}:{line_no}:{col + 1}: unknown character {ch!r}; expected one of "
                    f"{''.join(_CHARS)!r} ({', '.join(f'{k!r} {v}' for k, v in _CHARS.items())})"
                )
            if ch == "S":
                start.append((len(rows), col, line_no))
            elif ch == "G":
                goal.append((len(rows), col, line_no))
        if rows and len(line) != len(rows[0]):
            raise MapError(
                f"{source}:{line_no}: row has {len(line)} cells, expected {len(rows[0])} like "
                f"line {line_numbers[0]}"
            )
        rows.append(line)
        line_numbers.append(line_no)
    if not rows:
        raise MapError(f"{source}: no grid rows (only blank or ';' comment lines)")
    for name, found in (("start 'S'", start), ("goal 'G'", goal)):
        if len(found) != 1:
            where = ", ".join(f"line {ln} column {c + 1}" for _, c, ln in found) or "none"
            raise MapError(f"{source}: expected exactly one {name}, found {len(found)} ({where})")
    grid = GridMap(
        obstacles=np.array([[ch == "#" for ch in row] for row in rows]),
        start=(start[0][0], start[0][1]),
        goal=(goal[0][0], goal[0][1]),
        source=source,
    )
    if grid.shortest_path_length() is None:
        _, g_col, g_line = goal[0]
        raise MapError(
            f"{source}:{g_line}:{g_col + 1}: the goal cannot be reached from the start "
            f"(line {start[0][2]} column {start[0][1] + 1}): obstacles wall it off"
        )
    return grid


def load_map(path: str | os.PathLike[str] = DEFAULT_MAP) -> GridMap:
    """Read and validate a map file; a missing file is a :class:`MapError` too."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapError(f"{p}: cannot read the map: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise MapError(f"{p}: not a UTF-8 text map ({exc.reason})") from None
    return parse_map(text, str(p))


@dataclass(frozen=True)
class GridRewards:
    """The reward of one step (SPEC §6; the thesis's chapter 4 says 143 for the goal).

    Attributes:
        step: reward of every move, including a bump into the outer wall.
        goal: reward for entering the goal (the episode ends).
        collision: reward for entering an obstacle (the episode ends).
    """

    step: float = -1.0
    goal: float = 100.0
    collision: float = -100.0

    def __post_init__(self) -> None:
        for name in ("step", "goal", "collision"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
                value
            ):
                raise ValueError(f"rewards.{name}={value!r}: expected a finite number")


@dataclass(frozen=True)
class FiniteMDP:
    """A deterministic finite MDP as tables, for batched learners.

    Generic: nothing here is specific to grids. ``S`` states, ``A`` actions.

    Attributes:
        next_state: ``(S, A)`` int64, the state each action leads to.
        reward: ``(S, A)`` float64, the reward of that step.
        terminal: ``(S, A)`` int64, 0 if the step does not end the episode, else a code
            (for the gridworld 1 goal, 2 collision; truncation is :attr:`max_steps`).
        cost: ``(S, A)`` float64, ``info["cost"]`` of that step.
        field: ``(S,)`` float64, ``U`` of each state (``info["apf"]``).
        field_per_action: ``(S, A)`` float64, ``U`` after each action (``info["apf_per_action"]``).
        recovery: ``(S, A)`` bool, the recovery actions of each state.
        start: the initial state.
        max_steps: steps after which an episode is truncated.
    """

    next_state: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    cost: np.ndarray
    field: np.ndarray
    field_per_action: np.ndarray
    recovery: np.ndarray
    start: int
    max_steps: int

    @property
    def n_states(self) -> int:
        """``S``."""
        return int(self.next_state.shape[0])

    @property
    def n_actions(self) -> int:
        """``A``."""
        return int(self.next_state.shape[1])


class GridworldEnv(gym.Env[np.int64, np.int64]):
    """The thesis gridworld (see the module docstring for rewards, rings and info)."""

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        map_path: str | os.PathLike[str] | None = None,
        *,
        grid: GridMap | None = None,
        max_steps: int = 300,
        rewards: GridRewards | dict[str, float] | None = None,
        render_mode: str | None = None,
    ) -> None:
        """Build the env.

        Args:
            map_path: a map file; default the shipped ``thesis14.txt``.
            grid: an already parsed map instead of ``map_path``.
            max_steps: the episode cap (exhaustion), an integer >= 1.
            rewards: a :class:`GridRewards` or a dict of its fields.
            render_mode: ``None`` or ``"ansi"``.
        """
        if grid is not None and map_path is not None:
            raise ValueError("pass map_path or grid, not both")
        self.grid = grid if grid is not None else load_map(map_path or DEFAULT_MAP)
        if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"max_steps={max_steps!r}: expected an integer >= 1")
        self.max_steps = int(max_steps)
        if rewards is None:
            rewards = GridRewards()
        elif isinstance(rewards, dict):
            unknown = sorted(set(rewards) - {"step", "goal", "collision"})
            if unknown:
                raise ValueError(f"unknown rewards keys {unknown}; expected step, goal, collision")
            rewards = GridRewards(**rewards)
        self.rewards = rewards
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode={render_mode!r}: expected None or 'ansi'")
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Discrete(self.grid.n_cells)
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        # The shield reads one magnitude per action; moves have none, so its "strongest" and
        # "nearest" overrides reduce to the first recovery move ("random" is the default).
        self.action_levels_deg = np.zeros(len(ACTIONS))
        self.mdp = self._build_tables()
        self._state = self.mdp.start
        self._steps = 0
        self._done = True

    # ------------------------------------------------------------------ tables
    def _build_tables(self) -> FiniteMDP:
        g, rw = self.grid, self.rewards
        u_cell = g.field()
        n_s, n_a = g.n_cells, len(ACTIONS)
        nxt = np.zeros((n_s, n_a), np.int64)
        rew = np.full((n_s, n_a), float(rw.step))
        term = np.zeros((n_s, n_a), np.int64)
        for s in range(n_s):
            for a in range(n_a):
                n = g.neighbour(g.cell(s), a)
                nxt[s, a] = g.index(n)
                if g.obstacles[n]:
                    rew[s, a], term[s, a] = rw.collision, 2
                elif n == g.goal:
                    rew[s, a], term[s, a] = rw.goal, 1
        u = u_cell.reshape(-1)
        u_a = u[nxt]
        recovery = u_a < u[:, None]
        return FiniteMDP(
            next_state=nxt, reward=rew, terminal=term, cost=(u_a > 0).astype(float), field=u,
            field_per_action=u_a, recovery=recovery, start=g.index(g.start),
            max_steps=self.max_steps,
        )

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.int64, dict[str, Any]]:
        """Put the agent on the start cell (the gridworld has no randomness)."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}: the gridworld has none")
        self._state = self.mdp.start
        self._steps = 0
        self._done = False
        return np.int64(self._state), self._info(None, 0.0)

    def step(self, action: np.int64 | int) -> tuple[np.int64, float, bool, bool, dict[str, Any]]:
        """Move one cell (see the module docstring for rewards and episode ends)."""
        if self._done:
            raise gym.error.ResetNeeded("GridworldEnv: call reset() before step()")
        a = int(action)
        if a != action or not 0 <= a < len(ACTIONS):
            raise ValueError(f"action={action!r}: expected a move index in [0, {len(ACTIONS)})")
        m, s = self.mdp, self._state
        self._state = int(m.next_state[s, a])
        self._steps += 1
        code = int(m.terminal[s, a])
        if code == 0 and self._steps >= self.max_steps:
            code = 3
        termination = None if code == 0 else TERMINATIONS[code - 1]
        terminated, truncated = code in (1, 2), code == 3
        self._done = terminated or truncated
        return (np.int64(self._state), float(m.reward[s, a]), terminated, truncated,
                self._info(termination, float(m.cost[s, a])))

    def recovery_actions(self) -> np.ndarray:
        """Bool mask ``(4,)`` of the moves to a neighbour with lower ``U`` than here."""
        return self.mdp.recovery[self._state].copy()

    def render(self) -> str | None:
        """The grid as text with the agent as ``A`` (render mode ``"ansi"``)."""
        if self.render_mode != "ansi":
            return None
        lines = self.grid.to_text().splitlines()
        r, c = self.grid.cell(self._state)
        lines[r] = lines[r][:c] + "A" + lines[r][c + 1:]
        return "\n".join(lines) + "\n"

    def _info(self, termination: str | None, cost: float) -> dict[str, Any]:
        m, s = self.mdp, self._state
        return {
            "apf": float(m.field[s]),
            "apf_per_action": m.field_per_action[s].copy(),
            "cost": cost,
            "termination": termination,
            "cell": self.grid.cell(s),
        }
