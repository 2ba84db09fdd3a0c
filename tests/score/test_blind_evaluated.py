"""The blind reference on the evaluated episodes, and the normalized mean.

A fixed list of episodes is a prior of its own: the best blind policy for exactly those pairs can
beat the distribution's blind optimum on them. Results carry that optimum beside the exact one and
normalize against the larger; the aggregate is normalized as D4RL does,
``(mean SR - mean blind) / (1 - mean blind)`` over every C.
"""

from __future__ import annotations

import itertools
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from agl_bench.core.protocol import Grid
from agl_bench.core.tracks import SEARCH
from agl_bench.score.reference import (
    blind_episode_sr,
    blind_reference,
    distinct_episodes,
    episode_weights,
    evaluated_blind,
    normalized,
    normalizing_blind,
    reference_section,
    score_blind,
)
from agl_bench.score.scoring import score
from agl_bench.score.tables import results_table


def _episodes(grid: Grid, pairs: list[tuple[int, int]]) -> list[Any]:
    out = []
    for s, g in pairs:
        start, goal = grid.coords(s), grid.coords(g)
        d = abs(start[0] - goal[0]) + abs(start[1] - goal[1])
        out.append(SimpleNamespace(start=start, goal=goal, distance=d))
    return out


def _arrays(grid: Grid, eps: list[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    starts = np.array([grid.index(*e.start) for e in eps])
    goals = np.array([grid.index(*e.goal) for e in eps])
    return starts, goals, np.array([e.distance for e in eps])


def _all_pairs(grid: Grid, distances: tuple[int, ...], times: int = 1) -> list[tuple[int, int]]:
    pairs = []
    for c in distances:
        for r0, c0, r1, c1 in grid.pairs_at(c):
            pairs += [(int(r0) * grid.cols + int(c0), int(r1) * grid.cols + int(c1))] * times
    return pairs


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("pooled", [False, True])
def test_the_episode_optimum_is_at_least_the_distribution_optimum_on_them(
    seed: int, pooled: bool
) -> None:
    grid, budget, distances = Grid(3, 4), 5, (2, 3, 4)
    rng = np.random.default_rng(seed)
    every = _all_pairs(grid, distances)
    pick = rng.choice(len(every), size=12, replace=True)
    eps = _episodes(grid, [every[i] for i in pick])
    starts, goals, cs = _arrays(grid, eps)
    exact = (
        blind_reference(grid, budget, distances, objective="pooled")
        if pooled
        else blind_reference(grid, budget, distances)
    )
    ev = evaluated_blind(grid, budget, starts, goals, cs, pooled)
    assert ev.exact and ev.upper is None
    if pooled:
        on_them = blind_episode_sr(exact, grid, starts, goals)
    else:
        per_c = [blind_episode_sr(exact, grid, starts[cs == c], goals[cs == c]) for c in set(cs)]
        on_them = sum(per_c) / len(per_c)
    assert ev.overall >= on_them - 1e-12
    # And it is the best over every open-loop policy: brute force over all paths per start.
    weights = episode_weights(grid, starts, goals, cs, pooled)
    best = 0
    for s in range(grid.n_cells):
        if not weights[s].any():
            continue
        top = 0
        for actions in itertools.product(range(4), repeat=budget):
            row, col = grid.coords(s)
            seen = set()
            for a in actions:
                row, col, _ = grid.move(row, col, a)
                seen.add(grid.index(row, col))
            top = max(top, sum(int(weights[s, g]) for g in seen))
        best += top
    assert ev.overall == pytest.approx(best / weights.sum(), abs=1e-12)


@pytest.mark.parametrize("times", [1, 3])
def test_on_the_whole_distribution_the_two_agree_exactly(times: int) -> None:
    """A balanced design (every pair at each C equally often) weighs each pair as the
    distribution does: the same optimum, the same policy, the same split over C."""
    grid, budget, distances = Grid.square(5), 10, (4, 5, 6, 7, 8)
    eps = _episodes(grid, _all_pairs(grid, distances, times))
    section = reference_section(grid, budget, distances, eps)
    assert section["blind_sr_evaluated_mean"] == section["blind_sr_mean"] == 0.796667
    assert section["blind_sr_evaluated"] == section["blind_sr"]
    assert section["blind_evaluated_exact"] is True
    # The bar: on a balanced design the printed value is at most 0.005 above the exact.
    assert section["blind_sr_evaluated_mean"] - section["blind_sr_mean"] <= 0.005
    assert section["normalized_against"] == {"sr": section["blind_sr"], "mean": 0.796667}


def test_on_the_whole_search_distribution_the_two_agree_exactly() -> None:
    grid, budget = Grid(4, 4), 6
    distances = grid.distances()
    eps = _episodes(grid, _all_pairs(grid, distances))
    section = reference_section(grid, budget, distances, eps, track=SEARCH)
    assert section["blind_sr_evaluated_pooled"] == section["blind_sr_pooled"]
    assert section["blind_sr_evaluated"] == section["blind_sr"]
    assert section["blind_sr_evaluated_bins"] == section["blind_sr_bin_optimum"]
    # Each bin's own optimum is at least the split of the one pooled policy in that bin.
    for label, value in section["blind_sr_bins"].items():
        assert section["blind_sr_bin_optimum"][label] >= value - 1e-12
    assert section["normalized_against"]["bins"] == section["blind_sr_bin_optimum"]
    assert "upper bound per bin" in section["note"]


def test_a_list_one_blind_path_covers_scores_one_and_leaves_normalized_undefined() -> None:
    grid = Grid(3, 3)
    # From (0, 0): right, right, down, down passes through every goal below.
    eps = _episodes(grid, [(0, 1), (0, 2), (0, 5), (0, 8), (0, 2)])
    starts, goals, cs = _arrays(grid, eps)
    ev = evaluated_blind(grid, 4, starts, goals, cs, pooled=True)
    assert ev.overall == 1.0 and ev.exact
    section = reference_section(grid, 4, (1, 2, 3, 4), eps, track=SEARCH)
    assert section["blind_sr_evaluated_pooled"] == 1.0
    assert section["normalized_against"]["pooled"] == 1.0
    assert normalized(1.0, section["normalized_against"]["pooled"]) is None
    records = [
        {"distance": e.distance, "success": True, "steps": e.distance, "final_distance": 0,
         "trial": 0, "episode_id": f"e{i}", "area_id": "a"}
        for i, e in enumerate(eps)
    ]  # fmt: skip
    m = score(records, (1, 2, 3, 4), track=SEARCH, **score_blind(section))
    assert m["normalized"] is None and m["normalized_ci_low"] is None
    assert all(b["normalized"] is None for b in m["per_bin"].values())


def test_paper_weights_count_every_c_equally() -> None:
    grid = Grid.square(5)
    eps = _episodes(grid, [(0, 24), (0, 4), (0, 4), (1, 9)])  # C = 8 once, C = 4 three times
    starts, goals, cs = _arrays(grid, eps)
    w = episode_weights(grid, starts, goals, cs, pooled=False)
    assert w.dtype == np.int64 and w[0, 24] == 3 and w[0, 4] == 2 and w[1, 9] == 1
    assert w[0, 24] == w[0, 4] + w[1, 9]  # each C weighs lcm (3) in all
    ev = evaluated_blind(grid, 10, starts, goals, cs)
    assert ev.overall == pytest.approx(sum(ev.sr.values()) / 2)


def test_normalized_scores_use_the_larger_reference() -> None:
    grid, budget, distances = Grid.square(5), 10, (4, 5, 6)
    # A list a blind agent can learn: one pair per start at C = 4, nothing covered by chance.
    eps = _episodes(grid, [(0, 4), (6, 18), (12, 0), (0, 20), (2, 14), (3, 19)])
    section = reference_section(grid, budget, distances, eps)
    against = normalizing_blind(section)
    for c in section["blind_sr_evaluated"]:
        assert against["sr"][c] == max(section["blind_sr"][c], section["blind_sr_evaluated"][c])
    assert against["mean"] == max(section["blind_sr_mean"], section["blind_sr_evaluated_mean"])
    assert section["blind_sr_evaluated_mean"] > section["blind_sr_mean"]  # a learnt list wins
    assert section["normalized_against"]["mean"] == round(against["mean"], 6)


def test_the_normalized_mean_on_numbers() -> None:
    def rec(area: int, d: int, ok: bool) -> dict[str, Any]:
        return {"distance": d, "success": ok, "steps": d, "final_distance": 0 if ok else 1,
                "trial": 0, "episode_id": f"a{area}/C{d}", "area_id": f"a{area}"}  # fmt: skip

    records = [rec(a, 4, a % 2 == 0) for a in range(20)]  # SR(4) = 0.5
    records += [rec(a, 5, a % 5 != 0) for a in range(20)]  # SR(5) = 0.8
    records += [rec(a, 6, True) for a in range(20)]  # SR(6) = 1.0
    blind = {4: 0.3, 5: 0.6, 6: 1.0}
    m = score(records, (4, 5, 6), blind=blind)
    mean_sr, mean_blind = (0.5 + 0.8 + 1.0) / 3, (0.3 + 0.6 + 1.0) / 3
    assert m["normalized"] == pytest.approx((mean_sr - mean_blind) / (1 - mean_blind), abs=1e-6)
    # Not the mean over the C where blind < 1.
    assert m["normalized"] != pytest.approx(((0.5 - 0.3) / 0.7 + (0.8 - 0.6) / 0.4) / 2, abs=1e-3)
    lo = (m["sr_ci_low"] - mean_blind) / (1 - mean_blind)
    assert m["normalized_ci_low"] == pytest.approx(lo, abs=1e-5)
    given = score(records, (4, 5, 6), blind=blind, blind_mean=0.7)
    assert given["normalized"] == pytest.approx((mean_sr - 0.7) / 0.3, abs=1e-6)
    assert score(records, (4, 5, 6), blind={4: 0.3, 5: 0.6})["normalized"] is None  # C = 6?


def test_a_bound_records_its_lower_value_and_upper_bound() -> None:
    grid = Grid.square(5)
    eps = _episodes(grid, _all_pairs(grid, (4, 5)))[::7]
    starts, goals, cs = _arrays(grid, eps)
    ev = evaluated_blind(grid, 10, starts, goals, cs, max_states=0, beam=1)
    full = evaluated_blind(grid, 10, starts, goals, cs)
    assert not ev.exact and full.exact
    assert ev.upper is not None and ev.upper >= full.overall - 1e-9 >= ev.overall - 1e-9
    assert not ev.reference.exact and "bound" in ev.reference.method


def test_rescoring_recomputes_the_same_reference_from_the_records() -> None:
    grid, budget, distances = Grid.square(5), 10, (4, 5, 6, 7, 8)
    every = _all_pairs(grid, distances)
    rng = np.random.default_rng(1)
    eps = _episodes(grid, [every[i] for i in rng.choice(len(every), 30)])
    records = [
        {"episode_id": f"test/a/C{e.distance}/{i}", "area_id": "a", "distance": e.distance,
         "start": list(e.start), "goal": list(e.goal), "trial": t, "success": bool(i % 2),
         "steps": budget, "final_distance": 1}
        for t in range(2) for i, e in enumerate(eps)
    ]  # fmt: skip
    assert len(distinct_episodes(records)) == len(eps)
    section = reference_section(grid, budget, distances, eps)
    again = reference_section(grid, budget, distances, distinct_episodes(records))
    assert again == section


def test_the_table_prints_both_columns() -> None:
    grid, budget, distances = Grid.square(5), 10, (4, 5, 6, 7, 8)
    eps = _episodes(grid, [(0, 4), (6, 18), (0, 5), (0, 24), (0, 20), (12, 0), (2, 14)])
    reference = reference_section(grid, budget, distances, eps)
    records = [
        {"episode_id": f"e{i}", "area_id": "a", "distance": e.distance, "trial": 0,
         "success": True, "steps": e.distance, "final_distance": 0}
        for i, e in enumerate(eps)
    ]  # fmt: skip
    metrics = score(records, distances, **score_blind(reference))
    doc = {
        "protocol": {"grid": {"rows": 5, "cols": 5}, "budget": budget, "distances": [*distances]},
        "metrics": metrics,
        "reference": reference,
    }
    text = results_table(doc)
    assert "blind (exact)" in text and "blind (these episodes)" in text
    mean_row = next(line for line in text.splitlines() if line.startswith("mean"))
    assert f"{reference['blind_sr_evaluated_mean']:.4f}" in mean_row
    assert f"{reference['blind_sr_mean']:.4f}" in mean_row
