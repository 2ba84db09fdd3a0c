"""Agents for the fault tests: they behave as Random, except that one kills its own process."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from agl_bench.agent_api.base import BatchView
from agl_bench.agents.random_agent import RandomAgent


class KillOnceAgent(RandomAgent):
    """Random, but the first process to reach its third step anywhere dies (``os._exit``), once:
    ``marker`` records that it happened, so the restarted worker runs through."""

    name = "kill-once"

    def __init__(self, marker: str) -> None:
        self.marker = Path(marker)
        self.calls = 0

    def act_batch(self, batch: BatchView) -> np.ndarray:
        self.calls += 1
        if self.calls == 3 and not self.marker.exists():
            self.marker.write_text(str(os.getpid()), encoding="utf-8")
            os._exit(1)  # a killed worker: no exception, no clean-up
        return super().act_batch(batch)

    def config(self) -> dict[str, Any]:
        return {}
