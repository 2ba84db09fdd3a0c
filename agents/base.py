"""The agent plug-in API.

An agent is any object with this shape (structural typing: subclassing :class:`Agent` is optional
but gives sensible defaults)::

    class MyAgent:
        name = "my-agent"          # registry name
        privileged = False         # True if it reads info["goal_position"] (results mark it)
        stochastic = True          # True: run T trials with seeds 0..T-1

        def setup(self, spec: TaskSpec) -> None: ...          # once per run
        def reset(self, observation, info, seed: int) -> None: ...  # once per episode
        def act(self, observation, info) -> int: ...           # one action in 0..3

and optionally, to run many episodes at once in the batched evaluator::

        def reset_batch(self, batch: BatchState, seed: int) -> None: ...
        def act_batch(self, batch: BatchState) -> np.ndarray: ...  # (n,) actions

``observation`` and ``info`` are exactly what ``gymnasium.make("agl_bench/AGL-v0")`` returns.
Agents must act among ``info["action_mask"]``; an invalid action is counted, not refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from agl_bench.protocol import Grid

if TYPE_CHECKING:
    pass


@dataclass(frozen=True)
class TaskSpec:
    """What an agent may know about a run before it starts.

    Attributes:
        grid: The agent's grid.
        budget: Step budget B.
        modality: Goal modality (``aerial``, ``ground``, ``text``).
        patch_shape: ``(h, w, 3)`` of an observed patch.
        manifest_id: Id of the manifest evaluated on.
        manifest_sha256: Its content hash.
    """

    grid: Grid
    budget: int
    modality: str
    patch_shape: tuple[int, int, int]
    manifest_id: str
    manifest_sha256: str


@runtime_checkable
class AgentProtocol(Protocol):
    """The minimal shape every agent has."""

    name: str
    privileged: bool
    stochastic: bool

    def setup(self, spec: TaskSpec) -> None: ...

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None: ...

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int: ...


class Agent:
    """Convenience base class with default ``setup``, ``reset`` and ``config``."""

    name: ClassVar[str] = "agent"
    summary: ClassVar[str] = ""
    privileged: ClassVar[bool] = False
    stochastic: ClassVar[bool] = True
    #: Goal modalities the agent can use; others are reported as not applicable.
    modalities: ClassVar[tuple[str, ...]] = ("aerial", "ground", "text")

    def setup(self, spec: TaskSpec) -> None:
        self.spec = spec

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        raise NotImplementedError

    def config(self) -> dict[str, Any]:
        """Settings recorded in results (JSON only)."""
        return {}


def supports_batch(agent: object) -> bool:
    """True when the agent implements both batched methods."""
    return callable(getattr(agent, "act_batch", None)) and callable(
        getattr(agent, "reset_batch", None)
    )
