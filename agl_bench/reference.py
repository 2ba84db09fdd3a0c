"""Exact reference values: the success ratio of the uniform-valid-action random walk.

The walk picks, at every step, one of the valid actions of its cell uniformly at random (so it
never stays in place). The probability that it stands on the goal after some step ``t <= B`` is
computed by dynamic programming over the grid, with the goal absorbing:

``h_0(x) = [x = g]``, ``h_{t+1}(x) = 1 if x = g else sum_y T(x, y) h_t(y)``,

and SR(C) is the mean of ``h_B(s)`` over all ordered pairs ``(s, g)`` at distance ``C``.
No sampling.
"""

from __future__ import annotations

import numpy as np

from agl_bench.protocol import ACTION_DELTAS, Grid, check_budget


def transition_matrix(grid: Grid) -> np.ndarray:
    """Row-stochastic ``(n, n)`` matrix of the uniform-valid-action random walk."""
    n = grid.n_cells
    matrix = np.zeros((n, n))
    for k in range(n):
        row, col = grid.coords(k)
        mask = grid.action_mask(row, col)
        targets = [
            grid.index(row + int(dr), col + int(dc))
            for (dr, dc), ok in zip(ACTION_DELTAS, mask, strict=True)
            if ok
        ]
        matrix[k, targets] = 1.0 / len(targets)
    return matrix


def hit_probabilities(grid: Grid, budget: int) -> np.ndarray:
    """``P[s, g]``: probability that the walk from ``s`` stands on ``g`` within ``budget`` steps."""
    check_budget(budget)
    matrix = transition_matrix(grid)
    n = grid.n_cells
    # Column g of ``h`` is the hit probability of goal g from every start, all goals at once.
    h = np.eye(n)
    goal = np.eye(n, dtype=bool)
    for _ in range(budget):
        h = matrix @ h
        h[goal] = 1.0
    return h


def random_walk_sr(
    grid: Grid, budget: int, distances: tuple[int, ...] | None = None
) -> dict[int, float]:
    """Exact SR(C) of the uniform-valid-action random walk, averaged over all pairs at each C."""
    probs = hit_probabilities(grid, budget)
    out: dict[int, float] = {}
    for distance in distances if distances is not None else grid.distances():
        pairs = grid.pairs_at(distance)
        starts = pairs[:, 0] * grid.cols + pairs[:, 1]
        goals = pairs[:, 2] * grid.cols + pairs[:, 3]
        out[int(distance)] = float(probs[starts, goals].mean())
    return out


def random_walk_episode_sr(grid: Grid, budget: int, starts: np.ndarray, goals: np.ndarray) -> float:
    """Exact expected SR of the random walk over a given list of episodes (cell indices)."""
    probs = hit_probabilities(grid, budget)
    return float(probs[np.asarray(starts), np.asarray(goals)].mean())
