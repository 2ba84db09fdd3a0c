"""Helpers of the learned-agent tests: a tiny numpy encoder and tiny training runs."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agl_bench.data.manifest import Manifest
from agl_bench.encoders.base import Encoder, l2_normalise


class TinyEncoder(Encoder):
    """Mean colours of a 2 x 2 split of the patch through a seeded random projection."""

    name = "tiny"

    def __init__(self, seed: int = 0, dim: int = 16) -> None:
        self.seed, self._dim = seed, dim
        self.proj = np.random.default_rng(seed).normal(size=(12, dim))

    @property
    def dim(self) -> int:
        return self._dim

    @property
    def encoder_id(self) -> str:
        return hashlib.sha256(f"tiny-{self.seed}-{self._dim}".encode()).hexdigest()

    def config(self) -> dict[str, Any]:
        return {"encoder": self.name, "seed": self.seed, "dim": self._dim}

    def encode_aerial(self, patches: np.ndarray) -> np.ndarray:
        n, h, w, _ = patches.shape
        q = patches.reshape(n, 2, h // 2, 2, w // 2, 3).mean(axis=(2, 4)).reshape(n, 12) / 255.0
        return l2_normalise(q @ self.proj)

    def encode_ground(self, photos: np.ndarray) -> np.ndarray:
        return self.encode_aerial(photos)

    def encode_text(self, texts: Sequence[str]) -> np.ndarray:
        rows = [
            np.random.default_rng(int(hashlib.sha256(t.encode()).hexdigest()[:8], 16)).normal(
                size=self._dim
            )
            for t in texts
        ]
        return l2_normalise(np.array(rows).reshape(len(texts), self._dim))


#: Settings that make each agent train in a second or two on the tiny manifest.
TINY_OPTIONS: dict[str, dict[str, Any]] = {
    "ppo": {"hidden": [32, 32], "n_envs": 8, "n_steps": 16, "batch_size": 64, "n_epochs": 2},
    "airloc": {"embed": 16, "hidden": 16, "episodes_per_update": 16, "pretrain_steps": 20},
    "dit": {"hidden": 16, "layers": 1, "batch": 16, "target_returns": [9]},
    "belief": {"hidden": [16], "batch": 64, "temperatures": [0.5, 1.0]},
    # A tiny GPT-2 and planner: a full two-stage run takes a few seconds on the tiny manifest.
    "gomaa": {
        "backbone_config": {"n_embd": 16, "n_layer": 1, "n_head": 2},
        "gasp_steps": 20,
        "gasp_batch": 16,
        "gasp_eval_every": 20,
        "hidden": [16, 16, 16],
        "n_envs": 8,
        "n_steps": 16,
        "batch_size": 64,
        "n_epochs": 2,
    },
}


def train_tiny(
    agent: str,
    manifest: Manifest,
    encoder: Encoder,
    out: Path,
    steps: int,
    eval_every: int = 0,
    resume: bool = True,
    options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    from agl_bench.agents.training import TrainJob, train_agent

    job = TrainJob(
        agent=agent,
        manifest=manifest,
        out=out,
        steps=steps,
        seed=0,
        encoder=encoder,
        eval_every=eval_every,
        resume=resume,
        progress=False,
        options=dict(TINY_OPTIONS[agent] if options is None else options),
    )
    return train_agent(job)
