"""Tracks: the benchmark's protocols as data (grid, budget, episode distribution, aggregation).

Scores of two tracks are never compared or mixed: manifests record their track, results record
it, the leaderboard keeps tracks apart. See ``docs/protocol.md``, "Tracks".

* :data:`PAPER` (``paper`` v1): the GOMAA-Geo paper's protocol. Per area and each ``C`` of the
  distance set (5 x 5: 4..8, B = 10; 10 x 10: 12..16, B = 20), ``K`` ordered pairs uniform among
  the pairs at distance exactly ``C``; SR = the mean of SR(C) over the distance set. A blind agent
  reaches 0.7967 on 5 x 5 (1.0 at C = 7, 8), so SR there says little about search.
* :data:`SEARCH` (``search`` v1): 8 x 8, B = 14 (the largest distance, so the oracle reaches every
  goal). Per area ``K`` ordered pairs ``(start, goal)``, ``start != goal``, uniform among all
  ordered pairs of distinct cells (the goal is uniform over the area; no stratification by C),
  from a stream seeded by ``(protocol seed, area id, "search")`` alone. The distance set is every
  C that exists (1..14); SR = successes / episodes, pooled, also reported in bins of C
  (1-3, 4-6, 7-9, 10-14). The exact blind optimum is 14 / 63 = 0.2222.

A manifest without a ``protocol.track`` field is a paper-track manifest (every manifest written
before tracks existed, and the default paper manifests, whose bytes stay as they were).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agl_bench.core.errors import ProtocolError, unknown
from agl_bench.core.protocol import Grid, default_budget, default_distances

#: Episode distributions.
PER_DISTANCE = "per-distance"  # K pairs per (area, C), uniform among the pairs at C
UNIFORM_PAIRS = "uniform-pairs"  # K pairs per area, uniform among ordered pairs of distinct cells
#: Aggregations of SR.
MEAN_OVER_C = "mean-over-C"
POOLED = "pooled"
AGGREGATIONS = (MEAN_OVER_C, POOLED)
#: Training-task distributions.
DISTANCE_UNIFORM = "distance-uniform"


@dataclass(frozen=True)
class Track:
    """One protocol: what a manifest's episodes are and how their SR aggregates.

    Attributes:
        name: ``paper`` or ``search``.
        version: The track's version (1); bumped whenever anything below changes.
        grid: The track's grid.
        budget: Its step budget B.
        distances: Its distance set D.
        episodes: The evaluation-episode distribution: ``per-distance`` (K pairs per area and C,
            uniform at each C) or ``uniform-pairs`` (K pairs per area, uniform among all ordered
            pairs of distinct cells).
        aggregation: How SR aggregates: ``mean-over-C`` (the mean of SR(C) over D) or ``pooled``
            (successes / episodes).
        training: The training-task distribution: ``distance-uniform`` or ``uniform-pairs``.
        bins: Bins of C that pooled scores are also reported in, as ``(low, high)``; the last
            bin reaches the largest distance of the run. Empty for the paper track.
        world: The synthetic world version the default manifest of the track is built from.
    """

    name: str
    version: int
    grid: Grid
    budget: int
    distances: tuple[int, ...]
    episodes: str
    aggregation: str
    training: str
    bins: tuple[tuple[int, int], ...] = ()
    world: str = "v1"

    @property
    def pooled(self) -> bool:
        """True when SR is pooled over episodes (the search track)."""
        return self.aggregation == POOLED

    def ref(self) -> dict[str, Any]:
        """``{"name", "version"}``: what manifests and results record."""
        return {"name": self.name, "version": self.version}

    def label(self) -> str:
        """``paper v1``, ``search v1``."""
        return f"{self.name} v{self.version}"

    def budget_for(self, grid: Grid) -> int:
        """The track's budget on ``grid`` (its own grid: :attr:`budget`)."""
        if grid == self.grid:
            return self.budget
        if self.episodes == UNIFORM_PAIRS:
            return grid.max_distance  # the oracle reaches every goal
        return default_budget(grid)

    def distances_for(self, grid: Grid) -> tuple[int, ...]:
        """The track's distance set on ``grid`` (its own grid: :attr:`distances`)."""
        if grid == self.grid:
            return self.distances
        if self.episodes == UNIFORM_PAIRS:
            return grid.distances()
        return default_distances(grid.rows, grid.cols)

    def bins_for(self, distances: Sequence[int]) -> tuple[tuple[int, int], ...]:
        """The bins of C a run over ``distances`` reports, as ``(low, high)``: the track's bins
        that hold one of ``distances`` (their labels stay the track's), the last one extended to
        ``max(distances)`` on a grid with longer distances than the track's."""
        if not self.bins or not distances:
            return ()
        top = max(int(d) for d in distances)
        out = []
        for i, (lo, hi) in enumerate(self.bins):
            hi = max(hi, top) if i == len(self.bins) - 1 else hi
            if any(lo <= int(d) <= hi for d in distances):
                out.append((lo, hi))
        return tuple(out)

    def bin_labels(self, distances: Sequence[int]) -> dict[str, tuple[int, ...]]:
        """Bin label (``1-3``) -> the distances of ``distances`` in it, in bin order."""
        return {
            bin_label(lo, hi): tuple(sorted(int(d) for d in distances if lo <= int(d) <= hi))
            for lo, hi in self.bins_for(distances)
        }

    def aggregate_sr(
        self,
        success: Sequence[bool] | np.ndarray,
        distance: Sequence[int] | np.ndarray,
        distances: Sequence[int],
    ) -> float:
        """The track's SR of episode outcomes (``success`` and ``distance`` per record): pooled,
        successes / records; mean over C, the mean over ``distances`` of each C's SR (a C
        without a record counts 0)."""
        wins = np.asarray(success, dtype=bool)
        if self.aggregation == POOLED:
            return float(wins.mean()) if wins.size else 0.0
        at = np.asarray(distance, dtype=np.int64)
        per_c = [float(wins[at == c].mean()) if (at == c).any() else 0.0 for c in distances]
        return math.fsum(per_c) / len(per_c) if per_c else 0.0

    def pair_weights(self, grid: Grid, distances: Sequence[int] | None = None) -> np.ndarray:
        """``P[s, g]``: the probability of the ordered pair ``(s, g)`` (cell indices) under the
        track's episode distribution restricted to ``distances`` (default: the track's set).

        Paper: C uniform over D, then a pair uniform among the ``N_C`` pairs at C, so
        ``P = 1 / (|D| N_C)``. Search: pairs uniform among those with ``d(s, g)`` in D (all
        ordered pairs of distinct cells when D holds every distance), ``P = 1 / sum N_C``.
        """
        wanted = tuple(distances) if distances is not None else self.distances_for(grid)
        return pair_weights(grid, wanted, self.aggregation)


def bin_label(lo: int, hi: int) -> str:
    """``1-3``; ``5`` for a bin of one distance."""
    return str(lo) if lo == hi else f"{lo}-{hi}"


def pair_weights(grid: Grid, distances: Sequence[int], aggregation: str) -> np.ndarray:
    """The pair-probability matrix of an aggregation (see :meth:`Track.pair_weights`)."""
    if aggregation not in AGGREGATIONS:
        raise unknown("aggregation", aggregation, AGGREGATIONS)
    n = grid.n_cells
    rows, cols = np.divmod(np.arange(n), grid.cols)
    dist = np.abs(rows[:, None] - rows[None, :]) + np.abs(cols[:, None] - cols[None, :])
    wanted = sorted({int(d) for d in distances})
    counts = {d: int((dist == d).sum()) for d in wanted}
    out = np.zeros((n, n))
    total = sum(counts.values())
    for d in wanted:
        if counts[d]:
            share = 1.0 / total if aggregation == POOLED else 1.0 / (len(wanted) * counts[d])
            out[dist == d] = share
    return out


PAPER = Track(
    name="paper",
    version=1,
    grid=Grid(5, 5),
    budget=10,
    distances=(4, 5, 6, 7, 8),
    episodes=PER_DISTANCE,
    aggregation=MEAN_OVER_C,
    training=DISTANCE_UNIFORM,
    bins=(),
    world="v1",
)

SEARCH = Track(
    name="search",
    version=1,
    grid=Grid(8, 8),
    budget=14,
    distances=tuple(range(1, 15)),
    episodes=UNIFORM_PAIRS,
    aggregation=POOLED,
    training=UNIFORM_PAIRS,
    bins=((1, 3), (4, 6), (7, 9), (10, 14)),
    world="v2",
)

#: The tracks this agl-bench knows, by name.
TRACKS: dict[str, Track] = {t.name: t for t in (PAPER, SEARCH)}


def get_track(name: str, version: int | None = None) -> Track:
    """The track of that name (and version, when given)."""
    if name not in TRACKS:
        raise unknown("track", name, TRACKS)
    track = TRACKS[name]
    if version is not None and int(version) != track.version:
        raise ProtocolError(
            f"track {name} v{version} is not known to this agl-bench, which has {track.label()}; "
            f"upgrade agl-bench or rebuild the manifest"
        )
    return track


def track_from(protocol: Mapping[str, Any] | None) -> Track:
    """The track a manifest's or results file's ``protocol`` block records (``track``:
    ``{name, version}``); a block without it is the paper track."""
    ref = (protocol or {}).get("track")
    if ref is None:
        return PAPER
    if isinstance(ref, str):
        return get_track(ref)
    if not isinstance(ref, Mapping) or "name" not in ref:
        raise ProtocolError(f"protocol.track must be {{name, version}}, got {ref!r}")
    return get_track(str(ref["name"]), ref.get("version"))
