"""Drawing episodes: fixed evaluation episodes at build time, training tasks at run time.

* Evaluation: for each area and each distance ``C`` of the distance set, ``K`` ordered pairs are
  drawn uniformly, with replacement, from all pairs of the grid at distance exactly ``C``. The
  random stream of each (area, C) is derived from ``(protocol seed, area id, C)`` alone, so adding
  or removing an area never changes the episodes of another.
* Training: distance-uniform sampling, first ``C`` uniformly among the distances that exist on
  the grid, then a pair uniformly among those at that ``C``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

from agl_bench.protocol import Grid
from agl_bench.specs import Episode

DEFAULT_K = 5
DEFAULT_PROTOCOL_SEED = 0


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


class TaskSampler:
    """Distance-uniform training tasks: ``C`` uniform over the grid's distances, then a pair.

    Args:
        grid: The agent's grid.
        distances: Distances to draw from; default every distance that exists on the grid.
    """

    def __init__(self, grid: Grid, distances: Sequence[int] | None = None) -> None:
        self.grid = grid
        self.distances = tuple(distances) if distances is not None else grid.distances()
        for d in self.distances:
            grid.check_distance(d)
        self._pairs = [grid.pairs_at(d) for d in self.distances]

    def sample(self, rng: np.random.Generator) -> tuple[tuple[int, int], tuple[int, int], int]:
        """One ``(start, goal, distance)``."""
        i = int(rng.integers(len(self.distances)))
        pairs = self._pairs[i]
        sr, sc, gr, gc = (int(v) for v in pairs[int(rng.integers(len(pairs)))])
        return (sr, sc), (gr, gc), self.distances[i]

    def sample_batch(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` tasks as ``(starts, goals)`` arrays of shape ``(n, 2)``."""
        which = rng.integers(len(self.distances), size=n)
        starts = np.empty((n, 2), dtype=np.int64)
        goals = np.empty((n, 2), dtype=np.int64)
        for i, pairs in enumerate(self._pairs):
            sel = np.flatnonzero(which == i)
            rows = pairs[rng.integers(len(pairs), size=len(sel))]
            starts[sel], goals[sel] = rows[:, :2], rows[:, 2:]
        return starts, goals
