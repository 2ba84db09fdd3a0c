"""The benchmark protocol v1: grid geometry, actions, action mask, moves and rewards.

Everything here is plain integer arithmetic so that the gymnasium environment, the batched
evaluator and the exact random-walk reference share one definition of the rules.

Rules (see ``docs/protocol.md``):

* A search area is a ``rows x cols`` grid; row 0 is the top (north); cell ``k = row * cols + col``.
* Actions: ``0 up (row-1)``, ``1 right (col+1)``, ``2 down (row+1)``, ``3 left (col-1)``; no STOP.
* An action that would leave the grid is invalid: the agent stays, the step counts, reward -1.
* Dense reward, evaluated in order after each step: goal reached ``+2``; stayed in place or the new
  cell was visited before (the start counts) ``-1``; squared Euclidean distance to the goal strictly
  decreased ``+1``; otherwise ``-1``. Sparse reward: ``+1`` on reaching the goal, else ``0``.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

from agl_bench.core.errors import ProtocolError

PROTOCOL_VERSION = 1

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
ACTION_NAMES = ("up", "right", "down", "left")
#: (d_row, d_col) per action, in action order.
ACTION_DELTAS = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int64)
N_ACTIONS = 4

MODALITIES = ("aerial", "ground", "text")
RewardKind = Literal["dense", "sparse"]

# Reward values of the dense rule list, in the order they are checked.
REWARD_GOAL = 2.0
REWARD_STAY_OR_REVISIT = -1.0
REWARD_CLOSER = 1.0
REWARD_OTHER = -1.0


def default_distances(rows: int, cols: int | None = None) -> tuple[int, ...]:
    """Distance set of the protocol: 5x5 -> 4..8, 10x10 -> 12..16.

    For other square grids the set is the five largest distances that leave at least a few pairs,
    following the same rule as the two published grids (``max_C - 4 .. max_C``).
    """
    cols = rows if cols is None else cols
    if (rows, cols) == (5, 5):
        return (4, 5, 6, 7, 8)
    if (rows, cols) == (10, 10):
        return (12, 13, 14, 15, 16)
    top = rows + cols - 2
    return tuple(range(max(1, top - 4), top + 1))


@dataclass(frozen=True)
class Grid:
    """A ``rows x cols`` grid of cells with the protocol's moves.

    Args:
        rows: Number of rows (>= 2).
        cols: Number of columns (>= 2).
    """

    rows: int
    cols: int

    def __post_init__(self) -> None:
        for name, value in (("rows", self.rows), ("cols", self.cols)):
            if not isinstance(value, int | np.integer) or value < 2:
                raise ProtocolError(f"grid needs {name} >= 2, got {name}={value!r}")

    @classmethod
    def square(cls, n: int) -> Grid:
        """An ``n x n`` grid."""
        return cls(int(n), int(n))

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def max_distance(self) -> int:
        return self.rows + self.cols - 2

    def label(self) -> str:
        return f"{self.rows}x{self.cols}"

    # -- coordinates ---------------------------------------------------------------------------
    def index(self, row: int, col: int) -> int:
        """Cell index ``row * cols + col``."""
        if not (0 <= row < self.rows and 0 <= col < self.cols):
            raise ProtocolError(
                f"cell (row={row}, col={col}) is outside the {self.label()} grid; "
                f"rows are 0..{self.rows - 1}, cols 0..{self.cols - 1}"
            )
        return row * self.cols + col

    def coords(self, index: int) -> tuple[int, int]:
        """``(row, col)`` of a cell index."""
        if not 0 <= index < self.n_cells:
            raise ProtocolError(f"cell index {index} is outside 0..{self.n_cells - 1}")
        return divmod(int(index), self.cols)

    @staticmethod
    def manhattan(a: tuple[int, int], b: tuple[int, int]) -> int:
        return abs(a[0] - b[0]) + abs(a[1] - b[1])

    # -- moves -----------------------------------------------------------------------------------
    @cached_property
    def _tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per cell and action: the mask, the cell moved to and whether the move was valid, all
        computed once from :func:`action_masks` / :func:`apply_actions` (one definition)."""
        cells = np.array([(r, c) for r in range(self.rows) for c in range(self.cols)])
        masks = action_masks(self, cells).reshape(self.rows, self.cols, N_ACTIONS)
        moved = np.zeros((self.rows, self.cols, N_ACTIONS, 2), dtype=np.int64)
        valid = np.zeros((self.rows, self.cols, N_ACTIONS), dtype=bool)
        for a in range(N_ACTIONS):
            new, ok = apply_actions(self, cells, np.full(len(cells), a))
            moved[:, :, a] = new.reshape(self.rows, self.cols, 2)
            valid[:, :, a] = ok.reshape(self.rows, self.cols)
        return masks, moved, valid

    def action_mask(self, row: int, col: int) -> np.ndarray:
        """Valid actions at ``(row, col)`` as a bool array of length 4 (action order)."""
        return self._tables[0][row, col].copy()

    def move(self, row: int, col: int, action: int) -> tuple[int, int, bool]:
        """Apply ``action``; returns ``(new_row, new_col, valid)``. Invalid moves stay put."""
        if not 0 <= int(action) < N_ACTIONS:
            raise ProtocolError(f"action must be 0..3 (up, right, down, left), got action={action}")
        if not (0 <= row < self.rows and 0 <= col < self.cols):
            raise ProtocolError(f"cell (row={row}, col={col}) is outside the {self.label()} grid")
        _, moved, valid = self._tables
        a = int(action)
        return int(moved[row, col, a, 0]), int(moved[row, col, a, 1]), bool(valid[row, col, a])

    # -- pairs -------------------------------------------------------------------------------------
    def check_distance(self, distance: int) -> None:
        """Raise :class:`ProtocolError` when no ordered pair of this grid has ``distance``."""
        if not 1 <= int(distance) <= self.max_distance:
            raise ProtocolError(
                f"distance C={distance} is impossible on a {self.label()} grid: Manhattan "
                f"distances between two different cells are 1..{self.max_distance}"
            )

    @cached_property
    def _pairs_by_distance(self) -> dict[int, np.ndarray]:
        cells = list(itertools.product(range(self.rows), range(self.cols)))
        by_distance: dict[int, list[tuple[int, int, int, int]]] = {}
        for s, g in itertools.product(cells, cells):
            d = self.manhattan(s, g)
            if d > 0:
                by_distance.setdefault(d, []).append((s[0], s[1], g[0], g[1]))
        return {d: np.array(v, dtype=np.int64) for d, v in sorted(by_distance.items())}

    def pairs_at(self, distance: int) -> np.ndarray:
        """All ordered pairs at exactly ``distance``, as ``(n, 4)`` rows of
        ``(start_row, start_col, goal_row, goal_col)`` in row-major order of start then goal."""
        self.check_distance(distance)
        return self._pairs_by_distance[int(distance)]

    def distances(self) -> tuple[int, ...]:
        """Every distance that exists on the grid (1 .. rows + cols - 2)."""
        return tuple(self._pairs_by_distance)


def action_masks(grid: Grid, positions: np.ndarray) -> np.ndarray:
    """``(n, 4)`` valid actions (up, right, down, left) at ``(n, 2)`` positions.

    The one definition of the action mask: the env, the evaluator, the training worlds and the
    references all call it.
    """
    pos = np.asarray(positions).reshape(-1, 2)
    r, c = pos[:, 0], pos[:, 1]
    return np.stack([r > 0, c < grid.cols - 1, r < grid.rows - 1, c > 0], axis=1)


def apply_actions(
    grid: Grid, positions: np.ndarray, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised moves: ``(new_positions, valid)`` for ``(n, 2)`` positions and ``(n,)``
    actions in 0..3; an invalid action leaves the agent where it is."""
    pos = np.asarray(positions, dtype=np.int64).reshape(-1, 2)
    moved = pos + ACTION_DELTAS[np.asarray(actions, dtype=np.int64)]
    valid = (
        (moved[:, 0] >= 0)
        & (moved[:, 0] < grid.rows)
        & (moved[:, 1] >= 0)
        & (moved[:, 1] < grid.cols)
    )
    return np.where(valid[:, None], moved, pos), valid


def dense_rewards(
    reached: np.ndarray,
    moved: np.ndarray,
    revisit: np.ndarray,
    old_sq_dist: np.ndarray,
    new_sq_dist: np.ndarray,
) -> np.ndarray:
    """The dense reward of many steps at once (float32), the rules in the protocol's order."""
    return np.where(
        reached,
        REWARD_GOAL,
        np.where(
            ~np.asarray(moved) | revisit,
            REWARD_STAY_OR_REVISIT,
            np.where(new_sq_dist < old_sq_dist, REWARD_CLOSER, REWARD_OTHER),
        ),
    ).astype(np.float32)


def sparse_rewards(reached: np.ndarray) -> np.ndarray:
    """The sparse reward of many steps at once (float32)."""
    return np.where(reached, 1.0, 0.0).astype(np.float32)


def squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise squared Euclidean distance between ``(n, 2)`` cells."""
    d = np.asarray(a, dtype=np.int64) - np.asarray(b, dtype=np.int64)
    return (d * d).sum(axis=1)


@dataclass(frozen=True)
class Transition:
    """What one step did to ``n`` episodes: the result of :func:`step_batch`.

    Attributes:
        positions: ``(n, 2)`` cells after the step (unchanged where the episode was not live);
            the caller's array, updated in place.
        valid: ``(n,)`` the action was valid (an invalid one leaves the agent in place).
        steps: ``(n,)`` steps taken so far, this one included where the episode was live (the
            caller's array, updated in place).
        terminated: ``(n,)`` a live episode reached its goal with this step.
        truncated: ``(n,)`` a live episode did not reach its goal and has used its step limit.
        revisit: ``(n,)`` the new cell had been visited before (None without ``visited``).
        reward: ``(n,)`` float32 reward of the step (None unless asked for).
    """

    positions: np.ndarray
    valid: np.ndarray
    steps: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    revisit: np.ndarray | None = None
    reward: np.ndarray | None = None

    @property
    def done(self) -> np.ndarray:
        """``(n,)`` the episode ended with this step (terminated or truncated)."""
        return self.terminated | self.truncated


def step_batch(
    grid: Grid,
    positions: np.ndarray,
    goals: np.ndarray,
    actions: np.ndarray,
    steps: np.ndarray,
    limit: int | np.ndarray,
    *,
    live: np.ndarray | None = None,
    visited: np.ndarray | None = None,
    reward: RewardKind | None = None,
) -> Transition:
    """The protocol's one step transition, for ``n`` episodes at once.

    The gymnasium environment (``n = 1``), the batched evaluator and the training worlds all
    step through here: the move (:func:`apply_actions`), the step count, termination (the new
    cell is the goal), truncation (not the goal, and ``steps`` has reached ``limit``), the
    revisit test and the reward.

    ``positions`` and ``steps`` are updated in place (the evaluator's view and the training
    worlds hold these very arrays); the returned :class:`Transition` refers to them.

    Args:
        grid: The grid.
        positions: ``(n, 2)`` int64 cells before the step; the cells after it on return.
        goals: ``(n, 2)`` goal cells.
        actions: ``(n,)`` actions in 0..3.
        steps: ``(n,)`` int64 steps taken before this one; including it on return.
        limit: The step limit B (or ``(n,)`` limits, as the training worlds draw them).
        live: ``(n,)`` episodes still running (default: all); the others do not move, count no
            step and neither terminate nor truncate again.
        visited: ``(n, rows * cols)`` cells visited so far (the start counts); updated in place
            with the new cells. Needed for the revisit test and so for the dense reward.
        reward: ``"dense"`` or ``"sparse"`` to compute the step's reward (None: not computed).
    """
    pos = positions
    if not (isinstance(pos, np.ndarray) and pos.dtype == np.int64 and pos.ndim == 2):
        raise ProtocolError("step_batch updates positions in place: pass an (n, 2) int64 array")
    if not (isinstance(steps, np.ndarray) and steps.dtype == np.int64):
        raise ProtocolError("step_batch updates steps in place: pass an (n,) int64 array")
    goal = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    old_sq = squared_distances(pos, goal) if reward == "dense" else None
    moved, valid = apply_actions(grid, pos, actions)
    if live is None:
        pos[:] = moved
        steps += 1
        reached = (pos[:, 0] == goal[:, 0]) & (pos[:, 1] == goal[:, 1])
        truncated = ~reached & (steps >= limit)
    else:
        live = np.asarray(live, dtype=bool)
        np.copyto(pos, moved, where=live[:, None])
        steps += live
        reached = live & (pos[:, 0] == goal[:, 0]) & (pos[:, 1] == goal[:, 1])
        truncated = live & ~reached & (steps >= limit)
    revisit = None
    if visited is not None:
        rows = np.arange(len(pos))
        flat = pos[:, 0] * grid.cols + pos[:, 1]
        revisit = visited[rows, flat]
        visited[rows, flat] = True  # a row that did not move stays on a visited cell
    rewards = None
    if reward == "dense":
        if revisit is None or old_sq is None:
            raise ProtocolError("the dense reward needs the visited cells (visited=...)")
        rewards = dense_rewards(reached, valid, revisit, old_sq, squared_distances(pos, goal))
    elif reward == "sparse":
        rewards = sparse_rewards(reached)
    elif reward is not None:
        raise ProtocolError(f"reward must be 'dense', 'sparse' or None, got reward={reward!r}")
    return Transition(pos, valid, steps, reached, truncated, revisit, rewards)


def step_one(
    grid: Grid,
    position: tuple[int, int],
    goal: tuple[int, int],
    action: int,
    steps: int,
    limit: int,
    visited: set[tuple[int, int]],
    reward: RewardKind | None = None,
) -> tuple[tuple[int, int], bool, int, bool, bool, float]:
    """:func:`step_batch` for one episode, as plain Python values (the environment's step).

    Returns ``(new_position, valid, steps, terminated, truncated, reward)`` and adds the new cell
    to ``visited``. Each distinct case (cell, action, goal, last step or not, new cell seen or
    not, reward kind) is computed once by :func:`step_batch` and remembered, so the one
    definition of the transition holds for the scalar form too at a dictionary look-up's cost.
    """
    row, col, _ = grid.move(position[0], position[1], action)
    last = steps + 1 >= limit
    case = _one_case(
        grid, tuple(position), tuple(goal), int(action), last, (row, col) in visited, reward
    )
    visited.add((row, col))
    return (row, col), case[0], steps + 1, case[1], case[2], case[3]


@functools.lru_cache(maxsize=1 << 16)
def _one_case(
    grid: Grid,
    position: tuple[int, int],
    goal: tuple[int, int],
    action: int,
    last: bool,
    seen: bool,
    reward: RewardKind | None,
) -> tuple[bool, bool, bool, float]:
    """``(valid, terminated, truncated, reward)`` of one case, computed by :func:`step_batch`."""
    step = step_batch(
        grid,
        np.array([position], dtype=np.int64),
        np.array([goal], dtype=np.int64),
        np.array([action], dtype=np.int64),
        np.zeros(1, dtype=np.int64),
        1 if last else 2,
        visited=np.full((1, grid.n_cells), seen),
        reward=reward,
    )
    value = 0.0 if step.reward is None else float(step.reward[0])
    return bool(step.valid[0]), bool(step.terminated[0]), bool(step.truncated[0]), value


def path_problem(
    grid: Grid, path: Sequence[int], start: tuple[int, int], goal: tuple[int, int], budget: int
) -> str | None:
    """Why ``path`` (visited cell indices, start first) is not a legal episode, or None.

    Legal: it starts at the start, every step moves to a neighbouring cell or stays put at the
    border (an invalid action: only a border cell has one), it has at most ``budget`` steps, and it
    stops as soon as it reaches the goal.
    """
    if not path:
        return "the path is empty"
    if any(not isinstance(k, int | np.integer) or not 0 <= int(k) < grid.n_cells for k in path):
        return f"the path holds a cell outside 0..{grid.n_cells - 1}"
    if len(path) - 1 > budget:
        return f"the path has {len(path) - 1} steps, more than the budget B={budget}"
    cells = [grid.coords(int(k)) for k in path]
    if cells[0] != tuple(start):
        return f"the path starts at {cells[0]}, not at the episode's start {tuple(start)}"
    for i in range(1, len(cells)):
        moved = Grid.manhattan(cells[i - 1], cells[i])
        if moved > 1 or (moved == 0 and action_masks(grid, np.array([cells[i]]))[0].all()):
            return (
                f"step {i} goes from {cells[i - 1]} to {cells[i]}; a step moves to a neighbouring "
                f"cell, or stays at the border (an invalid action)"
            )
        if cells[i - 1] == tuple(goal):
            return f"the path goes on after reaching the goal at step {i - 1}"
    return None


def default_budget(grid: Grid) -> int:
    """The protocol's budget: B = 10 on 5 x 5, 20 on 10 x 10; in general ``2 * max(rows, cols)``."""
    return 2 * max(grid.rows, grid.cols)


def dense_reward(
    reached_goal: bool,
    moved: bool,
    revisit: bool,
    old_sq_dist: int,
    new_sq_dist: int,
) -> float:
    """The dense reward of one step, rules checked in the protocol's order.

    Args:
        reached_goal: The new cell is the goal.
        moved: The action was valid (False means the agent stayed in place).
        revisit: The new cell was visited before in this episode (the start counts).
        old_sq_dist: Squared Euclidean distance (in cells) to the goal before the step.
        new_sq_dist: Squared Euclidean distance after the step.
    """
    return _DENSE_TABLE()[bool(reached_goal), bool(moved), bool(revisit), new_sq_dist < old_sq_dist]


@functools.cache
def _DENSE_TABLE() -> dict[tuple[bool, ...], float]:
    """:func:`dense_rewards` on every combination of its four conditions (scalar fast path)."""
    out = {}
    for combo in itertools.product([False, True], repeat=4):
        reached, moved, revisit, closer = combo
        old, new = (1, 0) if closer else (0, 1)
        args = (np.array([reached]), np.array([moved]), np.array([revisit]))
        out[combo] = float(dense_rewards(*args, np.array([old]), np.array([new]))[0])
    return out


def sparse_reward(reached_goal: bool) -> float:
    """The sparse reward: +1 on reaching the goal, else 0."""
    return float(sparse_rewards(np.array([reached_goal]))[0])


def squared_distance(a: tuple[int, int], b: tuple[int, int]) -> int:
    """Squared Euclidean distance between two cells, in cells."""
    return (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2


def parse_distances(text: str) -> tuple[int, ...]:
    """Parse ``"4-8"``, ``"4,6,8"`` or ``"5"`` into a sorted tuple of distances."""
    values: set[int] = set()
    try:
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                values.update(range(lo, hi + 1))
            else:
                values.add(int(part))
    except ValueError:
        raise ProtocolError(
            f"cannot read distances={text!r}; write a range like 4-8 or a list like 4,6,8"
        ) from None
    if not values:
        raise ProtocolError(f"distances={text!r} names no distance; write e.g. 4-8")
    return tuple(sorted(values))


def check_budget(budget: int) -> None:
    """Raise :class:`ProtocolError` for a budget no episode can have."""
    if not isinstance(budget, int | np.integer) or budget < 1:
        raise ProtocolError(f"budget B must be a whole number of steps >= 1, got budget={budget!r}")


def check_modality(modality: str) -> None:
    """Raise :class:`ProtocolError` for a modality outside ``aerial``, ``ground``, ``text``."""
    if modality not in MODALITIES:
        from agl_bench.core.errors import closest

        raise ProtocolError(
            f"unknown goal modality={modality!r}.{closest(modality, MODALITIES)} "
            f"Choose one of: {', '.join(MODALITIES)}"
        )
