"""Exact reference values: the random walk's SR and the blind optimum.

**Random walk.** The walk picks, at every step, one of the valid actions of its cell uniformly
at random (so it never stays in place). The probability that it stands on the goal after some
step ``t <= B`` is computed by dynamic programming over the grid, with the goal absorbing:

``h_0(x) = [x = g]``, ``h_{t+1}(x) = 1 if x = g else sum_y T(x, y) h_t(y)``,

and SR(C) is the mean of ``h_B(s)`` over all ordered pairs ``(s, g)`` at distance ``C``.
No sampling.

**Blind optimum** (:func:`blind_reference`). The best SR of an agent that never looks at a patch
or the goal: one fixed action sequence per start, found by exhaustive search over
(position, covered set) states with branch and bound, or a proven bound where that is too large.
:func:`normalized` puts a score on the scale 0 = blind optimum, 1 = perfect;
:func:`reference_section` builds the ``reference`` block of a results file.
See ``docs/protocol.md``, "The blind reference".
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agl_bench.errors import ProtocolError
from agl_bench.protocol import Grid, apply_actions, check_budget, default_distances


def transition_matrix(grid: Grid) -> np.ndarray:
    """Row-stochastic ``(n, n)`` matrix of the uniform-valid-action random walk."""
    nbr = neighbours(grid)
    n = grid.n_cells
    matrix = np.zeros((n, n))
    for k in range(n):
        targets = nbr[k][nbr[k] >= 0]
        matrix[k, targets] = 1.0 / len(targets)
    return matrix


def neighbours(grid: Grid) -> np.ndarray:
    """``(n_cells, 4)`` the cell each action moves to, -1 where the action is invalid (from the
    protocol's :func:`~agl_bench.protocol.apply_actions`: one definition of the moves)."""
    cells = np.array([grid.coords(k) for k in range(grid.n_cells)], dtype=np.int64)
    out = np.full((grid.n_cells, 4), -1, dtype=np.int64)
    for a in range(4):
        moved, valid = apply_actions(grid, cells, np.full(len(cells), a))
        out[valid, a] = moved[valid, 0] * grid.cols + moved[valid, 1]
    return out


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


# == The exact blind reference ====================================================================
#
# A blind agent never looks at a patch or at the goal. It knows its position, the step and the
# episode distribution; its only feedback is the episode ending, so whatever it does is a function
# of (start, step) alone and the best open-loop action sequence from each start is optimal.
# Under the protocol's distribution (C uniform over the distance set D, then an ordered pair
# uniform among the N_C pairs at distance C) the pair (s, g) has probability
# w(s, g) = 1 / (|D| N_C) when d(s, g) = C is in D, and the policy's mean SR is
# sum_s (total weight of the cells its path from s covers). The search below maximises that
# coverage per start, exactly, over (position, covered set) states.

#: Above this many candidate states in one level the exact search stops and a proven bound
#: (beam-search lower bound, branch-and-bound upper bound) is returned instead.
BLIND_MAX_STATES = 2_000_000
#: States kept per start by the beam search that provides the lower bound (and a real policy).
BLIND_BEAM = 256

_BITS = 62  # bits used per int64 word of a covered-set mask (keeps shifts clear of the sign bit)


@dataclass(frozen=True)
class BlindReference:
    """The best SR of a blind agent (never looks at a patch or the goal) on a grid and budget.

    Attributes:
        grid: The grid.
        budget: Step budget B.
        distances: The distance set D (C uniform over it, pairs uniform at each C).
        sr: SR(C) of the returned policy, per C. When ``exact`` it is the blind optimum (its
            split over C follows the documented tie-break); otherwise a proven lower bound
            (the policy in ``actions`` achieves it).
        mean: Mean of ``sr`` over D: the blind optimum's mean SR (or a lower bound of it).
        exact: True when ``mean`` is the proven optimum; False for a bound.
        upper: For a bound, per C an upper bound on SR(C) of any blind policy; None when exact.
        upper_mean: For a bound, an upper bound on the mean SR of any blind policy; None when
            exact.
        method: How the numbers were obtained, in words.
        actions: Start cell index -> the open-loop action sequence (length B) of the policy.
    """

    grid: Grid
    budget: int
    distances: tuple[int, ...]
    sr: dict[int, float]
    mean: float
    exact: bool
    upper: dict[int, float] | None
    upper_mean: float | None
    method: str
    actions: dict[int, tuple[int, ...]]

    def covered(self, start: int) -> frozenset[int]:
        """Cells the policy's path from ``start`` stands on after steps 1..B (a goal there is
        reached)."""
        return frozenset(_path_cells(self.grid, start, self.actions[int(start)]))


def _path_cells(grid: Grid, start: int, actions: Sequence[int]) -> list[int]:
    row, col = grid.coords(int(start))
    cells = []
    for action in actions:
        row, col, _ = grid.move(row, col, int(action))
        cells.append(row * grid.cols + col)
    return cells


@dataclass(frozen=True)
class _Solved:
    sr: tuple[tuple[int, float], ...]
    mean: float
    exact: bool
    upper: tuple[tuple[int, float], ...] | None
    upper_mean: float | None
    method: str
    actions: tuple[tuple[int, ...], ...]


class _Problem:
    """Weights, move table and per-(start, position, steps left) upper bounds of one instance."""

    def __init__(self, grid: Grid, budget: int, distances: tuple[int, ...]) -> None:
        self.grid, self.budget, self.distances = grid, budget, distances
        n = self.n = grid.n_cells
        rows, cols = np.divmod(np.arange(n), grid.cols)
        self.dist = np.abs(rows[:, None] - rows[None, :]) + np.abs(cols[:, None] - cols[None, :])
        self.n_pairs = {c: len(grid.pairs_at(c)) for c in distances}
        lcm = math.lcm(*self.n_pairs.values())
        # Integer weights (lcm / N_C) make ties exact; floats only when they would overflow.
        self.integer = lcm * budget < 2**62
        self.scale = float(lcm) if self.integer else 1.0
        self.weight = np.zeros((n, n), dtype=np.int64 if self.integer else np.float64)
        for c, count in self.n_pairs.items():
            self.weight[self.dist == c] = lcm // count if self.integer else 1.0 / count
        self.tol = 0 if self.integer else 1e-12
        # Only weighted cells within reach need a bit in a state's covered set.
        live = (self.weight > 0) & (self.dist <= budget)
        self.bit = np.where(live, np.cumsum(live, axis=1) - 1, -1).astype(np.int64)
        self.n_bits = int(live.sum(axis=1).max(initial=0))
        self.words = max(1, -(-self.n_bits // _BITS))
        self.nbr = neighbours(grid)
        self.rest = self._rest_bounds()

    def _rest_bounds(self) -> np.ndarray:
        """``rest[s, p, r]``: most weight ``r`` more steps from ``p`` can add, for start ``s``.

        Each step stands on at most one new cell; the cell after ``j`` more steps is within
        distance ``j`` of ``p`` and has the parity of ``j``. So at most ``ceil(r/2)`` new cells at
        odd distance and ``floor(r/2)`` at even distance >= 2, all within ``r``: the bound is the
        sum of the largest weights that fit those two counts (covered cells counted too).
        """
        n, budget = self.n, self.budget
        rest = np.zeros((n, n, budget + 1), dtype=self.weight.dtype)
        r_axis = np.arange(budget + 1)[:, None, None]
        for s in range(n):
            order = np.argsort(-self.weight[s], kind="stable")
            w_sorted = self.weight[s][order]
            if not w_sorted[0] > 0:
                continue
            d = self.dist[:, order][None, :, :]  # (1, positions, cells by weight)
            for parity, count in ((1, (r_axis + 1) // 2), (0, r_axis // 2)):
                ok = (d <= r_axis) & (d % 2 == parity) & (d > 0)
                picked = ok & (np.cumsum(ok, axis=2) <= count)
                rest[s] += np.einsum("rpc,c->pr", picked, w_sorted).astype(rest.dtype)
        return rest

    def ring_upper(self) -> dict[int, float]:
        """Per C, an upper bound on SR(C) of any blind policy.

        The cells at distance exactly C from the start all have the parity of C, so a walk needs
        C steps to the first and at least 2 more for each further one: at most
        ``1 + (B - C) // 2`` of them within B steps.
        """
        out = {}
        for c, count in self.n_pairs.items():
            ring = (self.dist == c).sum(axis=1)
            most = 0 if self.budget < c else 1 + (self.budget - c) // 2
            out[c] = min(1.0, float(np.minimum(ring, most).sum()) / count)
        return out


@dataclass
class _Level:
    sid: np.ndarray  # start of each state
    pos: np.ndarray  # position
    mask: np.ndarray  # (m, words) covered weighted cells (per-start bit numbering)
    val: np.ndarray  # covered weight


def _search(
    prob: _Problem, lower: np.ndarray | None, beam: int | None, max_states: int
) -> tuple[_Level, list[tuple[np.ndarray, np.ndarray]], int]:
    """Expand states level by level, in lexicographic order of their action prefixes.

    Children keep their parents' order and action order, so the states of a level are sorted by
    their prefix; among duplicates (same start, position and covered set: same future) the first
    is kept, so the lexicographically first prefix survives. ``lower`` (per start, a value some
    real path achieves) prunes states that cannot reach it. ``beam`` keeps at most that many
    states per start. Returns the last complete level, the (parent, action) arrays of each level
    and the number of levels done (``budget`` unless a level would exceed ``max_states``).
    """
    n, words = prob.n, prob.words
    level = _Level(
        np.arange(n),
        np.arange(n),
        np.zeros((n, words), dtype=np.int64),
        np.zeros(n, dtype=prob.weight.dtype),
    )
    history: list[tuple[np.ndarray, np.ndarray]] = []
    key_bits = max(1, int(n * n - 1).bit_length())
    for t in range(prob.budget):
        left = prob.budget - t - 1
        targets = prob.nbr[level.pos]  # (m, 4)
        ok = targets >= 0
        if int(ok.sum()) > max_states:
            return level, history, t
        parent, action = np.nonzero(ok)
        pos = targets[parent, action]
        sid = level.sid[parent]
        mask = level.mask[parent]
        bit = prob.bit[sid, pos]
        has = bit >= 0
        word = np.where(has, bit // _BITS, 0)
        flag = np.where(has, np.int64(1) << (np.where(has, bit, 0) % _BITS), 0)
        rows = np.arange(len(pos))
        new = has & ((mask[rows, word] & flag) == 0)
        mask[rows, word] |= np.where(new, flag, 0)
        val = level.val[parent] + np.where(new, prob.weight[sid, pos], 0)
        keep = np.ones(len(pos), dtype=bool)
        if lower is not None:
            keep = val + prob.rest[sid, pos, left] >= lower[sid] - prob.tol
        idx = np.flatnonzero(keep)
        idx = idx[_first_unique(sid[idx] * n + pos[idx], mask[idx], key_bits, prob.n_bits)]
        if beam is not None:
            idx = idx[_beam_keep(sid[idx], val[idx] + prob.rest[sid[idx], pos[idx], left], beam)]
        history.append((parent[idx], action[idx].astype(np.int8)))
        level = _Level(sid[idx], pos[idx], mask[idx], val[idx])
    return level, history, prob.budget


def _first_unique(place: np.ndarray, mask: np.ndarray, key_bits: int, n_bits: int) -> np.ndarray:
    """Sorted indices of the first occurrence of each distinct ``(place, mask)`` row."""
    if mask.shape[1] == 1 and key_bits + n_bits <= 63:
        _, first = np.unique((place << n_bits) | mask[:, 0], return_index=True)
        return np.sort(first)
    keys = [np.arange(len(place)), *(mask[:, w] for w in range(mask.shape[1] - 1, -1, -1)), place]
    order = np.lexsort(keys)  # last key first; the index breaks ties: first occurrence
    cols = np.column_stack([place, mask])[order]
    start = np.ones(len(order), dtype=bool)
    start[1:] = (cols[1:] != cols[:-1]).any(axis=1)
    return np.sort(order[start])


def _beam_keep(sid: np.ndarray, priority: np.ndarray, beam: int) -> np.ndarray:
    """Sorted indices of the ``beam`` highest-priority states of each start (ties: first)."""
    order = np.lexsort((np.arange(len(sid)), -priority, sid))
    s = sid[order]
    group_start = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
    rank = np.arange(len(s)) - np.repeat(group_start, np.diff(np.r_[group_start, len(s)]))
    return np.sort(order[rank < beam])


def _best_paths(
    prob: _Problem, level: _Level, history: list[tuple[np.ndarray, np.ndarray]]
) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """Per start, the best final value and the first (lexicographic) action sequence to it."""
    n = prob.n
    best = np.full(n, -np.inf if not prob.integer else np.iinfo(np.int64).min)
    best = best.astype(prob.weight.dtype)
    np.maximum.at(best, level.sid, level.val)
    idx = np.flatnonzero(level.val >= best[level.sid] - prob.tol)
    # States are in lexicographic order of their prefixes: keep each start's first best one.
    starts, first = np.unique(level.sid[idx], return_index=True)
    chosen = np.full(n, -1, dtype=np.int64)
    chosen[starts] = idx[first]
    if (chosen < 0).any():  # cannot happen: the lower bound's own path is never pruned
        raise RuntimeError("blind search lost every path of a start")
    actions: list[list[int]] = [[] for _ in range(n)]
    cur = chosen.copy()
    for parent, action in reversed(history):
        for s in range(n):
            actions[s].append(int(action[cur[s]]))
        cur = parent[cur]
    return best, [tuple(reversed(a)) for a in actions]


def _split(prob: _Problem, paths: Sequence[tuple[int, ...]]) -> dict[int, float]:
    """SR(C) of the open-loop policy ``paths`` over all pairs at each C."""
    hits = {c: 0 for c in prob.distances}
    for s, seq in enumerate(paths):
        for g in set(_path_cells(prob.grid, s, seq)):
            c = int(prob.dist[s, g])
            if c in hits:
                hits[c] += 1
    return {c: hits[c] / prob.n_pairs[c] for c in prob.distances}


@functools.lru_cache(maxsize=64)
def _solve(
    rows: int, cols: int, budget: int, distances: tuple[int, ...], max_states: int, beam: int
) -> _Solved:
    grid = Grid(rows, cols)
    prob = _Problem(grid, budget, distances)
    level, history, _ = _search(prob, None, beam, max_states=2**62)
    lower, lower_paths = _best_paths(prob, level, history)
    level, history, done = _search(prob, lower, None, max_states)
    if done == budget:
        _, paths = _best_paths(prob, level, history)
        sr = _split(prob, paths)
        method = (
            "exact: every open-loop path, as (position, covered set) states expanded level by "
            "level with duplicates removed and branch-and-bound pruning; among optimal paths the "
            "first in action order (0 up < 1 right < 2 down < 3 left, valid moves only)"
        )
        return _Solved(
            tuple(sr.items()),
            sum(sr.values()) / len(sr),
            True,
            None,
            None,
            method,
            tuple(paths),
        )
    # Bound: every state still alive after `done` levels, plus what its remaining steps can add
    # at most; pruned states could not reach `lower`, which a real path reaches.
    left = budget - done
    reach = level.val + prob.rest[level.sid, level.pos, left]
    upper = lower.copy()
    np.maximum.at(upper, level.sid, reach.astype(upper.dtype))
    ring = prob.ring_upper()
    sr = _split(prob, lower_paths)
    upper_mean = min(
        float(upper.sum()) / (prob.scale * len(distances)), sum(ring.values()) / len(ring)
    )
    method = (
        f"bound: lower = a beam search keeping {beam} states per start (a real policy); upper = "
        f"exhaustive branch-and-bound search to step {done} of {budget} plus, per state, the most "
        "the remaining steps can add (largest weights within reach, by parity); per C, at most "
        "1 + (B - C) // 2 cells at distance C per start"
    )
    return _Solved(
        tuple(sr.items()),
        sum(sr.values()) / len(sr),
        False,
        tuple(ring.items()),
        max(upper_mean, sum(sr.values()) / len(sr)),
        method,
        tuple(lower_paths),
    )


def blind_reference(
    grid: Grid,
    budget: int,
    distances: Sequence[int] | None = None,
    *,
    max_states: int = BLIND_MAX_STATES,
    beam: int = BLIND_BEAM,
) -> BlindReference:
    """The exact blind optimum (or, above ``max_states`` states in a level, a proven bound).

    Args:
        grid: The grid.
        budget: Step budget B.
        distances: The distance set D (default: :func:`default_distances` of the grid).
        max_states: Largest number of states one level of the exact search may hold; beyond it
            the result is a bound (``exact`` False) with ``upper`` / ``upper_mean``.
        beam: States kept per start by the beam search that gives the lower bound.
    """
    check_budget(budget)
    if distances is None:
        distances = default_distances(grid.rows, grid.cols)
    dist = tuple(sorted({int(d) for d in distances}))
    if not dist:
        raise ProtocolError("the blind reference needs at least one distance C")
    for d in dist:
        grid.check_distance(d)
    solved = _solve(grid.rows, grid.cols, int(budget), dist, int(max_states), int(beam))
    return BlindReference(
        grid=grid,
        budget=int(budget),
        distances=dist,
        sr=dict(solved.sr),
        mean=solved.mean,
        exact=solved.exact,
        upper=dict(solved.upper) if solved.upper is not None else None,
        upper_mean=solved.upper_mean,
        method=solved.method,
        actions=dict(enumerate(solved.actions)),
    )


def blind_sr(grid: Grid, budget: int, distances: Sequence[int] | None = None) -> dict[int, float]:
    """SR(C) of the blind optimum (a lower bound where it is not exact), per C."""
    return blind_reference(grid, budget, distances).sr


def blind_episode_sr(
    ref: BlindReference, grid: Grid, starts: np.ndarray, goals: np.ndarray
) -> float:
    """Exact SR of the blind policy ``ref`` on a given list of episodes (cell indices)."""
    if grid != ref.grid:
        raise ProtocolError(
            f"the blind reference is for a {ref.grid.label()} grid, not {grid.label()}"
        )
    starts, goals = np.asarray(starts).ravel(), np.asarray(goals).ravel()
    if len(starts) == 0:
        raise ProtocolError("blind_episode_sr needs at least one episode")
    covered = {int(s): ref.covered(int(s)) for s in np.unique(starts)}
    return float(np.mean([int(g) in covered[int(s)] for s, g in zip(starts, goals, strict=True)]))


def normalized(sr: float, blind: float) -> float | None:
    """Reference-score normalisation: ``(sr - blind) / (1 - blind)``.

    As in D4RL and Minari, 0 is the reference (here the blind optimum) and 1 is perfect (every
    episode succeeds); negative means below the blind optimum. None where ``blind >= 1``: no
    score can rise above a blind agent there, so the normalized score is undefined.
    """
    if blind >= 1.0:
        return None
    return (float(sr) - float(blind)) / (1.0 - float(blind))


def _cell_indices(grid: Grid, cells: Sequence[tuple[int, int]]) -> np.ndarray:
    return np.array([int(r) * grid.cols + int(c) for r, c in cells], dtype=np.int64)


def reference_section(
    grid: Grid, budget: int, distances: Sequence[int], episodes: Sequence[Any]
) -> dict[str, Any]:
    """The ``reference`` block of a results document.

    Args:
        grid: The run's grid.
        budget: Its step budget B.
        distances: Its distance set (the blind optimum is computed for C uniform over it).
        episodes: The evaluated episodes: objects with ``.start``, ``.goal`` (row, col) and
            ``.distance``.
    """
    wanted = tuple(int(c) for c in distances)
    by_c = {c: [e for e in episodes if int(e.distance) == c] for c in wanted}
    by_c = {c: eps for c, eps in by_c.items() if eps}
    blind = blind_reference(grid, budget, wanted)

    def starts_goals(eps: list[Any]) -> tuple[np.ndarray, np.ndarray]:
        return _cell_indices(grid, [e.start for e in eps]), _cell_indices(
            grid, [e.goal for e in eps]
        )

    return {
        "random_walk_sr": {
            str(k): round(v, 6) for k, v in random_walk_sr(grid, budget, wanted).items()
        },
        "random_walk_sr_episodes": {
            str(c): round(random_walk_episode_sr(grid, budget, *starts_goals(eps)), 6)
            for c, eps in by_c.items()
        },
        "blind_sr": {str(c): round(v, 6) for c, v in blind.sr.items()},
        "blind_sr_mean": round(blind.mean, 6),
        "blind_exact": blind.exact,
        "blind_upper": (
            {str(c): round(v, 6) for c, v in blind.upper.items()}
            if blind.upper is not None
            else None
        ),
        "blind_upper_mean": round(blind.upper_mean, 6) if blind.upper_mean is not None else None,
        "blind_sr_episodes": {
            str(c): round(blind_episode_sr(blind, grid, *starts_goals(eps)), 6)
            for c, eps in by_c.items()
        },
        "blind_method": blind.method,
        "note": " ".join(
            [
                "random_walk_sr: exact SR of the uniform-valid-action random walk over all",
                "ordered pairs at each C (dynamic programming; the protocol's reference);",
                "random_walk_sr_episodes: its exact expected SR on the evaluated episodes.",
                "blind_sr: SR(C) of the best blind agent (never looks at a patch or the goal;",
                "knows its position, the step and the episode distribution: C uniform over the",
                "run's distances, pairs uniform at each C) over all pairs at each C;",
                "blind_sr_mean: its mean over C. blind_exact: true when blind_sr is the proven",
                "optimum; false when it is a lower bound (a real blind policy achieves it) and",
                "blind_upper (per C) / blind_upper_mean bound every blind policy from above",
                "(null when exact). blind_sr_episodes: the SR of that same blind policy on the",
                "evaluated episodes. blind_method: how it was computed. The score normalized to",
                "the blind reference is (SR - blind) / (1 - blind): 0 = the blind optimum,",
                "1 = perfect, undefined where blind = 1.",
            ]
        ),
    }
