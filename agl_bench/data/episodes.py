"""Drawing episodes: fixed evaluation episodes at build time, training tasks at run time.

* Evaluation, paper track: for each area and each distance ``C`` of the distance set, ``K``
  ordered pairs are drawn uniformly, with replacement, from all pairs of the grid at distance
  exactly ``C``. The random stream of each (area, C) is derived from ``(protocol seed, area id,
  C)`` alone, so adding or removing an area never changes the episodes of another.
* Evaluation, search track (:func:`draw_search_episodes`): for each area, ``K`` ordered pairs
  ``(start, goal)`` with ``start != goal``, uniformly with replacement among all ordered pairs of
  distinct cells, from a stream derived from ``(protocol seed, area id, "search")`` alone.
* Evaluation, a balanced design (``design = "balanced"``, :func:`draw_balanced_split`): the
  split's ``(areas x K)`` slots of each C (search: of all the split) are filled with every
  ordered pair at that C (search: every ordered pair of distinct cells) equally often, whole
  copies first and then, when the slots are not a multiple of the pairs, a random subset of
  distinct pairs without replacement, and shuffled over the areas. Each pair then appears
  ``floor`` or ``ceil`` of ``slots / pairs`` times: exactly equally often when the slots are a
  multiple (paper 5 x 5: 48 areas at K = 5; search 8 x 8: 4,032 slots, e.g. 504 areas at
  K = 8). A public test sample then holds no prior beyond the track's: for every start cell, its
  goals follow the track's conditional goal distribution, and the best blind policy for these
  very episodes is the exact blind optimum (docs/protocol.md, "A balanced test design").
* Training: the paper track's tasks are distance-uniform, first ``C`` uniformly among the
  distances that exist on the grid, then a pair uniformly among those at that ``C``; the search
  track's are its own distribution, ordered pairs of distinct cells uniform
  (:meth:`TaskSampler.for_track`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from agl_bench.core.errors import ProtocolError, unknown
from agl_bench.core.protocol import Grid
from agl_bench.core.specs import Episode

if TYPE_CHECKING:
    from agl_bench.core.tracks import Track

#: Training-task distributions of :class:`TaskSampler`.
SAMPLINGS = ("distance-uniform", "uniform-pairs")

DEFAULT_K = 5
DEFAULT_PROTOCOL_SEED = 0
#: How a split's evaluation episodes are drawn: each area on its own (versions 1 and 2), or a
#: balanced design over the split (:func:`draw_balanced_split`).
INDEPENDENT = "independent"
BALANCED = "balanced"
DESIGNS = (INDEPENDENT, BALANCED)


def stream(seed: int, *keys: object) -> np.random.Generator:
    """A random generator determined by ``seed`` and ``keys`` alone (stable across versions)."""
    text = "|".join(["agl-bench/v1", str(int(seed)), *(str(k) for k in keys)])
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return np.random.Generator(np.random.PCG64(int.from_bytes(digest[:16], "little")))


def draw_area_episodes(
    grid: Grid,
    area_id: str,
    split: str,
    distances: Sequence[int],
    k: int = DEFAULT_K,
    seed: int = DEFAULT_PROTOCOL_SEED,
) -> list[Episode]:
    """The evaluation episodes of one area: ``k`` per distance, in distance order."""
    episodes: list[Episode] = []
    for distance in distances:
        pairs = grid.pairs_at(distance)
        rng = stream(seed, area_id, distance)
        picks = rng.integers(0, len(pairs), size=k)
        for i, pick in enumerate(picks):
            sr, sc, gr, gc = (int(v) for v in pairs[pick])
            episodes.append(
                Episode(
                    episode_id=f"{split}/{area_id}/C{distance}/{i}",
                    area_id=area_id,
                    start=(sr, sc),
                    goal=(gr, gc),
                    distance=int(distance),
                )
            )
    return episodes


def search_pair(grid: Grid, index: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """The ordered pair of distinct cells numbered ``index`` in ``0 .. N (N - 1) - 1``:
    start cell ``index // (N - 1)``, goal the ``(index mod (N - 1))``-th other cell in index
    order (cells ``k = row * cols + col``)."""
    n = grid.n_cells
    s, rest = divmod(int(index), n - 1)
    g = rest + (rest >= s)
    return grid.coords(s), grid.coords(g)


def draw_search_episodes(
    grid: Grid,
    area_id: str,
    split: str,
    k: int = DEFAULT_K,
    seed: int = DEFAULT_PROTOCOL_SEED,
) -> list[Episode]:
    """The search track's evaluation episodes of one area: ``k`` ordered pairs ``(start, goal)``,
    ``start != goal``, uniform with replacement among all ordered pairs of distinct cells (the
    goal is uniform over the area), from the stream of ``(seed, area_id, "search")`` alone.

    Ids keep the form ``<split>/<area>/C<distance>/<i>``, ``i`` the draw's index in the area.
    """
    if grid.n_cells < 2:
        raise ProtocolError("the search track needs a grid of at least two cells")
    rng = stream(seed, area_id, "search")
    picks = rng.integers(0, grid.n_cells * (grid.n_cells - 1), size=k)
    episodes: list[Episode] = []
    for i, pick in enumerate(picks):
        start, goal = search_pair(grid, int(pick))
        distance = Grid.manhattan(start, goal)
        episodes.append(
            Episode(
                episode_id=f"{split}/{area_id}/C{distance}/{i}",
                area_id=area_id,
                start=start,
                goal=goal,
                distance=distance,
            )
        )
    return episodes


def draw_track_episodes(
    track: Track,
    grid: Grid,
    area_id: str,
    split: str,
    distances: Sequence[int],
    k: int = DEFAULT_K,
    seed: int = DEFAULT_PROTOCOL_SEED,
) -> list[Episode]:
    """The evaluation episodes of one area under ``track``'s episode distribution."""
    if track.episodes == "uniform-pairs":
        return draw_search_episodes(grid, area_id, split, k, seed)
    return draw_area_episodes(grid, area_id, split, distances, k, seed)


def _balanced_order(n_pairs: int, slots: int, rng: np.random.Generator) -> np.ndarray:
    """``slots`` pair indices in ``0 .. n_pairs - 1``: each pair ``slots // n_pairs`` times,
    ``slots % n_pairs`` distinct pairs once more, in a random order."""
    whole, rest = divmod(slots, n_pairs)
    extra = rng.choice(n_pairs, size=rest, replace=False) if rest else np.empty(0, np.int64)
    order = np.concatenate([np.tile(np.arange(n_pairs), whole), extra]).astype(np.int64)
    return order[rng.permutation(len(order))]


def draw_balanced_split(
    track: Track,
    grid: Grid,
    area_ids: Sequence[str],
    split: str,
    distances: Sequence[int],
    k: int = DEFAULT_K,
    seed: int = DEFAULT_PROTOCOL_SEED,
) -> list[Episode]:
    """A split's evaluation episodes from a balanced design (see the module doc): the same ids,
    counts and order per area as the independent draws (``k`` per area and C, in distance order;
    search: ``k`` per area), from the stream of ``(seed, split, "balanced", C or "search")``."""
    ids = list(area_ids)
    if not ids:
        return []
    if len(set(ids)) != len(ids):
        raise ProtocolError(
            f"split {split!r} lists an area twice; a balanced design needs each once"
        )
    out: dict[str, list[Episode]] = {a: [] for a in ids}
    if track.episodes == "uniform-pairs":
        if grid.n_cells < 2:
            raise ProtocolError("the search track needs a grid of at least two cells")
        n_pairs = grid.n_cells * (grid.n_cells - 1)
        order = _balanced_order(n_pairs, len(ids) * k, stream(seed, split, "balanced", "search"))
        for slot, pick in enumerate(order.tolist()):
            area, i = ids[slot // k], slot % k
            start, goal = search_pair(grid, pick)
            distance = Grid.manhattan(start, goal)
            out[area].append(
                Episode(f"{split}/{area}/C{distance}/{i}", area, start, goal, distance)
            )
        return [e for a in ids for e in out[a]]
    for distance in distances:
        pairs = grid.pairs_at(distance)
        if len(pairs) == 0:
            raise ProtocolError(f"no pair of the {grid.label()} grid lies at distance {distance}")
        rng = stream(seed, split, "balanced", distance)
        for slot, pick in enumerate(_balanced_order(len(pairs), len(ids) * k, rng).tolist()):
            area, i = ids[slot // k], slot % k
            sr, sc, gr, gc = (int(v) for v in pairs[pick])
            out[area].append(
                Episode(f"{split}/{area}/C{distance}/{i}", area, (sr, sc), (gr, gc), int(distance))
            )
    return [e for a in ids for e in out[a]]


def pair_counts(episodes: Sequence[Episode], grid: Grid) -> dict[int | None, tuple[int, int, int]]:
    """How evenly a list of episodes covers the pairs: per C (None: all ordered pairs of
    distinct cells, the search track's), ``(pairs, fewest, most)`` appearances of a pair."""
    from collections import Counter

    out: dict[int | None, tuple[int, int, int]] = {}
    by_c: dict[int, Counter[tuple[tuple[int, int], tuple[int, int]]]] = {}
    for e in episodes:
        by_c.setdefault(int(e.distance), Counter())[(e.start, e.goal)] += 1
    for c, counts in sorted(by_c.items()):
        n = len(grid.pairs_at(c))
        values = [counts.get(p, 0) for p in _pairs_at(grid, c)]
        out[c] = (n, min(values), max(values))
    every: Counter[tuple[tuple[int, int], tuple[int, int]]] = Counter()
    for counts in by_c.values():
        every.update(counts)
    n_all = grid.n_cells * (grid.n_cells - 1)
    values = [every.get(search_pair(grid, i), 0) for i in range(n_all)]
    out[None] = (n_all, min(values), max(values))
    return out


def _pairs_at(grid: Grid, c: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    return [((a, b), (g, h)) for a, b, g, h in grid.pairs_at(c).tolist()]


class TaskSampler:
    """Training tasks: distance-uniform (``C`` uniform over the distances, then a pair; the paper
    track's), or uniform ordered pairs (the search track's).

    Args:
        grid: The agent's grid.
        distances: Distances to draw from; default every distance that exists on the grid.
        sampling: ``distance-uniform`` (default) or ``uniform-pairs`` (pairs uniform among all
            ordered pairs of distinct cells at one of ``distances``).
    """

    def __init__(
        self,
        grid: Grid,
        distances: Sequence[int] | None = None,
        sampling: str = "distance-uniform",
    ) -> None:
        if sampling not in SAMPLINGS:
            raise unknown("task sampling", sampling, SAMPLINGS)
        self.grid = grid
        self.sampling = sampling
        self.distances = tuple(distances) if distances is not None else grid.distances()
        for d in self.distances:
            grid.check_distance(d)
        self._pairs = [grid.pairs_at(d) for d in self.distances]
        self._all = np.concatenate(self._pairs) if sampling == "uniform-pairs" else None

    @classmethod
    def for_track(cls, grid: Grid, track: Track) -> TaskSampler:
        """The training tasks of ``track`` on ``grid``: distance-uniform for the paper track
        (exactly ``TaskSampler(grid)``, the same random draws), uniform ordered pairs of distinct
        cells for the search track."""
        return cls(grid, sampling=track.training)

    def sample(self, rng: np.random.Generator) -> tuple[tuple[int, int], tuple[int, int], int]:
        """One ``(start, goal, distance)``."""
        if self._all is not None:
            sr, sc, gr, gc = (int(v) for v in self._all[int(rng.integers(len(self._all)))])
            return (sr, sc), (gr, gc), abs(sr - gr) + abs(sc - gc)
        i = int(rng.integers(len(self.distances)))
        pairs = self._pairs[i]
        sr, sc, gr, gc = (int(v) for v in pairs[int(rng.integers(len(pairs)))])
        return (sr, sc), (gr, gc), self.distances[i]

    def sample_batch(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` tasks as ``(starts, goals)`` arrays of shape ``(n, 2)``."""
        if self._all is not None:
            rows = self._all[rng.integers(len(self._all), size=n)].astype(np.int64)
            return rows[:, :2].copy(), rows[:, 2:].copy()
        which = rng.integers(len(self.distances), size=n)
        starts = np.empty((n, 2), dtype=np.int64)
        goals = np.empty((n, 2), dtype=np.int64)
        for i, pairs in enumerate(self._pairs):
            sel = np.flatnonzero(which == i)
            rows = pairs[rng.integers(len(pairs), size=len(sel))]
            starts[sel], goals[sel] = rows[:, :2], rows[:, 2:]
        return starts, goals
