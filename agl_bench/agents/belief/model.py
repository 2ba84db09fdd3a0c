"""The belief agents' model: prior, learned likelihood and the posterior over the goal's cell.

**Prior.** ``P(goal = g | start = s)`` is the row ``s`` of the track's pair-probability matrix
(:meth:`agl_bench.core.tracks.Track.pair_weights`): on the paper track C uniform over the distance
set
then a cell uniform among those at C, on the search track every other cell alike. These are the
numbers the blind reference (:func:`agl_bench.score.reference.blind_reference`) optimises against.

**Likelihood.** A network reads the vector of a visited patch ``v_x`` and the goal's vector
``v_goal`` (one shared encoder space for aerial, ground and text goals) and gives a distribution
``q(o | v_x, v_goal)`` over the goal's offset ``o = g - x`` (row and column, ``(2R - 1)(2C - 1)``
classes). It is trained by maximum likelihood on pairs of distinct cells of the train split's
areas, drawn uniformly, so its offsets follow the marginal ``pi(o)`` of uniform pairs. By Bayes'
rule ``p(v_x | goal at g) / p(v_x)`` is ``q(g - x | v_x, v_goal) / pi(g - x)``, and the posterior
after visiting cells ``x_1 .. x_t`` is

``log p(g) = log P(g | s) + lambda * sum_i [log q(g - x_i | v_i, v_goal) - log pi(g - x_i)]``

over the cells not visited yet (a visited cell that was not the goal has no mass), treating the
patches as independent given the goal (naive Bayes). ``lambda`` (the temperature, selected on
val) discounts the evidence for the patches' correlation. Each cell counts once, however often it
is stood on.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from agl_bench.core.protocol import Grid
from agl_bench.core.tracks import get_track


def offset_classes(grid: Grid) -> int:
    """Number of offsets ``(dr, dc)`` on ``grid``: ``(2 rows - 1) (2 cols - 1)``."""
    return (2 * grid.rows - 1) * (2 * grid.cols - 1)


def offset_table(grid: Grid) -> np.ndarray:
    """``(cells, cells)`` int64: ``off[x, g]``, the class of the offset ``g - x``."""
    rows, cols = np.divmod(np.arange(grid.n_cells), grid.cols)
    dr = rows[None, :] - rows[:, None] + grid.rows - 1
    dc = cols[None, :] - cols[:, None] + grid.cols - 1
    return (dr * (2 * grid.cols - 1) + dc).astype(np.int64)


def offset_marginal(grid: Grid) -> np.ndarray:
    """``pi(o)``: the offsets' frequencies over ordered pairs of distinct cells (what the
    likelihood's training pairs follow); 0 for the zero offset."""
    off = offset_table(grid)
    counts = np.bincount(off[~np.eye(grid.n_cells, dtype=bool)], minlength=offset_classes(grid))
    return counts / counts.sum()


def track_prior(grid: Grid, track: str, distances: Any = None) -> np.ndarray:
    """``(cells, cells)``: ``P(goal | start)``, rows normalised, from the track's pair weights
    (restricted to ``distances`` when given)."""
    weights = get_track(track).pair_weights(grid, tuple(distances) if distances else None)
    totals = weights.sum(axis=1, keepdims=True)
    return np.divide(weights, totals, out=np.zeros_like(weights), where=totals > 0)


def uniform_prior(grid: Grid) -> np.ndarray:
    """``(cells, cells)``: every cell but the start alike (the ``belief-noprior`` ablation)."""
    n = grid.n_cells
    out = np.full((n, n), 1.0 / (n - 1))
    np.fill_diagonal(out, 0.0)
    return out


def pair_features(patch: Any, goal: Any) -> Any:
    """The likelihood network's input: ``[v_x, v_goal, v_x * v_goal, |v_x - v_goal|]``."""
    import torch

    return torch.cat([patch, goal, patch * goal, (patch - goal).abs()], dim=-1)


def likelihood_network(embed_dim: int, model: dict[str, Any]) -> Any:
    """The offset classifier: an MLP (GELU) on :func:`pair_features`, one logit per offset.

    ``model``: ``{"grid": [rows, cols], "hidden": [h, ...]}``.
    """
    import torch
    from torch import nn

    grid = Grid(int(model["grid"][0]), int(model["grid"][1]))
    widths = [4 * int(embed_dim), *[int(h) for h in model["hidden"]]]
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(widths):
        layers += [nn.Linear(a, b), nn.GELU()]
    layers.append(nn.Linear(widths[-1], offset_classes(grid)))

    class OffsetLikelihood(nn.Module):
        """``forward(patch, goal)``: ``(n, offsets)`` log-probabilities of the goal's offset."""

        def __init__(self) -> None:
            super().__init__()
            self.net = nn.Sequential(*layers)

        def forward(self, patch: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
            return torch.log_softmax(self.net(pair_features(patch, goal)), dim=-1)

    return OffsetLikelihood()


class Posterior:
    """Log posteriors over the goal's cell of ``n`` episodes (numpy, row by row).

    Args:
        grid: The grid.
        prior: ``(cells, cells)`` ``P(goal | start)`` (:func:`track_prior` or
            :func:`uniform_prior`).
        starts: ``(n,)`` start cells.
    """

    def __init__(self, grid: Grid, prior: np.ndarray, starts: np.ndarray) -> None:
        self.grid = grid
        self.off = offset_table(grid)
        pi = offset_marginal(grid)
        self.log_pi = np.log(np.where(pi > 0, pi, 1.0))
        starts = np.asarray(starts, dtype=np.int64)
        with np.errstate(divide="ignore"):
            self.log = np.log(prior[starts])
        self.seen = np.zeros((len(starts), grid.n_cells), dtype=bool)
        self.visit(np.arange(len(starts)), starts)

    def visit(self, rows: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Mark ``cells`` visited (no mass: the episode goes on, so the goal is not there);
        returns which of them are visited for the first time."""
        first = ~self.seen[rows, cells]
        self.seen[rows, cells] = True
        self.log[rows, cells] = -np.inf
        return first

    def update(
        self, rows: np.ndarray, cells: np.ndarray, log_q: np.ndarray, temperature: float
    ) -> None:
        """Add the evidence of the patches at ``cells`` (``(m, offsets)`` log-probabilities
        ``log_q``, from the likelihood network) to episodes ``rows``."""
        off = self.off[cells]  # (m, cells): the offset of every cell from the patch's
        ratio = np.take_along_axis(log_q, off, axis=1) - self.log_pi[off]
        self.log[rows] += temperature * ratio

    def mass(self, rows: np.ndarray) -> np.ndarray:
        """``(m, cells)`` normalised posteriors (all zero where no mass is left)."""
        log = self.log[rows]
        top = log.max(axis=1, keepdims=True)
        top = np.where(np.isfinite(top), top, 0.0)
        out = np.exp(log - top)
        total = out.sum(axis=1, keepdims=True)
        return np.divide(out, total, out=np.zeros_like(out), where=total > 0)
