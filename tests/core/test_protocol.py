"""Every rule of the protocol's grid, moves and rewards."""

from __future__ import annotations

import numpy as np
import pytest

from agl_bench.core.errors import ProtocolError
from agl_bench.core.protocol import (
    DOWN,
    LEFT,
    REWARD_CLOSER,
    REWARD_GOAL,
    REWARD_OTHER,
    REWARD_STAY_OR_REVISIT,
    RIGHT,
    UP,
    Grid,
    check_budget,
    check_modality,
    default_distances,
    dense_reward,
    parse_distances,
    sparse_reward,
    squared_distance,
    step_batch,
    step_one,
)

G = Grid.square(5)


def test_cell_index_is_row_major_and_invertible() -> None:
    assert G.index(0, 0) == 0
    assert G.index(1, 0) == 5
    assert G.index(4, 4) == 24
    for k in range(G.n_cells):
        assert G.index(*G.coords(k)) == k


def test_action_numbering_matches_the_public_code() -> None:
    assert (UP, RIGHT, DOWN, LEFT) == (0, 1, 2, 3)
    assert G.move(2, 2, UP)[:2] == (1, 2)
    assert G.move(2, 2, RIGHT)[:2] == (2, 3)
    assert G.move(2, 2, DOWN)[:2] == (3, 2)
    assert G.move(2, 2, LEFT)[:2] == (2, 1)


@pytest.mark.parametrize(
    ("cell", "mask"),
    [
        ((0, 0), [False, True, True, False]),
        ((0, 4), [False, False, True, True]),
        ((4, 0), [True, True, False, False]),
        ((4, 4), [True, False, False, True]),
        ((2, 2), [True, True, True, True]),
        ((0, 2), [False, True, True, True]),
    ],
)
def test_action_mask(cell: tuple[int, int], mask: list[bool]) -> None:
    assert G.action_mask(*cell).tolist() == mask


def test_invalid_move_stays_in_place() -> None:
    assert G.move(0, 0, UP) == (0, 0, False)
    assert G.move(0, 0, LEFT) == (0, 0, False)
    assert G.move(4, 4, DOWN) == (4, 4, False)
    assert G.move(4, 4, RIGHT) == (4, 4, False)
    assert G.move(0, 0, DOWN) == (1, 0, True)


def test_bad_action_and_cells_are_refused() -> None:
    with pytest.raises(ProtocolError, match="action"):
        G.move(0, 0, 4)
    with pytest.raises(ProtocolError, match="outside"):
        G.index(5, 0)
    with pytest.raises(ProtocolError, match="grid needs rows >= 2"):
        Grid(1, 5)


def test_pairs_at_distance_are_complete_and_exact() -> None:
    total = 0
    for d in G.distances():
        pairs = G.pairs_at(d)
        assert (np.abs(pairs[:, 0] - pairs[:, 2]) + np.abs(pairs[:, 1] - pairs[:, 3]) == d).all()
        total += len(pairs)
    assert total == 25 * 24  # every ordered pair of distinct cells, once
    assert G.distances() == tuple(range(1, 9))
    assert len(G.pairs_at(8)) == 4  # the four corner-to-corner pairs


@pytest.mark.parametrize("distance", [0, 9, -1])
def test_impossible_distance(distance: int) -> None:
    with pytest.raises(ProtocolError, match=r"impossible on a 5x5 grid.*1\.\.8"):
        G.check_distance(distance)


def test_distance_sets() -> None:
    assert default_distances(5) == (4, 5, 6, 7, 8)
    assert default_distances(10) == (12, 13, 14, 15, 16)
    assert parse_distances("4-8") == (4, 5, 6, 7, 8)
    assert parse_distances("8,4, 6") == (4, 6, 8)
    with pytest.raises(ProtocolError, match="4-8"):
        parse_distances("four")
    with pytest.raises(ProtocolError):
        parse_distances("8-4")


def test_budget_and_modality_checks() -> None:
    check_budget(1)
    for bad in (0, -3):
        with pytest.raises(ProtocolError, match="budget"):
            check_budget(bad)
    with pytest.raises(ProtocolError, match="Did you mean 'aerial'"):
        check_modality("areal")


class TestDenseRewardOrder:
    """Rules in order: goal +2; stay or revisit -1; closer +1; otherwise -1."""

    def test_goal(self) -> None:
        assert dense_reward(True, True, False, 1, 0) == REWARD_GOAL == 2.0

    def test_goal_on_a_revisited_cell_still_pays_goal(self) -> None:
        # The goal rule is checked before the revisit rule.
        assert dense_reward(True, True, True, 1, 0) == 2.0

    def test_invalid_move(self) -> None:
        assert dense_reward(False, False, True, 4, 4) == REWARD_STAY_OR_REVISIT == -1.0

    def test_closer_move_onto_a_visited_cell_is_punished(self) -> None:
        # Closer (+1) would apply, but the revisit rule comes first.
        assert dense_reward(False, True, True, 5, 2) == -1.0

    def test_closer(self) -> None:
        assert dense_reward(False, True, False, 5, 2) == REWARD_CLOSER == 1.0

    def test_farther_or_equal(self) -> None:
        assert dense_reward(False, True, False, 2, 5) == REWARD_OTHER == -1.0
        assert dense_reward(False, True, False, 2, 2) == -1.0

    def test_euclidean_not_manhattan(self) -> None:
        # (0,0)->(0,1) with goal (3,3): squared distance 18 -> 13, closer.
        assert dense_reward(False, True, False, 18, 13) == 1.0


def test_sparse_reward() -> None:
    assert sparse_reward(True) == 1.0
    assert sparse_reward(False) == 0.0


def test_vector_kernel_matches_the_rule_list() -> None:
    """The one rule list, checked case by case against the protocol's order."""
    import itertools as it

    from agl_bench.core.protocol import dense_rewards

    for reached, moved, revisit, closer in it.product([False, True], repeat=4):
        old, new = (5, 2) if closer else (2, 5)
        got = float(dense_rewards(*(np.array([v]) for v in (reached, moved, revisit, old, new)))[0])
        want = 2.0 if reached else (-1.0 if (not moved or revisit) else (1.0 if closer else -1.0))
        assert got == want, (reached, moved, revisit, closer)


def test_apply_actions_and_masks_agree() -> None:
    from agl_bench.core.protocol import action_masks, apply_actions

    grid = Grid(3, 4)
    cells = np.array([(r, c) for r in range(3) for c in range(4)])
    for action in range(4):
        new, valid = apply_actions(grid, cells, np.full(len(cells), action))
        assert (valid == action_masks(grid, cells)[:, action]).all()
        assert (new[~valid] == cells[~valid]).all()
        assert (np.abs(new[valid] - cells[valid]).sum(axis=1) == 1).all()


def test_path_problem_names_what_is_wrong() -> None:
    from agl_bench.core.protocol import path_problem

    grid = Grid.square(5)
    assert path_problem(grid, [0, 1, 2], (0, 0), (0, 2), 10) is None
    assert path_problem(grid, [0, 0, 1], (0, 0), (0, 2), 10) is None  # stayed at the border
    assert "stays at the border" in str(path_problem(grid, [6, 6], (1, 1), (0, 2), 10))
    assert "goes on after" in str(path_problem(grid, [0, 1, 2], (0, 0), (0, 1), 10))
    assert "starts at" in str(path_problem(grid, [1, 2], (0, 0), (0, 2), 10))
    assert "budget" in str(path_problem(grid, [0, 1, 0, 1], (0, 0), (4, 4), 2))
    assert "goes from" in str(path_problem(grid, [0, 2], (0, 0), (4, 4), 10))


def _one_step(
    grid: Grid,
    pos: tuple[int, int],
    goal: tuple[int, int],
    action: int,
    steps: int,
    limit: int,
    seen: set[tuple[int, int]],
) -> tuple[tuple[int, int], bool, int, bool, bool, float]:
    """The rules written out for one episode, from the scalar forms (PROTOCOL.md's order)."""
    r, c, valid = grid.move(pos[0], pos[1], action)
    new = (r, c)
    reached = new == goal
    reward = dense_reward(
        reached, valid, new in seen, squared_distance(pos, goal), squared_distance(new, goal)
    )
    return new, valid, steps + 1, reached, not reached and steps + 1 >= limit, reward


def test_step_batch_follows_the_rules_episode_by_episode() -> None:
    """The one transition (env, evaluator, trainers) against the rules written for one episode:
    2,000 random states on a 4 x 6 grid, live and finished rows mixed, per-row limits."""
    grid = Grid(4, 6)
    rng = np.random.default_rng(0)
    n = 2000
    pos = np.stack([rng.integers(0, 4, n), rng.integers(0, 6, n)], axis=1)
    goals = np.stack([rng.integers(0, 4, n), rng.integers(0, 6, n)], axis=1)
    actions = rng.integers(0, 4, n)
    steps = rng.integers(0, 8, n)
    limit = rng.integers(1, 9, n)
    live = rng.random(n) < 0.8
    visited = rng.random((n, grid.n_cells)) < 0.3
    visited[np.arange(n), pos[:, 0] * 6 + pos[:, 1]] = True
    seen_before, pos_before, steps_before = visited.copy(), pos.copy(), steps.copy()
    got = step_batch(
        grid, pos, goals, actions, steps, limit, live=live, visited=visited, reward="dense"
    )
    assert got.positions is pos and got.steps is steps  # updated in place
    pos, steps = pos_before, steps_before
    assert got.reward is not None and got.revisit is not None
    for i in range(n):
        if not live[i]:
            assert tuple(got.positions[i]) == tuple(pos[i]) and got.steps[i] == steps[i]
            assert not got.terminated[i] and not got.truncated[i]
            continue
        seen = {grid.coords(k) for k in np.flatnonzero(seen_before[i])}
        want = _one_step(
            grid,
            tuple(pos[i]),
            tuple(goals[i]),
            int(actions[i]),
            int(steps[i]),
            int(limit[i]),
            seen,
        )
        new, valid, count, reached, truncated, reward = want
        assert tuple(got.positions[i]) == new and bool(got.valid[i]) == valid
        assert got.steps[i] == count and bool(got.terminated[i]) == reached
        assert bool(got.truncated[i]) == truncated and float(got.reward[i]) == reward
        assert bool(got.revisit[i]) == (new in seen) and visited[i, new[0] * 6 + new[1]]
    assert got.done.tolist() == (got.terminated | got.truncated).tolist()
    assert (got.terminated & got.truncated).sum() == 0


def test_step_batch_sparse_reward_and_bad_requests() -> None:
    grid = Grid.square(3)

    def one(steps: int = 0) -> dict[str, np.ndarray]:
        return {
            "positions": np.array([[0, 0]], dtype=np.int64),
            "goals": np.array([[0, 1]]),
            "steps": np.array([steps], dtype=np.int64),
        }

    got = step_batch(grid, actions=np.array([RIGHT]), limit=5, reward="sparse", **one())
    assert got.terminated.tolist() == [True] and got.reward is not None
    assert got.reward.tolist() == [1.0] and got.revisit is None
    with pytest.raises(ProtocolError, match="needs the visited cells"):
        step_batch(grid, actions=np.array([RIGHT]), limit=5, reward="dense", **one())
    with pytest.raises(ProtocolError, match="reward must be"):
        step_batch(grid, actions=np.array([RIGHT]), limit=5, reward="shaped", **one())  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="int64 array"):
        step_batch(grid, actions=np.array([RIGHT]), limit=5, **{**one(), "positions": [[0, 0]]})  # type: ignore[arg-type]
    # The last step of the budget: truncated unless it reaches the goal.
    assert step_batch(grid, actions=np.array([DOWN]), limit=5, **one(4)).truncated.tolist() == [
        True
    ]
    assert step_batch(grid, actions=np.array([RIGHT]), limit=5, **one(4)).truncated.tolist() == [
        False
    ]


def test_step_one_is_step_batch_for_one_episode() -> None:
    """The environment's scalar step, remembered per case, against the rules written for one
    episode on 3,000 random states (every case of a 3 x 4 grid several times over)."""
    grid = Grid(3, 4)
    rng = np.random.default_rng(1)
    cells = [(r, c) for r in range(3) for c in range(4)]
    for _ in range(3000):
        pos, goal = cells[rng.integers(12)], cells[rng.integers(12)]
        seen = {cells[k] for k in np.flatnonzero(rng.random(12) < 0.4)} | {pos}
        action, steps, limit = int(rng.integers(4)), int(rng.integers(0, 6)), 6
        want = _one_step(grid, pos, goal, action, steps, limit, set(seen))
        kept = set(seen)
        got = step_one(grid, pos, goal, action, steps, limit, kept, "dense")
        assert got == want and kept == seen | {want[0]}
        sparse = step_one(grid, pos, goal, action, steps, limit, set(seen), "sparse")
        assert sparse[:5] == want[:5] and sparse[5] == (1.0 if want[3] else 0.0)
