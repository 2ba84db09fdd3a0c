"""The belief agents' planner: the path that collects the most posterior mass within the steps left.

Under a posterior ``m`` over the goal's cell (visited cells hold no mass), a path of ``r`` moves
from the agent's cell reaches the goal with probability ``sum of m over the cells it stands on``
(each cell counted once): the probability of success within the remaining budget if nothing new
were learned on the way. :class:`PathPlanner` maximises it over paths of the remaining length and
returns each episode's first move; the agent re-plans after every step with the updated posterior
(receding horizon). When observations carry no information beyond "not here" (the prior-only
ablation), re-planning an optimal path each step is itself optimal (the tail of an optimal path is
optimal for the rest), so an exact planner reproduces the blind optimum.

The search runs over ``(cell, covered set)`` states level by level, for every episode of a batch at
once (numpy, row-wise: an episode's plan never depends on the others in its batch):

* ``beam=0``: every distinct state is kept (states with the same cell and covered set have the same
  future and are merged): exact, and exponential in the horizon, for small grids and tests;
* ``beam=W``: the ``W`` states of highest optimistic value are kept at each level: the mass
  collected so far plus an estimate of what the steps left can add, the dynamic programme over
  (cell, entering move) ``V_k(x, a) = max_b m(x_b) + V_{k-1}(x_b, b)`` over moves ``b`` that do
  not step straight back (every cell of a grid has two neighbours, so one always exists). It
  counts a cell each time it is stood on, so it is optimistic, but it is not a proven bound: a
  beam search is not guaranteed optimal.
  ``docs/belief.md`` gives the measured gap to the exact search and to the blind optimum.

Covered sets are bit masks (``uint64`` words, one bit per cell), so any grid works.
"""

from __future__ import annotations

import numpy as np

from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid
from agl_bench.score.reference import neighbours

_PRIME = np.uint64(0x100000001B3)
_INVALID = np.uint64(2**64 - 1)
#: Most states (over all episodes of a call) the exact search (``beam=0``) may hold at a level.
MAX_EXACT_STATES = 4_000_000


class PathPlanner:
    """Batched best-path search over a grid (see the module docstring).

    Args:
        grid: The grid.
        beam: States kept per episode and level (0: all distinct states, exact).
    """

    def __init__(self, grid: Grid, beam: int = 32) -> None:
        if beam < 0:
            raise ValueError(f"beam must be >= 0, got {beam}")
        self.grid, self.beam = grid, int(beam)
        n = grid.n_cells
        self.nbr = neighbours(grid)  # (cells, 4), -1 where the move leaves the grid
        self.words = -(-n // 64)
        cells = np.arange(n)
        self.word = (cells // 64).astype(np.int64)
        self.flag = np.left_shift(np.uint64(1), (cells % 64).astype(np.uint64))
        safe = np.where(self.nbr >= 0, self.nbr, 0)
        #: ``(x, b)`` -> the flat index of ``(x_b, b)`` in a ``(cells * 4)`` row.
        self._entered = (safe * 4 + np.arange(4)).ravel()

    def bound(self, mass: np.ndarray, horizon: int) -> np.ndarray:
        """``(horizon + 1, n, cells, 4)``: ``V_k(x, a)``, the most mass ``k`` more moves from
        ``x`` collect when ``x`` was entered by move ``a`` and the walk does not step straight
        back, counting a cell each time it is stood on (float32: it only orders the beam)."""
        n, cells = mass.shape
        out = np.zeros((horizon + 1, n, cells, 4), dtype=np.float32)
        safe = np.where(self.nbr >= 0, self.nbr, 0)
        step = np.where(self.nbr[None] < 0, -np.inf, mass[:, safe]).astype(np.float32)
        for k in range(1, horizon + 1):
            # gain[n, x, b]: step to x_b (entering it by b), then k - 1 more moves
            prev = np.take(out[k - 1].reshape(n, cells * 4), self._entered, axis=1)
            gain = step + prev.reshape(n, cells, 4)
            # the best move other than straight back (moves 0 up, 1 right, 2 down, 3 left: the
            # way back from a cell entered by a is (a + 2) % 4). Every cell of a grid of at
            # least 2 x 2 has two neighbours, so there is always one.
            up, right, down, left = (gain[:, :, b] for b in range(4))
            vertical, horizontal = np.maximum(up, down), np.maximum(right, left)
            np.maximum(horizontal, up, out=out[k, :, :, 0])  # entered moving up: not down
            np.maximum(vertical, right, out=out[k, :, :, 1])  # entered moving right: not left
            np.maximum(horizontal, down, out=out[k, :, :, 2])
            np.maximum(vertical, left, out=out[k, :, :, 3])
        return out

    def plan(
        self, mass: np.ndarray, positions: np.ndarray, horizon: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The first move of each episode's best path and the path's collected mass.

        Args:
            mass: ``(n, cells)`` non-negative posterior masses (visited cells 0).
            positions: ``(n,)`` current cell indices.
            horizon: Moves left (>= 1).

        Returns:
            ``(actions, values)``: ``(n,)`` int64 first moves (valid ones) and ``(n,)`` float64
            masses the chosen paths collect. Ties go to the first path in action order
            (0 up < 1 right < 2 down < 3 left) among those the search keeps.
        """
        mass = np.asarray(mass, dtype=np.float64)
        n = len(mass)
        pos = np.asarray(positions, dtype=np.int64).reshape(n, 1)
        if n == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        horizon = max(1, int(horizon))
        rows = np.arange(n)[:, None]
        tail = self.bound(mass, horizon) if self.beam else None
        masks = np.zeros((n, 1, self.words), dtype=np.uint64)
        val = np.zeros((n, 1))
        first = np.zeros((n, 1), dtype=np.int64)
        alive = np.ones((n, 1), dtype=bool)
        for level in range(horizon):
            s = pos.shape[1]
            npos = self.nbr[pos]  # (n, s, 4)
            valid = (npos >= 0) & alive[:, :, None]
            safe = np.where(valid, npos, 0)
            word, flag = self.word[safe], self.flag[safe]
            held = np.take_along_axis(masks, word, axis=2) & flag
            new = valid & (held == 0)
            cval = val[:, :, None] + np.where(new, mass[rows[:, :, None], safe], 0.0)
            if self.words == 1:
                cmask = masks[:, :, None, :] | flag[..., None]  # (n, s, 4, 1)
            else:
                add = np.where(
                    np.arange(self.words) == word[..., None], flag[..., None], np.uint64(0)
                )
                cmask = masks[:, :, None, :] | add  # (n, s, 4, words)
            cfirst = np.broadcast_to(np.arange(4), (n, s, 4)) if level == 0 else first[:, :, None]
            # Flatten the children in (parent, action) order.
            k = s * 4
            cpos, cval = safe.reshape(n, k), cval.reshape(n, k)
            cmask, cfirst = (
                cmask.reshape(n, k, self.words),
                np.ascontiguousarray(np.broadcast_to(cfirst, (n, s, 4))).reshape(n, k),
            )
            cvalid = valid.reshape(n, k)
            key = cpos.astype(np.uint64)
            for w in range(self.words):
                key = key * _PRIME ^ cmask[:, :, w]
            key = np.where(cvalid, key, _INVALID)
            # Merge duplicates (same cell and covered set: the same value and future), keeping
            # the first born (a stable sort by key; children that do not exist sort last).
            by_key = np.argsort(key, axis=1, kind="stable")
            key_s = np.take_along_axis(key, by_key, axis=1)
            pos_s = np.take_along_axis(cpos, by_key, axis=1)
            mask_s = np.take_along_axis(cmask, by_key[:, :, None], axis=1)
            dup_s = np.zeros((n, k), dtype=bool)
            dup_s[:, 1:] = (
                (key_s[:, 1:] == key_s[:, :-1])
                & (pos_s[:, 1:] == pos_s[:, :-1])
                & (mask_s[:, 1:] == mask_s[:, :-1]).all(axis=2)
                & np.take_along_axis(cvalid, by_key, axis=1)[:, :-1]
            )
            dup = np.empty_like(dup_s)
            np.put_along_axis(dup, by_key, dup_s, axis=1)
            left = horizon - level - 1
            caction = np.broadcast_to(np.arange(4), (n, s, 4)).reshape(n, k)
            if tail is None:
                prio = cval
            else:
                where = (cpos * 4 + caction).reshape(n, k)
                ahead = np.take_along_axis(tail[left].reshape(n, -1), where, axis=1)
                prio = cval + ahead
            prio = np.where(cvalid & ~dup, prio, -np.inf)
            # The best first (ties: first born); at most ``beam`` of them.
            order = np.argsort(-prio, axis=1, kind="stable")
            width = int(np.isfinite(prio).sum(axis=1).max())
            if self.beam:
                width = min(width, self.beam)
            elif width * n > MAX_EXACT_STATES:
                raise AglError(
                    f"the exact planner (beam 0) would hold {width * n:,} states at move "
                    f"{level + 1} of {horizon} on {self.grid.label()} (limit "
                    f"{MAX_EXACT_STATES:,}); use a beam, e.g. --agent-args '{{\"beam\": 16}}'"
                )
            sel = order[:, :width]
            alive = np.isfinite(np.take_along_axis(prio, sel, axis=1))
            pos = np.take_along_axis(cpos, sel, axis=1)
            val = np.take_along_axis(cval, sel, axis=1)
            first = np.take_along_axis(cfirst, sel, axis=1)
            masks = np.take_along_axis(cmask, sel[:, :, None], axis=1)
        val = np.where(alive, val, -np.inf)
        best = np.argmax(val, axis=1)  # the first maximum
        return first[np.arange(n), best], val[np.arange(n), best]
