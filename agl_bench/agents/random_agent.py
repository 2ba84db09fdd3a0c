"""Random: uniform over the valid actions of the current cell (the paper's Random baseline).

Its exact success ratio is known in closed form by dynamic programming
(:func:`agl_bench.score.reference.random_walk_sr`), which makes it the toolkit's self-check.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agl_bench.agent_api.base import Agent, BatchView


class RandomAgent(Agent):
    """Uniform over the valid actions of the current cell."""

    name = "random"
    summary = "uniform over valid actions (exact SR known by dynamic programming)"
    stochastic = True

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        return int(self.rng.choice(np.asarray(info["action_mask"])[None])[0])

    def reset_batch(self, batch: BatchView, seed: int) -> None:
        self.rng = batch.rng  # one stream per episode: independent of batching and order

    def act_batch(self, batch: BatchView) -> np.ndarray:
        return self.rng.choice(batch.action_mask)
