"""The evaluator: Random against its exact SR, Oracle, batched == gym loop, determinism."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from agl_bench.agents import make_agent
from agl_bench.core.protocol import Grid
from agl_bench.core.specs import Episode
from agl_bench.data.manifest import Manifest
from agl_bench.run.evaluate import evaluate
from agl_bench.score.reference import random_walk_sr


def all_pair_episodes(manifest: Manifest, distance: int, repeats: int) -> list[Episode]:
    """Every ordered pair at ``distance``, ``repeats`` times, spread over the test areas."""
    areas = list(manifest.areas("test"))
    pairs = manifest.grid.pairs_at(distance)
    out = []
    for rep in range(repeats):
        for i, (sr, sc, gr, gc) in enumerate(pairs.tolist()):
            area = areas[(rep + i) % len(areas)]
            out.append(Episode(f"all/{distance}/{rep}/{i}", area, (sr, sc), (gr, gc), distance))
    return out


@pytest.mark.parametrize("distance", [4, 5, 6, 7, 8])
def test_random_sr_matches_the_exact_value(manifest: Manifest, distance: int) -> None:
    n_pairs = len(manifest.grid.pairs_at(distance))
    repeats = math.ceil(20_000 / n_pairs)
    episodes = all_pair_episodes(manifest, distance, repeats)
    assert len(episodes) >= 20_000
    run = evaluate(make_agent("random"), manifest, budget=10, episodes=episodes, trials=1, seed=11)
    measured = np.mean([r["success"] for r in run.records])
    exact = random_walk_sr(manifest.grid, 10, (distance,))[distance]
    se = math.sqrt(exact * (1 - exact) / len(episodes))
    assert abs(measured - exact) < 4 * se, (distance, measured, exact, se)


def test_random_on_the_gym_loop_matches_too(manifest: Manifest) -> None:
    episodes = all_pair_episodes(manifest, 4, 12)  # 1,632 episodes through gymnasium
    run = evaluate(make_agent("random"), manifest, episodes=episodes, trials=1, mode="gym")
    measured = np.mean([r["success"] for r in run.records])
    exact = random_walk_sr(manifest.grid, 10, (4,))[4]
    assert abs(measured - exact) < 4 * math.sqrt(exact * (1 - exact) / len(episodes))


def test_random_acts_only_among_valid_actions(manifest: Manifest) -> None:
    run = evaluate(make_agent("random"), manifest, trials=2)
    grid = manifest.grid
    for record in run.records:
        path = record["path"]
        assert len(path) == record["steps"] + 1
        for a, b in itertools.pairwise(path):
            (r1, c1), (r2, c2) = grid.coords(a), grid.coords(b)
            assert abs(r1 - r2) + abs(c1 - c2) == 1  # never stays in place


def test_oracle_succeeds_in_exactly_c_steps(manifest: Manifest) -> None:
    run = evaluate(make_agent("oracle"), manifest, budget=8)
    assert all(r["success"] and r["steps"] == r["distance"] for r in run.records)
    short = evaluate(make_agent("oracle"), manifest, budget=5)
    assert all(r["success"] == (r["distance"] <= 5) for r in short.records)


def test_batched_and_gym_loop_agree_on_a_deterministic_agent(manifest: Manifest) -> None:
    a = evaluate(make_agent("oracle"), manifest, budget=6, mode="batched")
    b = evaluate(make_agent("oracle"), manifest, budget=6, mode="gym")
    assert a.records == b.records


def test_same_seed_same_records(manifest: Manifest) -> None:
    a = evaluate(make_agent("random"), manifest, trials=2, seed=5)
    b = evaluate(make_agent("random"), manifest, trials=2, seed=5, salt=a.salt)
    c = evaluate(make_agent("random"), manifest, trials=2, seed=6, salt=a.salt)
    assert a.records == b.records and a.records != c.records
    assert a.seeds == [5, 6] and {r["trial"] for r in a.records} == {0, 1}


def test_small_chunks_give_valid_runs(manifest: Manifest) -> None:
    run = evaluate(make_agent("random"), manifest, trials=1, batch_size=7)
    assert len(run.records) == len(manifest.episodes("test"))


def test_text_goals_reach_a_batched_agent(manifest: Manifest) -> None:
    from agl_bench.agent_api.base import BatchView as BatchState
    from agl_bench.agents.random_agent import RandomAgent

    seen: list[object] = []

    class Peek(RandomAgent):
        def reset_batch(self, batch: BatchState, seed: int) -> None:
            super().reset_batch(batch, seed)
            seen.append(batch.goals())
            seen.append(batch.patches())

    evaluate(Peek(), manifest, modality="text", trials=1, distances=(4,))
    texts, patches = seen[0], seen[1]
    assert isinstance(texts, list) and all(isinstance(t, str) and t for t in texts)
    assert isinstance(patches, np.ndarray) and patches.shape[1:] == (32, 32, 3)


def test_ten_by_ten(manifest10_path: Path) -> None:
    from agl_bench.data.manifest import load_manifest

    m = load_manifest(manifest10_path)
    assert m.grid == Grid.square(10) and m.distances == (12, 13, 14, 15, 16)
    run = evaluate(make_agent("oracle"), m, budget=20)
    assert all(r["success"] for r in run.records)
