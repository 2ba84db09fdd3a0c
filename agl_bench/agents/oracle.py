"""Oracle: a shortest path to the goal. Privileged: it reads the goal position.

It is an upper bound and a check of the environment, not a method: every episode with
``B >= C`` succeeds in exactly ``C`` steps. Results of privileged agents are marked as such and
kept off the ranked leaderboard.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agl_bench.agent_api.base import Agent, BatchView, PrivilegedBatchView
from agl_bench.core.errors import AglError
from agl_bench.core.protocol import DOWN, LEFT, RIGHT, UP


class OracleAgent(Agent):
    """Shortest path; reads the goal position (privileged)."""

    name = "oracle"
    summary = "shortest path to the goal (privileged: reads the goal position)"
    privileged = True
    stochastic = False

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        if "goal_position" not in info:
            raise AglError("the oracle needs a privileged environment (privileged=True)")
        (r, c), (gr, gc) = info["position"], info["goal_position"]
        if gr != r:
            return DOWN if gr > r else UP
        return RIGHT if gc > c else LEFT

    def reset_batch(self, batch: BatchView, seed: int) -> None:
        if not isinstance(batch, PrivilegedBatchView):
            raise AglError("the oracle needs the goal positions (a privileged run)")

    def act_batch(self, batch: BatchView) -> np.ndarray:
        assert isinstance(batch, PrivilegedBatchView)
        d = batch.goal_positions - batch.positions
        vertical = np.where(d[:, 0] > 0, DOWN, UP)
        horizontal = np.where(d[:, 1] > 0, RIGHT, LEFT)
        return np.where(d[:, 0] != 0, vertical, horizontal)
