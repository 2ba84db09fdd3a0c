"""The shared features and the vectorised training world agree with the environment."""

from __future__ import annotations

import numpy as np

from agl_bench.agents._features import position_features
from agl_bench.agents.training import VectorWorld
from agl_bench.core.protocol import Grid
from agl_bench.run.env import AGLEnv


def test_position_features_tell_every_cell_apart() -> None:
    for n in (5, 10):
        grid = Grid.square(n)
        cells = np.array([(r, c) for r in range(n) for c in range(n)])
        feats = position_features(cells, grid)
        assert len({tuple(np.round(f, 6)) for f in feats}) == n * n
        # The flaw of the public GOMAA-Geo feature: first and last column must differ.
        assert not np.allclose(feats[0], feats[n - 1])


def test_vector_world_matches_the_environment(tiny_manifest, tiny_encoder) -> None:
    rng = np.random.default_rng(0)
    world = VectorWorld.from_split(tiny_encoder, tiny_manifest, "train", 10, 1, rng)
    env = AGLEnv(tiny_manifest, split="train", budget=10)
    area_ids = list(tiny_manifest.areas("train"))
    for _ in range(30):
        task = {
            "area_id": area_ids[int(world.area[0])],
            "start": tuple(world.pos[0]),
            "goal": tuple(world.goal[0]),
        }
        _, info = env.reset(options={"task": task})
        while True:
            assert np.array_equal(world.action_mask()[0], info["action_mask"])
            action = int(rng.integers(4))
            _, reward, term, trunc, info = env.step(action)
            w_reward, w_term, w_trunc = world.step(np.array([action]))
            assert (float(w_reward[0]), bool(w_term[0]), bool(w_trunc[0])) == (reward, term, trunc)
            assert tuple(world.pos[0]) == info["position"]
            if term or trunc:
                break
        world.reset(np.ones(1, dtype=bool))
