"""The exact random-walk reference, checked against the protocol's table and brute force."""

from __future__ import annotations

import itertools

import pytest

from agl_bench.core.protocol import ACTION_DELTAS, Grid
from agl_bench.score.reference import hit_probabilities, random_walk_sr, transition_matrix

PROTOCOL_TABLE = {4: 0.1446, 5: 0.0736, 6: 0.0544, 7: 0.0220, 8: 0.0177}


def test_matches_the_protocol_table() -> None:
    sr = random_walk_sr(Grid.square(5), 10, (4, 5, 6, 7, 8))
    for c, value in PROTOCOL_TABLE.items():
        assert round(sr[c], 4) == value


def test_transition_matrix_is_stochastic_over_valid_moves() -> None:
    m = transition_matrix(Grid.square(5))
    assert m.sum(axis=1) == pytest.approx(1.0)
    assert m[0, 1] == m[0, 5] == 0.5  # a corner has two valid moves
    assert m[12].max() == 0.25  # the centre has four


def _brute_force(grid: Grid, start: tuple[int, int], goal: tuple[int, int], budget: int) -> float:
    """Enumerate every action sequence of the valid-action walk (independent of the DP)."""
    total = 0.0
    frontier = [(start, 1.0)]
    for _ in range(budget):
        nxt = []
        for (r, c), p in frontier:
            moves = [
                (r + int(dr), c + int(dc))
                for dr, dc in ACTION_DELTAS
                if 0 <= r + dr < grid.rows and 0 <= c + dc < grid.cols
            ]
            for cell in moves:
                if cell == goal:
                    total += p / len(moves)
                else:
                    nxt.append((cell, p / len(moves)))
        frontier = nxt
    return total


def test_dp_equals_path_enumeration_on_a_small_grid() -> None:
    grid = Grid(3, 4)
    probs = hit_probabilities(grid, 6)
    cells = list(itertools.product(range(3), range(4)))
    for s, g in itertools.product(cells, cells):
        if s != g:
            expected = _brute_force(grid, s, g, 6)
            assert probs[grid.index(*s), grid.index(*g)] == pytest.approx(expected, abs=1e-12)
