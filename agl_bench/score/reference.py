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
The objective is a pair-weight matrix ``P(start, goal)``, the track's episode distribution
(:meth:`agl_bench.core.tracks.Track.pair_weights`): C uniform then pairs uniform at each C (the
paper
track), or pairs uniform (the search track), or any matrix given.
:func:`normalized` puts a score on the scale 0 = blind optimum, 1 = perfect;
:func:`reference_section` builds the ``reference`` block of a results file.
See ``docs/protocol.md``, "The blind reference".
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from agl_bench.core.errors import ProtocolError, unknown
from agl_bench.core.protocol import Grid, apply_actions, check_budget, default_distances

if TYPE_CHECKING:
    from agl_bench.core.tracks import Track

#: How the blind reference's objective weights the pairs: the paper track's (C uniform over the
#: distance set, then pairs uniform at each C), the search track's (pairs uniform among those at
#: the distances), or a matrix given by the caller.
MEAN_OVER_C = "mean-over-C"
POOLED = "pooled"
WEIGHTS = "weights"
BLIND_OBJECTIVES = (MEAN_OVER_C, POOLED, WEIGHTS)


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
    protocol's :func:`~agl_bench.core.protocol.apply_actions`: one definition of the moves)."""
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


def random_walk_pooled(grid: Grid, budget: int, distances: Sequence[int]) -> float:
    """Exact SR of the random walk over all ordered pairs at any of ``distances``, pooled (each
    pair counts once: the search track's distribution)."""
    probs = hit_probabilities(grid, budget)
    parts = [grid.pairs_at(int(d)) for d in sorted({int(d) for d in distances})]
    pairs = np.concatenate(parts)
    starts = pairs[:, 0] * grid.cols + pairs[:, 1]
    goals = pairs[:, 2] * grid.cols + pairs[:, 3]
    return float(probs[starts, goals].mean())


def random_walk_bins(
    grid: Grid, budget: int, bins: Mapping[str, Sequence[int]]
) -> dict[str, float]:
    """Exact pooled SR of the random walk per bin of C (label -> the distances in it)."""
    return {label: random_walk_pooled(grid, budget, cs) for label, cs in bins.items() if cs}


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
        distances: The distance set D.
        sr: SR(C) of the returned policy, per C, over all pairs at C. When ``exact`` the policy
            is a blind optimum (its split over C follows the documented tie-break); otherwise it
            is a proven lower bound (the policy in ``actions`` achieves it).
        mean: The overall SR the objective scores: ``mean-over-C`` (the paper track: C uniform
            over D, pairs uniform at each C) the mean of ``sr`` over D; ``pooled`` (the search
            track: pairs uniform among all pairs at the distances of D) successes / pairs;
            ``weights`` the covered weight over the total. The blind optimum's (or a lower bound).
        exact: True when ``mean`` is the proven optimum; False for a bound.
        upper: For a bound, per C an upper bound on SR(C) of any blind policy; None when exact.
        upper_mean: For a bound, an upper bound on ``mean`` for any blind policy; None when
            exact.
        method: How the numbers were obtained, in words.
        actions: Start cell index -> the open-loop action sequence (length B) of the policy.
        objective: ``mean-over-C``, ``pooled`` or ``weights``: how pairs are weighted.
        hits: Per C, how many of the pairs at C the policy reaches.
        pairs: Per C, the number of ordered pairs at C.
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
    objective: str = MEAN_OVER_C
    hits: dict[int, int] = field(default_factory=dict)
    pairs: dict[int, int] = field(default_factory=dict)

    def bin_sr(self, bins: Mapping[str, Sequence[int]]) -> dict[str, float]:
        """The policy's SR per bin of C (label -> distances), pooled over the pairs in the bin."""
        out = {}
        for label, cs in bins.items():
            n = sum(self.pairs[int(c)] for c in cs)
            if n:
                out[label] = sum(self.hits[int(c)] for c in cs) / n
        return out

    def bin_upper(self, bins: Mapping[str, Sequence[int]]) -> dict[str, float] | None:
        """For a bound, per bin an upper bound on the pooled SR of any blind policy (from the
        per-C bounds); None when exact."""
        if self.upper is None:
            return None
        out = {}
        for label, cs in bins.items():
            n = sum(self.pairs[int(c)] for c in cs)
            if n:
                out[label] = min(1.0, sum(self.upper[int(c)] * self.pairs[int(c)] for c in cs) / n)
        return out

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
    hits: tuple[tuple[int, int], ...] = ()


class _Problem:
    """Weights, move table and per-(start, position, steps left) upper bounds of one instance.

    The pair weights are ``weights`` when given (an ``(n, n)`` matrix, ``P(s, g)`` proportional
    to it; integers make ties exact), else those of ``objective`` over ``distances``:
    ``mean-over-C`` gives ``lcm / N_C`` to every pair at a C of D (C uniform, pairs uniform at
    each C), ``pooled`` gives 1 to every pair at a distance of D (pairs uniform). ``total`` is
    the weight of all pairs: a set of paths scores (covered weight) / ``total``.
    """

    def __init__(
        self,
        grid: Grid,
        budget: int,
        distances: tuple[int, ...],
        objective: str = MEAN_OVER_C,
        weights: np.ndarray | None = None,
    ) -> None:
        self.grid, self.budget, self.distances = grid, budget, distances
        self.objective = objective
        n = self.n = grid.n_cells
        rows, cols = np.divmod(np.arange(n), grid.cols)
        self.dist = np.abs(rows[:, None] - rows[None, :]) + np.abs(cols[:, None] - cols[None, :])
        self.n_pairs = {c: len(grid.pairs_at(c)) for c in distances}
        if objective == MEAN_OVER_C:
            lcm = math.lcm(*self.n_pairs.values())
            # Integer weights (lcm / N_C) make ties exact; floats only when they would overflow.
            self.integer = lcm * budget < 2**62
            self.scale = float(lcm) if self.integer else 1.0
            self.weight = np.zeros((n, n), dtype=np.int64 if self.integer else np.float64)
            for c, count in self.n_pairs.items():
                self.weight[self.dist == c] = lcm // count if self.integer else 1.0 / count
            self.total = self.scale * len(distances)
        else:
            if weights is None:
                weights = np.isin(self.dist, distances).astype(np.int64)
            matrix = np.asarray(weights)
            if matrix.shape != (n, n) or not np.all(np.isfinite(matrix)) or (matrix < 0).any():
                raise ProtocolError(
                    f"pair weights must be a finite non-negative {n} x {n} matrix, got shape "
                    f"{matrix.shape}"
                )
            self.integer = bool(np.issubdtype(matrix.dtype, np.integer))
            self.weight = matrix.astype(np.int64 if self.integer else np.float64).copy()
            np.fill_diagonal(self.weight, 0)  # the goal is never the start
            self.scale = 1.0
            self.total = float(self.weight.sum())
            if not self.total > 0:
                raise ProtocolError("the pair weights give no pair a positive weight")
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


def _hits(prob: _Problem, paths: Sequence[tuple[int, ...]]) -> dict[int, int]:
    """Per C, how many pairs at C the open-loop policy ``paths`` reaches."""
    hits = {c: 0 for c in prob.distances}
    for s, seq in enumerate(paths):
        for g in set(_path_cells(prob.grid, s, seq)):
            c = int(prob.dist[s, g])
            if c in hits:
                hits[c] += 1
    return hits


def _overall(prob: _Problem, sr: dict[int, float], value: np.ndarray) -> float:
    """The objective's overall SR of a policy: the mean of SR(C) (``mean-over-C``), else the
    covered weight (``value`` per start) over the total weight."""
    if prob.objective == MEAN_OVER_C:
        return sum(sr.values()) / len(sr)
    return float(value.sum()) / prob.total


_EXACT = (
    "exact: every open-loop path, as (position, covered set) states expanded level by "
    "level with duplicates removed and branch-and-bound pruning; among optimal paths the "
    "first in action order (0 up < 1 right < 2 down < 3 left, valid moves only)"
)
_MET = (
    "exact: the bounds meet: a beam search ({beam} states per start) finds, from every start, a "
    "path reaching the upper bound {where}, so no blind policy does better; the policy is the "
    "first such path in action order among those the beam keeps"
)


def _solved(
    prob: _Problem,
    paths: Sequence[tuple[int, ...]],
    value: np.ndarray,
    method: str,
    upper: dict[int, float] | None = None,
    upper_mean: float | None = None,
) -> _Solved:
    hits = _hits(prob, paths)
    sr = {c: hits[c] / prob.n_pairs[c] for c in prob.distances}
    mean = _overall(prob, sr, value)
    return _Solved(
        tuple(sr.items()),
        mean,
        upper is None,
        tuple(upper.items()) if upper is not None else None,
        max(upper_mean, mean) if upper_mean is not None else None,
        method,
        tuple(paths),
        tuple(hits.items()),
    )


@functools.lru_cache(maxsize=64)
def _solve(
    rows: int,
    cols: int,
    budget: int,
    distances: tuple[int, ...],
    max_states: int,
    beam: int,
    objective: str = MEAN_OVER_C,
    weights: tuple[str, tuple[int, ...], bytes] | None = None,
) -> _Solved:
    grid = Grid(rows, cols)
    matrix = None
    if weights is not None:
        dtype, shape, data = weights
        matrix = np.frombuffer(data, dtype=dtype).reshape(shape)
    prob = _Problem(grid, budget, distances, objective, matrix)
    level, history, _ = _search(prob, None, beam, max_states=2**62)
    lower, lower_paths = _best_paths(prob, level, history)
    n = prob.n
    if objective != MEAN_OVER_C:
        # Under uniform-like weights the parity bound from the start is often reached (the
        # search track: B new cells per start, any self-avoiding walk): then no search is needed.
        top = prob.rest[np.arange(n), np.arange(n), budget]
        if np.all(top <= lower + prob.tol):
            where = "from the start (largest weights within reach, by parity)"
            return _solved(prob, lower_paths, lower, _MET.format(beam=beam, where=where))
    level, history, done = _search(prob, lower, None, max_states)
    if done == budget:
        best, paths = _best_paths(prob, level, history)
        return _solved(prob, paths, best, _EXACT)
    # Bound: every state still alive after `done` levels, plus what its remaining steps can add
    # at most; pruned states could not reach `lower`, which a real path reaches.
    left = budget - done
    reach = level.val + prob.rest[level.sid, level.pos, left]
    upper = lower.copy()
    np.maximum.at(upper, level.sid, reach.astype(upper.dtype))
    if np.all(upper <= lower + prob.tol):  # the bounds meet: the beam's paths are optimal
        where = f"of an exhaustive branch-and-bound search to step {done} of {budget}"
        return _solved(prob, lower_paths, lower, _MET.format(beam=beam, where=where))
    ring = prob.ring_upper()
    if objective == MEAN_OVER_C:
        upper_mean = min(
            float(upper.sum()) / (prob.scale * len(distances)), sum(ring.values()) / len(ring)
        )
    else:
        upper_mean = float(upper.sum()) / prob.total
        if objective == POOLED:
            ring_hits = sum(ring[c] * prob.n_pairs[c] for c in distances)
            upper_mean = min(upper_mean, ring_hits / sum(prob.n_pairs.values()))
    method = (
        f"bound: lower = a beam search keeping {beam} states per start (a real policy); upper = "
        f"exhaustive branch-and-bound search to step {done} of {budget} plus, per state, the most "
        "the remaining steps can add (largest weights within reach, by parity); per C, at most "
        "1 + (B - C) // 2 cells at distance C per start"
    )
    return _solved(prob, lower_paths, lower, method, ring, upper_mean)


def blind_reference(
    grid: Grid,
    budget: int,
    distances: Sequence[int] | None = None,
    *,
    max_states: int = BLIND_MAX_STATES,
    beam: int = BLIND_BEAM,
    objective: str | None = None,
    track: Track | None = None,
    weights: np.ndarray | None = None,
) -> BlindReference:
    """The exact blind optimum (or, above ``max_states`` states in a level, a proven bound).

    The objective weights each ordered pair ``(s, g)`` by its probability under the episode
    distribution: by default the paper track's (C uniform over ``distances``, then pairs uniform
    at each C: ``mean-over-C``), or ``track``'s, or ``pooled`` (pairs uniform among those at the
    distances of ``distances``: the search track's), or ``weights`` (any ``(n, n)`` matrix,
    ``P(s, g)`` proportional to it; integer weights make ties exact).

    Args:
        grid: The grid.
        budget: Step budget B.
        distances: The distance set D (default: ``track``'s for the grid; else every distance
            for ``pooled``, :func:`default_distances` of the grid otherwise); SR(C) is reported
            for each C of it.
        max_states: Largest number of states one level of the exact search may hold; beyond it
            the result is a bound (``exact`` False) with ``upper`` / ``upper_mean``, unless the
            bounds meet.
        beam: States kept per start by the beam search that gives the lower bound.
        objective: ``mean-over-C`` or ``pooled`` (default: ``track``'s aggregation, else
            ``mean-over-C``); ``weights`` is implied by ``weights``.
        track: The track (:mod:`agl_bench.core.tracks`) whose episode distribution weights the
        pairs.
        weights: A pair-weight matrix; its positive-weight distances are the default ``D``.
    """
    check_budget(budget)
    if objective is None:
        objective = track.aggregation if track is not None else MEAN_OVER_C
    key: tuple[str, tuple[int, ...], bytes] | None = None
    if weights is not None:
        objective = WEIGHTS
        matrix = np.ascontiguousarray(weights)
        if matrix.dtype.kind in "iub":
            matrix = matrix.astype(np.int64)
        else:
            matrix = matrix.astype(np.float64)
        if matrix.shape != (grid.n_cells, grid.n_cells):
            raise ProtocolError(
                f"pair weights for a {grid.label()} grid are {grid.n_cells} x {grid.n_cells}, "
                f"got shape {matrix.shape}"
            )
        key = (matrix.dtype.str, matrix.shape, matrix.tobytes())
        if distances is None:
            rows, cols = np.divmod(np.arange(grid.n_cells), grid.cols)
            dist = np.abs(rows[:, None] - rows[None, :]) + np.abs(cols[:, None] - cols[None, :])
            distances = sorted({int(d) for d in dist[matrix > 0] if d > 0})
    if objective not in BLIND_OBJECTIVES:
        raise unknown("objective", objective, (MEAN_OVER_C, POOLED))
    if distances is None:
        if track is not None:
            distances = track.distances_for(grid)
        elif objective == POOLED:
            distances = grid.distances()
        else:
            distances = default_distances(grid.rows, grid.cols)
    dist = tuple(sorted({int(d) for d in distances}))
    if not dist:
        raise ProtocolError("the blind reference needs at least one distance C")
    for d in dist:
        grid.check_distance(d)
    args: tuple[Any, ...] = (grid.rows, grid.cols, int(budget), dist, int(max_states), int(beam))
    # The paper track's call keeps its old cache key (and its old code path: same numbers).
    solved = _solve(*args) if objective == MEAN_OVER_C else _solve(*args, objective, key)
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
        objective=objective,
        hits=dict(solved.hits),
        pairs={c: len(grid.pairs_at(c)) for c in dist},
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


# == The blind reference on the evaluated episodes ================================================
#
# The exact blind optimum is the best blind policy for the episode *distribution*. A fixed,
# public list of episodes is a distribution of its own: a blind agent that has learnt the list
# plays the best open-loop paths for exactly those (start, goal) pairs. So beside the exact value
# results carry the blind optimum of the evaluated episodes (the same search with the pair
# weights counted from the episodes), and normalized scores use the larger of the two.


def episode_weights(
    grid: Grid,
    starts: np.ndarray,
    goals: np.ndarray,
    distances: np.ndarray,
    pooled: bool,
) -> np.ndarray:
    """Integer pair weights of a list of episodes (cell indices and each episode's C).

    ``W[s, g]`` counts the episodes from ``s`` to ``g``. Pooled (the search track: SR =
    successes / episodes) the counts are the weights. Otherwise (the paper track: SR = the mean
    of SR(C), every C counting equally) an episode at ``C`` weighs ``lcm / n_C``, where ``n_C``
    is the number of episodes at ``C``, so that every C weighs ``lcm`` in all; the weighted
    objective is then the mean over C of the SR on the episodes at C, with exact integer ties.
    """
    starts, goals = np.asarray(starts).ravel(), np.asarray(goals).ravel()
    distances = np.asarray(distances).ravel()
    out = np.zeros((grid.n_cells, grid.n_cells), dtype=np.int64)
    if len(starts) == 0:
        return out
    if pooled:
        np.add.at(out, (starts, goals), 1)
        return out
    cs, counts = np.unique(distances, return_counts=True)
    lcm = math.lcm(*(int(k) for k in counts))
    share = {int(c): lcm // int(k) for c, k in zip(cs, counts, strict=True)}
    np.add.at(out, (starts, goals), np.array([share[int(c)] for c in distances], dtype=np.int64))
    return out


@dataclass(frozen=True)
class EvaluatedBlind:
    """The best blind policy for a given list of episodes, and its SR on them.

    Attributes:
        sr: Per C (of the episodes), the policy's SR on the episodes at that C.
        overall: Its SR on the episodes as the track aggregates it (the mean of ``sr`` over the
            C, or pooled: successes / episodes). The optimum when ``exact``, else a lower bound
            that the policy achieves.
        exact: True when ``overall`` is the proven optimum for these episodes.
        upper: For a bound, an upper bound on ``overall`` for any blind policy; None when exact.
        reference: The solved :class:`BlindReference` (its policy, method, and so on).
    """

    sr: dict[int, float]
    overall: float
    exact: bool
    upper: float | None
    reference: BlindReference


def evaluated_blind(
    grid: Grid,
    budget: int,
    starts: np.ndarray,
    goals: np.ndarray,
    distances: np.ndarray,
    pooled: bool = False,
    *,
    max_states: int = BLIND_MAX_STATES,
    beam: int = BLIND_BEAM,
) -> EvaluatedBlind:
    """The blind optimum *on these episodes*: :func:`blind_reference` with the pair weights of
    :func:`episode_weights` (cached by those weights), and its SR on them per C and overall.

    Past ``max_states`` the solver returns a proven bound (``exact`` False): ``overall`` is then
    what its real policy achieves and ``upper`` bounds every blind policy.
    """
    starts = np.asarray(starts, dtype=np.int64).ravel()
    goals = np.asarray(goals, dtype=np.int64).ravel()
    distances = np.asarray(distances, dtype=np.int64).ravel()
    if len(starts) == 0:
        raise ProtocolError("the blind reference on the evaluated episodes needs an episode")
    weights = episode_weights(grid, starts, goals, distances, pooled)
    ref = blind_reference(grid, budget, weights=weights, max_states=max_states, beam=beam)
    covered = {int(s): ref.covered(int(s)) for s in np.unique(starts)}
    hit = np.array([int(g) in covered[int(s)] for s, g in zip(starts, goals, strict=True)])
    sr = {int(c): float(hit[distances == c].mean()) for c in np.unique(distances)}
    overall = float(hit.mean()) if pooled else math.fsum(sr.values()) / len(sr)
    upper = None
    if not ref.exact and ref.upper_mean is not None:
        upper = max(float(ref.upper_mean), overall)
    return EvaluatedBlind(sr, overall, bool(ref.exact), upper, ref)


def bin_optimum(
    grid: Grid, budget: int, bins: Mapping[str, Sequence[int]]
) -> dict[str, BlindReference]:
    """Per bin of C, the blind optimum of that bin's own pairs (pairs uniform among those at the
    bin's distances). Each is an upper bound on what a blind policy reaches in its bin: one
    policy need not reach every bin's optimum at once."""
    return {
        label: blind_reference(grid, budget, tuple(cs), objective=POOLED)
        for label, cs in bins.items()
        if cs
    }


def _r6(x: float | None) -> float | None:
    return None if x is None else round(float(x), 6)


def _larger(a: float | None, b: float | None) -> float | None:
    """The larger of two reference values, either of which may be missing."""
    values = [float(v) for v in (a, b) if v is not None]
    return max(values) if values else None


def normalizing_blind(reference: Mapping[str, Any]) -> dict[str, Any]:
    """The blind values normalized scores are measured against, from a ``reference`` block
    (:func:`reference_section`): per C, overall and per bin, the larger of the exact blind
    reference and the blind optimum on the evaluated episodes.

    Returns ``sr`` (per C), ``mean`` (the paper track; None on a pooled track), ``pooled`` and
    ``bins`` (a pooled track; else None). Per bin the exact value is the bin's own optimum
    (``blind_sr_bin_optimum``). A block without the evaluated values (an older results file)
    gives the exact ones.
    """
    exact_sr = reference.get("blind_sr") or {}
    evaluated = reference.get("blind_sr_evaluated") or {}
    sr = {str(c): _larger(v, evaluated.get(str(c))) for c, v in exact_sr.items()}
    out: dict[str, Any] = {"sr": sr, "mean": None, "pooled": None, "bins": None}
    if "blind_sr_pooled" in reference:
        out["pooled"] = _larger(
            reference.get("blind_sr_pooled"), reference.get("blind_sr_evaluated_pooled")
        )
        own = reference.get("blind_sr_bin_optimum") or reference.get("blind_sr_bins") or {}
        evaluated_bins = reference.get("blind_sr_evaluated_bins") or {}
        out["bins"] = {str(k): _larger(v, evaluated_bins.get(str(k))) for k, v in own.items()}
    else:
        mean = reference.get("blind_sr_mean")
        if mean is None and exact_sr:
            mean = math.fsum(float(v) for v in exact_sr.values()) / len(exact_sr)
        out["mean"] = _larger(mean, reference.get("blind_sr_evaluated_mean"))
    return out


def distinct_episodes(records: Sequence[Mapping[str, Any]]) -> list[Any]:
    """The evaluated episodes of a results file's records: one per distinct ``episode_id``
    (trials repeat every episode), in order; records without ids count the first trial's."""
    from types import SimpleNamespace

    seen: set[str] = set()
    out = []
    first_trial = min((int(r.get("trial", 0)) for r in records), default=0)
    for r in records:
        eid = r.get("episode_id")
        if eid is None:
            if int(r.get("trial", 0)) != first_trial:
                continue
        elif str(eid) in seen:
            continue
        else:
            seen.add(str(eid))
        out.append(
            SimpleNamespace(
                start=tuple(r["start"]), goal=tuple(r["goal"]), distance=int(r["distance"])
            )
        )
    return out


def reference_section(
    grid: Grid,
    budget: int,
    distances: Sequence[int],
    episodes: Sequence[Any],
    track: Track | None = None,
) -> dict[str, Any]:
    """The ``reference`` block of a results document.

    Args:
        grid: The run's grid.
        budget: Its step budget B.
        distances: Its distance set (the blind optimum is computed for the track's distribution
            over it).
        episodes: The evaluated episodes: objects with ``.start``, ``.goal`` (row, col) and
            ``.distance``.
        track: The run's track (default the paper track). A pooled track (search) adds the
            pooled and per-bin values (``*_pooled``, ``*_bins``) and ``aggregation``.

    Besides the exact blind reference (``blind_sr*``) the block holds the blind optimum on the
    evaluated episodes (``blind_sr_evaluated*``, :func:`evaluated_blind`) and, in
    ``normalized_against``, the larger of the two (:func:`normalizing_blind`), which the
    normalized scores use.
    """
    wanted = tuple(int(c) for c in distances)
    by_c = {c: [e for e in episodes if int(e.distance) == c] for c in wanted}
    by_c = {c: eps for c, eps in by_c.items() if eps}
    pooled = track is not None and track.pooled
    blind = (
        blind_reference(grid, budget, wanted, objective=POOLED)
        if pooled
        else blind_reference(grid, budget, wanted)
    )

    def starts_goals(eps: list[Any]) -> tuple[np.ndarray, np.ndarray]:
        return _cell_indices(grid, [e.start for e in eps]), _cell_indices(
            grid, [e.goal for e in eps]
        )

    def solve_evaluated(eps: list[Any]) -> EvaluatedBlind | None:
        if not eps:
            return None
        starts, goals = starts_goals(eps)
        cs = np.array([int(e.distance) for e in eps], dtype=np.int64)
        return evaluated_blind(grid, budget, starts, goals, cs, pooled)

    eps_all = [e for eps in by_c.values() for e in eps]
    evaluated = solve_evaluated(eps_all)
    out: dict[str, Any] = {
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
        "blind_sr_evaluated": (
            {str(c): round(v, 6) for c, v in evaluated.sr.items()} if evaluated else {}
        ),
        "blind_sr_evaluated_mean": _r6(evaluated.overall) if evaluated else None,
        "blind_evaluated_exact": evaluated.exact if evaluated else True,
        "blind_evaluated_upper_mean": _r6(evaluated.upper) if evaluated else None,
        "blind_evaluated_method": evaluated.reference.method if evaluated else None,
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
                "evaluated episodes. blind_method: how it was computed.",
                "blind_sr_evaluated: per C, the SR on the evaluated episodes of the best blind",
                "policy for these very episodes (the same search, pairs weighted by how often",
                "they were evaluated, every C counting equally); blind_sr_evaluated_mean: its",
                "mean over C, the optimum on these episodes. blind_evaluated_exact: false when",
                "that is a lower bound and blind_evaluated_upper_mean bounds it from above.",
                "normalized_against: the blind values the normalized scores use, the larger of",
                "the exact and the evaluated-episode one, per C and for the mean. The",
                "normalized score is (SR - blind) / (1 - blind): 0 = the blind optimum,",
                "1 = perfect, undefined where blind = 1; the mean's is the normalized mean,",
                "(mean SR - mean blind) / (1 - mean blind) over every C.",
            ]
        ),
    }
    if not pooled:
        out["normalized_against"] = _rounded(normalizing_blind(out))
        return out
    assert track is not None
    bins = track.bin_labels(wanted)
    eps_bins = {label: [e for c in cs for e in by_c.get(c, [])] for label, cs in bins.items()}
    eps_bins = {label: eps for label, eps in eps_bins.items() if eps}
    del out["blind_sr_mean"], out["blind_upper_mean"]
    del out["blind_sr_evaluated_mean"], out["blind_evaluated_upper_mean"]
    bin_upper = blind.bin_upper(bins)
    own = bin_optimum(grid, budget, bins)
    evaluated_bins = {label: solve_evaluated(eps) for label, eps in eps_bins.items()}
    bins_exact = all(r.exact for r in own.values()) and all(
        e.exact for e in evaluated_bins.values() if e is not None
    )
    out.update(
        {
            "aggregation": track.aggregation,
            "bins": {label: list(cs) for label, cs in bins.items()},
            "random_walk_sr_pooled": round(random_walk_pooled(grid, budget, wanted), 6),
            "random_walk_sr_bins": {
                k: round(v, 6) for k, v in random_walk_bins(grid, budget, bins).items()
            },
            "random_walk_sr_episodes_pooled": (
                round(random_walk_episode_sr(grid, budget, *starts_goals(eps_all)), 6)
                if eps_all
                else None
            ),
            "random_walk_sr_episodes_bins": {
                k: round(random_walk_episode_sr(grid, budget, *starts_goals(eps)), 6)
                for k, eps in eps_bins.items()
            },
            "blind_sr_pooled": round(blind.mean, 6),
            "blind_sr_bins": {k: round(v, 6) for k, v in blind.bin_sr(bins).items()},
            "blind_upper_pooled": (
                round(blind.upper_mean, 6) if blind.upper_mean is not None else None
            ),
            "blind_upper_bins": (
                {k: round(v, 6) for k, v in bin_upper.items()} if bin_upper is not None else None
            ),
            "blind_sr_episodes_pooled": (
                round(blind_episode_sr(blind, grid, *starts_goals(eps_all)), 6) if eps_all else None
            ),
            "blind_sr_episodes_bins": {
                k: round(blind_episode_sr(blind, grid, *starts_goals(eps)), 6)
                for k, eps in eps_bins.items()
            },
            "blind_sr_bin_optimum": {k: round(r.mean, 6) for k, r in own.items()},
            "blind_sr_evaluated_pooled": _r6(evaluated.overall) if evaluated else None,
            "blind_evaluated_upper_pooled": _r6(evaluated.upper) if evaluated else None,
            "blind_sr_evaluated_bins": {
                k: round(e.overall, 6) for k, e in evaluated_bins.items() if e is not None
            },
            "blind_bins_exact": bins_exact,
            "note": " ".join(
                [
                    f"Track {track.label()}: episodes are ordered pairs (start, goal != start)",
                    "uniform among all pairs at the run's distances, and SR is pooled",
                    "(successes / episodes). *_pooled: over all those pairs (or, *_episodes_*,",
                    "the evaluated episodes); *_bins: the same per bin of C (bins: the",
                    "distances of each). random_walk_sr*: the exact SR of the",
                    "uniform-valid-action random walk. blind_sr*: the SR of the best blind",
                    "agent (never looks at a patch or the goal; knows its position, the step",
                    "and this distribution); per C and per bin (blind_sr_bins) it is the split",
                    "of that one optimal policy (the documented tie-break). blind_exact: true",
                    "when blind_sr_pooled is the proven optimum; false when it is a lower bound",
                    "and blind_upper_pooled (and per C, per bin) bound every blind policy from",
                    "above. blind_sr_bin_optimum: per bin, that bin's own blind optimum (its",
                    "pairs alone): an upper bound per bin, since no single blind policy reaches",
                    "every bin's at once. blind_sr_evaluated_pooled: the best blind policy for",
                    "the evaluated episodes themselves (the same search, each pair weighted by",
                    "how often it was evaluated), its pooled SR on them, and per C",
                    "(blind_sr_evaluated) its split; blind_sr_evaluated_bins: per bin, the",
                    "bin's own blind optimum on its evaluated episodes (an upper bound per bin",
                    "too). blind_evaluated_exact / blind_bins_exact: false where a value is a",
                    "lower bound (blind_evaluated_upper_pooled bounds the pooled one).",
                    "normalized_against: the blind values the normalized scores use, the larger",
                    "of the exact and the evaluated-episode one (per bin: of the two bin",
                    "optima). The normalized score is (SR - blind) / (1 - blind): 0 = the",
                    "blind optimum, 1 = perfect.",
                ]
            ),
        }
    )
    out["normalized_against"] = _rounded(normalizing_blind(out))
    return out


def _rounded(values: dict[str, Any]) -> dict[str, Any]:
    """``normalizing_blind``'s values rounded as results files store them, Nones dropped."""
    out: dict[str, Any] = {"sr": {c: _r6(v) for c, v in values["sr"].items()}}
    for key in ("mean", "pooled"):
        if values[key] is not None:
            out[key] = _r6(values[key])
    if values["bins"] is not None:
        out["bins"] = {k: _r6(v) for k, v in values["bins"].items()}
    return out


def score_blind(reference: Mapping[str, Any]) -> dict[str, Any]:
    """The blind keyword arguments of :func:`agl_bench.score.scoring.score` for a ``reference``
    block: its ``normalized_against`` values (else, for an older block, those
    :func:`normalizing_blind` derives from it)."""
    against = reference.get("normalized_against") or _rounded(normalizing_blind(reference))
    return {
        "blind": against["sr"],
        "blind_mean": against.get("mean"),
        "blind_pooled": against.get("pooled"),
        "blind_bins": against.get("bins"),
    }


@dataclass(frozen=True)
class ExactReference:
    """The exact random-walk or blind reference of a track's distribution, computed once for
    ``agl-bench reference`` and ``agl_bench.score.reference`` alike.

    ``sr`` maps each C (paper track, int keys) or bin label (search track) to its SR; ``pairs``
    counts the ordered pairs behind each; ``mean`` is the track's SR (the mean over C, or
    pooled); a blind bound (``exact`` False) has ``upper`` and ``upper_mean``.
    """

    kind: str
    track: Track
    grid: Grid
    budget: int
    distances: tuple[int, ...]
    exact: bool
    sr: dict[Any, float]
    pairs: dict[Any, int]
    mean: float
    upper: dict[Any, float] | None = None
    upper_mean: float | None = None
    method: str | None = None

    def to_json(self) -> dict[str, Any]:
        """``reference --json``: the keys documented in ``docs/cli.md``."""
        return {
            "reference": self.kind,
            "track": self.track.name,
            "grid": [self.grid.rows, self.grid.cols],
            "budget": self.budget,
            "distances": list(self.distances),
            "aggregation": self.track.aggregation,
            "by": "bin" if self.track.pooled else "distance",
            "exact": bool(self.exact),
            "sr": {str(k): float(v) for k, v in self.sr.items()},
            "pairs": {str(k): int(v) for k, v in self.pairs.items()},
            "mean": float(self.mean),
            "upper": {str(k): float(v) for k, v in self.upper.items()} if self.upper else None,
            "upper_mean": self.upper_mean,
            "method": self.method,
        }

    def to_api(self) -> dict[str, Any]:
        """:func:`agl_bench.score.reference`'s dict: ``{"kind", "track", "grid", "budget",
        "distances", "exact", "sr", "mean"}`` (and ``upper``, ``upper_mean`` for a bound)."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "track": self.track.name,
            "grid": self.grid.rows,
            "budget": self.budget,
            "distances": list(self.distances),
            "exact": bool(self.exact),
            "sr": dict(self.sr),
            "mean": float(self.mean),
        }
        if not self.exact:
            out.update(upper=dict(self.upper or {}), upper_mean=self.upper_mean)
        return out


REFERENCE_KINDS = ("random", "blind")


def exact_reference(
    kind: str,
    track: str = "paper",
    grid: int | None = None,
    budget: int | None = None,
    distances: Sequence[int] | str | None = None,
    max_states: int | None = None,
) -> ExactReference:
    """The exact ``random`` (uniform-valid-action walk, dynamic programming) or ``blind`` (the
    best agent that never looks; a proven bound where the search is too large) reference of
    ``track``'s episode distribution on a square grid (default: the track's grid, budget and
    distance set)."""
    from agl_bench.core.errors import AglError, closest
    from agl_bench.core.protocol import parse_distances
    from agl_bench.core.tracks import get_track

    if kind not in REFERENCE_KINDS:
        raise AglError(
            f"exact reference values exist for 'random' and 'blind', got {kind!r}."
            f"{closest(kind, REFERENCE_KINDS)}"
        )
    spec = get_track(track)
    g = Grid.square(grid) if grid is not None else spec.grid
    b = budget if budget is not None else spec.budget_for(g)
    check_budget(b)
    if isinstance(distances, str):
        cs = tuple(parse_distances(distances))
    elif distances:
        cs = tuple(int(d) for d in distances)
    elif spec.pooled:
        cs = tuple(spec.distances_for(g))
    else:
        cs = tuple(default_distances(g.rows))
    for d in cs:
        g.check_distance(d)
    limit: dict[str, Any] = {"max_states": max_states} if max_states is not None else {}

    def made(**rest: Any) -> ExactReference:
        return ExactReference(kind=kind, track=spec, grid=g, budget=b, distances=cs, **rest)

    if spec.pooled:
        bins = spec.bin_labels(cs)
        pairs: dict[Any, int] = {
            label: sum(len(g.pairs_at(c)) for c in group) for label, group in bins.items()
        }
        sr: dict[Any, float]
        if kind == "random":
            sr = dict(random_walk_bins(g, b, bins))
            mean = float(random_walk_pooled(g, b, cs))
            return made(exact=True, sr=sr, pairs=pairs, mean=mean)
        ref = blind_reference(g, b, cs, objective=spec.aggregation, **limit)
        return made(
            exact=ref.exact,
            sr=dict(ref.bin_sr(bins)),
            pairs=pairs,
            mean=float(ref.mean),
            upper=None if ref.exact else dict(ref.bin_upper(bins) or {}),
            upper_mean=None if ref.exact else ref.upper_mean,
            method=ref.method,
        )
    pairs = {int(c): len(g.pairs_at(c)) for c in cs}
    if kind == "random":
        walk = random_walk_sr(g, b, cs)
        sr = {int(c): float(v) for c, v in walk.items()}
        return made(exact=True, sr=sr, pairs=pairs, mean=sum(sr.values()) / len(sr))
    ref = blind_reference(g, b, cs, **limit)
    return made(
        exact=ref.exact,
        sr={int(c): float(v) for c, v in ref.sr.items()},
        pairs=pairs,
        mean=float(ref.mean),
        upper=None if ref.exact else {int(c): float(v) for c, v in (ref.upper or {}).items()},
        upper_mean=None if ref.exact else ref.upper_mean,
        method=ref.method,
    )
