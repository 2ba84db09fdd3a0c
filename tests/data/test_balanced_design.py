"""The balanced test design: every pair equally often over a split, so that a public test sample
holds no prior beyond the track's and the blind optimum on it is the exact one."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid
from agl_bench.core.specs import Episode
from agl_bench.core.tracks import PAPER, SEARCH
from agl_bench.data.episodes import draw_balanced_split, draw_track_episodes, pair_counts
from agl_bench.data.manifest import load_manifest, verify_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.score.reference import blind_reference, evaluated_blind

AREAS_48 = [f"a{i:03d}" for i in range(48)]


def _blind_here(episodes: list[Episode], grid: Grid, budget: int, pooled: bool) -> float:
    cells = [np.array([grid.index(*getattr(e, k)) for e in episodes]) for k in ("start", "goal")]
    distances = np.array([e.distance for e in episodes])
    return evaluated_blind(grid, budget, *cells, distances, pooled).overall


def test_48_paper_areas_hold_every_pair_at_each_c_equally_often() -> None:
    grid = Grid(5, 5)
    eps = draw_balanced_split(PAPER, grid, AREAS_48, "test", PAPER.distances, 5, 0)
    assert len(eps) == 48 * 5 * 5
    counts = pair_counts(eps, grid)
    assert {c: v for c, v in counts.items() if c is not None} == {
        4: (120, 2, 2),
        5: (80, 3, 3),
        6: (40, 6, 6),
        7: (16, 15, 15),
        8: (4, 60, 60),
    }
    # The best blind policy for these very episodes is the exact blind optimum (0.7967).
    exact = blind_reference(grid, 10, PAPER.distances).mean
    assert _blind_here(eps, grid, 10, False) == pytest.approx(exact, abs=1e-12)


def test_504_search_areas_at_k8_hold_every_ordered_pair_once() -> None:
    grid = SEARCH.grid
    areas = [f"s{i:03d}" for i in range(504)]
    eps = draw_balanced_split(SEARCH, grid, areas, "test", SEARCH.distances, 8, 0)
    assert pair_counts(eps, grid)[None] == (4032, 1, 1)
    exact = blind_reference(grid, 14, SEARCH.distances, objective="pooled").mean
    assert exact == pytest.approx(14 / 63)
    assert _blind_here(eps, grid, 14, True) == pytest.approx(exact, abs=1e-12)


def test_otherwise_each_pair_appears_floor_or_ceil_times() -> None:
    """50 paper areas (250 slots per C): each pair 2 or 3 times at C = 4 (120 pairs); the blind
    optimum on them exceeds the exact one by 0.006 (independent draws: by 0.044)."""
    grid = Grid(5, 5)
    areas = [f"a{i:03d}" for i in range(50)]
    eps = draw_balanced_split(PAPER, grid, areas, "test", PAPER.distances, 5, 0)
    counts = pair_counts(eps, grid)
    for c, (_, low, high) in counts.items():
        if c is not None:
            assert high - low <= 1
    exact = blind_reference(grid, 10, PAPER.distances).mean
    assert 0 <= _blind_here(eps, grid, 10, False) - exact < 0.01
    independent = [
        e for a in areas for e in draw_track_episodes(PAPER, grid, a, "test", PAPER.distances)
    ]
    assert _blind_here(independent, grid, 10, False) - exact > 0.02


def test_the_design_keeps_the_ids_and_counts_of_independent_draws() -> None:
    grid = Grid(5, 5)
    areas = AREAS_48[:6]
    balanced = draw_balanced_split(PAPER, grid, areas, "val", PAPER.distances, 5, 7)
    independent = [
        e for a in areas for e in draw_track_episodes(PAPER, grid, a, "val", PAPER.distances, 5, 7)
    ]
    assert [e.episode_id for e in balanced] == [e.episode_id for e in independent]
    assert Counter(e.area_id for e in balanced) == Counter(e.area_id for e in independent)
    for e in balanced:
        assert Grid.manhattan(e.start, e.goal) == e.distance and e.start != e.goal
    again = draw_balanced_split(PAPER, grid, areas, "val", PAPER.distances, 5, 7)
    other = draw_balanced_split(PAPER, grid, areas, "val", PAPER.distances, 5, 8)
    assert again == balanced and other != balanced
    search = draw_balanced_split(SEARCH, SEARCH.grid, areas, "val", SEARCH.distances, 5, 7)
    assert [e.episode_id.rsplit("/", 1)[1] for e in search] == [str(i % 5) for i in range(30)]


def test_a_balanced_synthetic_build(tmp_path: Path) -> None:
    builder = SyntheticBuilder(
        grid=5, n_train=1, n_val=1, n_test=48, cell_px=16, version=9, design="balanced"
    )
    path, _ = builder.build(tmp_path, progress=False)
    m = load_manifest(path)
    assert verify_manifest(path).ok
    assert m.design == "balanced" and m.doc["protocol"]["design"] == "balanced"
    assert m.doc["builder"]["params"]["design"] == "balanced"
    counts = pair_counts(m.episodes("test"), m.grid)
    assert all(low == high for c, (_, low, high) in counts.items() if c is not None)
    from agl_bench.leaderboard.evaluated import private_episodes

    private = private_episodes(m, 99).episodes("test")  # the evaluated tier keeps the design
    assert private != m.episodes("test")
    counts = pair_counts(private, m.grid)
    assert all(low == high for c, (_, low, high) in counts.items() if c is not None)
    plain = SyntheticBuilder(grid=5, n_train=1, n_val=1, n_test=2, cell_px=16, version=2)
    assert "design" not in plain.params()  # versions 1 and 2 keep their parameters and hash
    assert SyntheticBuilder(grid=5, n_train=1, n_val=1, n_test=2).design == "balanced"  # v3
    with pytest.raises(AglError, match="episode design"):
        SyntheticBuilder(design="stratified")


@pytest.mark.parametrize("track", [PAPER, SEARCH], ids=["paper", "search"])
def test_the_default_worlds_val_and_test_are_exactly_balanced(track: object) -> None:
    """The default builder's own counts (version 3: 48 paper areas at K = 5; 504 search areas at
    K = 8): every pair exactly equally often in val and in test, so a never-looking agent tuned
    to the public test list (the blind optimum on it) scores the exact blind optimum, no more."""
    from agl_bench.core.tracks import Track

    assert isinstance(track, Track)
    b = SyntheticBuilder(track=track.name)
    grid = Grid.square(b.grid)
    budget, distances = track.budget_for(grid), track.distances_for(grid)
    pooled = track is SEARCH
    exact = blind_reference(grid, budget, distances, **({"objective": "pooled"} if pooled else {}))
    for split, n in (("val", b.n_val), ("test", b.n_test)):
        areas = [f"syn{b.grid}-{i:04d}" for i in range(n)]
        eps = draw_balanced_split(track, grid, areas, split, distances, b.k, b.protocol_seed)
        counts = pair_counts(eps, grid)
        wanted = [None] if pooled else list(distances)
        assert all(counts[c][1] == counts[c][2] for c in wanted), counts
        assert _blind_here(eps, grid, budget, pooled) == pytest.approx(exact.mean, abs=1e-12)
