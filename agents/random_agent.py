"""Random: uniform over the valid actions of the current cell (the paper's Random baseline).

Its exact success ratio is known in closed form by dynamic programming
(:func:`agl_bench.reference.random_walk_sr`), which makes it the toolkit's self-check.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agl_bench.agents.base import Agent
from agl_bench.evaluate import BatchState


class RandomAgent(Agent):
    """Uniform over the valid actions of the current cell."""

    name = "random"
    summary = "uniform over valid actions (exact SR known by dynamic programming)"
    stochastic = True

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        valid = np.flatnonzero(info["action_mask"])
        return int(valid[self.rng.integers(len(valid))])

    def reset_batch(self, batch: BatchState, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act_batch(self, batch: BatchState) -> np.ndarray:
        # The argmax of uniform noise over the valid actions is uniform among them.
        noise = self.rng.random(batch.action_mask.shape, dtype=np.float32)
        noise[~batch.action_mask] = -1.0
        return noise.argmax(axis=1)
