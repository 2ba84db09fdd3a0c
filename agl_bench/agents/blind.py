"""Blind: the exact blind optimum, a fixed path per start; it never looks at a patch or the goal.

A blind agent knows only its position, the step and the episode distribution (the paper track: C
uniform over the run's distance set, pairs uniform at each C; the search track: ordered pairs
uniform). Its only feedback is the episode ending, so the best
it can do is one fixed (open-loop) action sequence per start cell; this agent plays the optimal
one that :func:`agl_bench.score.reference.blind_reference` computes. Its SR is therefore known
exactly,
and any agent that uses what it sees should beat it (see ``docs/protocol.md``, "The blind
reference").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agl_bench.agent_api.base import Agent
from agl_bench.core.protocol import Grid, default_distances
from agl_bench.core.tracks import get_track
from agl_bench.score.reference import BlindReference, blind_reference


class BlindAgent(Agent):
    """The exact blind optimum: a fixed path per start; never looks."""

    name = "blind"
    summary = "exact blind optimum: a fixed path per start; never looks"
    privileged = False
    stochastic = False

    def setup(self, spec: Any) -> None:
        super().setup(spec)
        grid: Grid = spec.grid
        distances = tuple(getattr(spec, "distances", None) or ()) or default_distances(
            grid.rows, grid.cols
        )
        self.grid = grid
        track = get_track(str(getattr(spec, "track", "paper") or "paper"))
        # The track decides the objective (mean over C, or pooled).
        self.reference: BlindReference = blind_reference(
            grid, int(spec.budget), distances, track=track
        )
        budget = int(spec.budget)
        # (cells, B) table of the open-loop action sequence of every start.
        self.table = np.array(
            [self.reference.actions[k] for k in range(grid.n_cells)], dtype=np.int64
        ).reshape(grid.n_cells, budget)
        self._start = 0
        self._starts = np.zeros(0, dtype=np.int64)

    def config(self) -> dict[str, Any]:
        ref = self.reference
        out: dict[str, Any] = {
            "distances": list(ref.distances),
            "exact": ref.exact,
            "blind_sr_mean": round(ref.mean, 6),
        }
        if ref.objective != "mean-over-C":  # the paper track's config stays as it was
            out["objective"] = ref.objective
        return out

    # -- gym loop ---------------------------------------------------------------------------------
    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        super().reset(observation, info, seed)
        row, col = (int(x) for x in np.asarray(observation["position"]).reshape(2))
        self._start = row * self.grid.cols + col

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        mask = np.asarray(info["action_mask"], dtype=bool)
        step = int(observation["step"])
        if step < self.table.shape[1]:
            action = int(self.table[self._start, step])
            if mask[action]:
                return action
        return int(np.argmax(mask))  # past the sequence (or off it): the first valid action

    # -- batched ----------------------------------------------------------------------------------
    def reset_batch(self, batch: Any, seed: int) -> None:
        positions = np.asarray(batch.positions, dtype=np.int64)
        self._starts = positions[:, 0] * self.grid.cols + positions[:, 1]

    def act_batch(self, batch: Any) -> np.ndarray:
        mask = np.asarray(batch.action_mask, dtype=bool)
        steps = np.asarray(batch.steps, dtype=np.int64)
        inside = steps < self.table.shape[1]
        planned = self.table[self._starts, np.where(inside, steps, 0)]
        rows = np.arange(len(planned))
        ok = inside & mask[rows, planned]
        return np.where(ok, planned, mask.argmax(axis=1))
