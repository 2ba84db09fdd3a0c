"""Gymnasium wrappers.

:class:`EmbeddingObservation` swaps the pixel observations of ``agl_bench/AGL-v0`` for cached
embeddings: ``patch`` becomes the ``(dim,)`` float32 vector of the cell under the agent and
``goal`` the vector of the goal description (aerial patch, ground photo or text), all in the
encoder's one space. Every vector comes from the on-disk
:class:`~agl_bench.data.cache.EmbeddingCache`,
which the wrapper fills on first use; a second run encodes nothing.

Example::

    env = EmbeddingObservation(gymnasium.make("agl_bench/AGL-v0", manifest=m), "default")
    obs, info = env.reset(seed=0)
    obs["patch"].shape, obs["goal"].shape   # (256,), (256,)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agl_bench.core.errors import AglError
from agl_bench.data.cache import EmbeddingCache, SplitEmbeddings


class EmbeddingObservation(gym.ObservationWrapper[dict[str, Any], int, dict[str, Any]]):
    """Replace ``patch`` and ``goal`` pixels (or text) with cached unit vectors.

    Args:
        env: An ``agl_bench/AGL-v0`` environment (wrapped or not).
        encoder: An :class:`~agl_bench.encoders.base.Encoder`, or an encoder spec such as
            ``"default"`` (built with :func:`~agl_bench.encoders.base.make_encoder`).
        cache_root: Cache folder (default: ``$AGL_BENCH_HOME/embeddings``).
        progress: Show a progress bar while the cache is filled (on by default: a first
            embedding of a split takes minutes on a CPU; nothing shows when it is cached).
    """

    def __init__(
        self,
        env: gym.Env[dict[str, Any], int],
        encoder: Any = "default",
        cache_root: str | Path | None = None,
        progress: bool = True,
    ) -> None:
        super().__init__(env)
        from agl_bench.run.env import AGLEnv

        base = env.unwrapped
        if not isinstance(base, AGLEnv):
            raise AglError(
                f"EmbeddingObservation wraps agl_bench/AGL-v0 environments, got "
                f"{type(base).__name__}; make one with gymnasium.make('agl_bench/AGL-v0', ...)"
            )
        if isinstance(encoder, str):
            from agl_bench.encoders.base import make_encoder

            encoder = make_encoder(encoder)
        self.base = base
        self.encoder = encoder
        self.cache = EmbeddingCache(encoder, cache_root, progress=progress)
        self.embeddings = SplitEmbeddings(self.cache, base.manifest, base.split, base.modality)
        vec = spaces.Box(-1.0, 1.0, (self.embeddings.dim,), dtype=np.float32)
        inner: Any = base.observation_space
        self.observation_space = spaces.Dict(
            {
                "patch": vec,
                "goal": vec,
                "position": inner["position"],
                "step": inner["step"],
            }
        )
        self._goal: np.ndarray | None = None
        self._goal_task: Any = None

    def action_masks(self) -> np.ndarray:
        """The valid actions at the current cell (for sb3-contrib's ``MaskablePPO``)."""
        return self.base.action_masks()

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        task = self.base.task
        if task is not self._goal_task:
            self._goal = self.embeddings.goal(task)
            self._goal_task = task
        r, c = (int(v) for v in observation["position"])
        wr, wc = task.window
        return {
            "patch": self.embeddings.patch(task.area_id, r + wr, c + wc),
            "goal": np.array(self._goal, dtype=np.float32),
            "position": observation["position"],
            "step": observation["step"],
        }
