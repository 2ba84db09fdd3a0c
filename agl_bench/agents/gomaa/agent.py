"""The GOMAA-Geo agents: ``gomaa`` and the paper's ablations, one checkpoint format for all.

A checkpoint (``config.json`` + ``model.safetensors``, :mod:`agl_bench.agents.checkpoint`) holds
the GASP model (``gasp.*`` tensors) and, after the planner stage, the planner (``planner.*``: a
``MaskableActorCriticPolicy``). ``config.model`` says which: ``stage`` (``gasp`` or
``planner``), ``gasp`` (backbone, ``mask_goal``, position feature) and ``planner`` (``hidden``,
``context``, ``reward``).

| agent | GASP | planner | context | reward |
|---|---|---|---|---|
| ``gomaa`` | goal token | PPO | full history | dense |
| ``mask-gomaa`` | ``gomaa``'s; goal hidden from attention at test | PPO | full history | dense |
| ``gomaa-goalblind`` | goal token masked (pretrained so too) | PPO | full history | dense |
| ``llm-geo`` | goal token | none: argmax of the GASP head | full history | - |
| ``gomaa-sparse`` | goal token | PPO | full history | sparse |
| ``gomaa-nohistory`` | goal token | PPO | goal + current cell | dense |

Every agent acts only among valid actions, runs in the batched evaluator (a key/value cache per
batch, so each step feeds two tokens) and in the gym loop, and is deterministic given the seed.
The planner agents sample from the masked softmax policy (5 trials); ``llm-geo`` is greedy
(1 trial). Positions are relative to the grid, so a 5 x 5 checkpoint also runs on 10 x 10; the
encoder must be the one the checkpoint was trained with.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from agl_bench.agent_api.base import EpisodeRandom, TaskSpec
from agl_bench.agents.checkpoint import (
    CheckpointConfig,
    LearnedAgent,
    check_encoder,
    sample_masked,
)
from agl_bench.core.errors import CheckpointError

#: Variant settings by agent name.
VARIANTS: dict[str, dict[str, Any]] = {
    "gomaa": {"mask_goal": False, "planner": True, "context": "full", "reward": "dense"},
    "mask-gomaa": {
        "mask_goal": False,
        "hide_goal_at_test": True,
        "planner": True,
        "context": "full",
        "reward": "dense",
    },
    "gomaa-goalblind": {"mask_goal": True, "planner": True, "context": "full", "reward": "dense"},
    "llm-geo": {"mask_goal": False, "planner": False, "context": "full", "reward": None},
    "gomaa-sparse": {"mask_goal": False, "planner": True, "context": "full", "reward": "sparse"},
    "gomaa-nohistory": {
        "mask_goal": False,
        "planner": True,
        "context": "current",
        "reward": "dense",
    },
}


def planner_spaces(width: int) -> tuple[Any, Any]:
    from gymnasium import spaces

    return spaces.Box(-np.inf, np.inf, (width,), dtype=np.float32), spaces.Discrete(4)


def planner_policy(width: int, hidden: list[int]) -> Any:
    """The planner: actor and critic MLPs (Tanh) on the ``width``-long GASP latent.

    Built only to receive a checkpoint's tensors, so SB3's orthogonal initialisation (QR
    decompositions, about 2 s on 2 CPU cores, all overwritten by the load) is skipped.
    """
    import torch
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

    obs_space, act_space = planner_spaces(width)
    return MaskableActorCriticPolicy(
        obs_space,
        act_space,
        lambda _: 0.0,
        net_arch={"pi": list(hidden), "vf": list(hidden)},
        activation_fn=torch.nn.Tanh,
        ortho_init=False,
    )


def gomaa_network(config: CheckpointConfig, load_pretrained: bool = False) -> Any:
    """The container module (``.gasp``, ``.planner`` or None) a checkpoint's tensors load into."""
    from torch import nn

    from agl_bench.agents.gomaa.gasp import gasp_network

    class GomaaNet(nn.Module):
        def __init__(self, gasp: Any, planner: Any) -> None:
            super().__init__()
            self.gasp = gasp
            self.planner = planner

    gasp = gasp_network(config.embed_dim, config.model["gasp"], load_pretrained)
    planner = None
    if config.model.get("stage") == "planner":
        planner = planner_policy(gasp.width, list(config.model["planner"]["hidden"]))
    return GomaaNet(gasp, planner)


class GomaaAgent(LearnedAgent):
    """GOMAA-Geo: GASP transformer over the history, PPO planner on its latent (Sarkar et al.)."""

    name = "gomaa"
    summary = "GOMAA-Geo: GASP-pretrained GPT-2 over the history + PPO planner; trained checkpoint"
    stochastic = True
    modalities = ("aerial", "ground", "text")
    #: Shipped checkpoint folder name (under agl_bench/agents/checkpoints/).
    shipped: ClassVar[str] = "gomaa"
    #: Acts from the planner (True) or from the GASP head (False).
    uses_planner: ClassVar[bool] = True
    #: The agent a usable checkpoint was trained as (None: this agent's own name).
    checkpoint_agent: ClassVar[str | None] = None
    #: Mask the goal token out of attention at test time (Mask-GOMAA).
    hide_goal: ClassVar[bool] = False
    #: Episodes per chunk of the batched evaluator (:func:`agl_bench.run.evaluate.evaluate`):
    #: bounded, so that the key/value cache and the activations stay in the CPU's caches.
    eval_batch_size: ClassVar[int] = 1024
    #: Stop computing episodes that have ended (False: the first release's behaviour, kept for
    #: ``benchmarks/bench_gomaa.py``; the records are the same either way).
    drop_finished: ClassVar[bool] = True

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        model: Any = None,
        config: CheckpointConfig | None = None,
        encoder: Any = None,
        device: str = "cpu",
    ) -> None:
        self.device = device
        super().__init__(checkpoint, model, config, encoder)

    def mismatch_reason(self) -> str:
        source = self.ckpt_config.model.get("gasp", {}).get("backbone", {}).get("pretrained")
        if source:
            return (
                f"the backbone is rebuilt from pretrained={source!r}, which now holds another "
                f"model than the one it was trained from"
            )
        return super().mismatch_reason()

    def loaded(self) -> None:
        if self.checkpoint_folder is not None:  # an in-memory (training) model stays put
            self.model = self.model.to(self.device)
        self._set_context_mode()

    def _set_context_mode(self) -> None:
        self.context_mode = (
            str(self.ckpt_config.model["planner"]["context"])
            if self.uses_planner
            else VARIANTS[self.name]["context"]
        )

    def check_config(self, where: str) -> None:
        folder = where
        c = self.ckpt_config
        if c.agent not in VARIANTS:
            raise CheckpointError(
                f"checkpoint {folder} is for agent {c.agent!r}, not a GOMAA-Geo agent; run it "
                f"with --agent {c.agent}"
            )
        if self.uses_planner and c.model.get("stage") != "planner":
            raise CheckpointError(
                f"checkpoint {folder} holds only the GASP stage (no planner); run it with "
                f"--agent llm-geo, or train the planner with `agl-bench train --agent {c.agent} "
                f'--options \'{{"stage": "planner"}}\'`'
            )
        if self.uses_planner and c.agent != (self.checkpoint_agent or self.name):
            raise CheckpointError(
                f"checkpoint {folder} was trained as {c.agent!r}, not {self.name!r}; run it with "
                f"--agent {c.agent}, or train one with `agl-bench train --agent {self.name}`"
            )

    @classmethod
    def build(cls, config: CheckpointConfig) -> Any:
        return gomaa_network(config)

    # -- agent API ---------------------------------------------------------------------------------
    def setup(self, spec: TaskSpec) -> None:
        """Any grid is accepted (positions are relative to it); the encoder must match."""
        from agl_bench.agents._features import Featuriser

        self.follow_track(spec)
        self.spec = spec
        if self._encoder is None:
            from agl_bench.encoders.base import make_encoder

            self._encoder = make_encoder(self.ckpt_config.encoder, device="cpu")
        check_encoder(self.ckpt_config, self._encoder, self.where)
        same = (
            self.featuriser is not None
            and self.featuriser.modality == spec.modality
            and self.featuriser.grid == spec.grid
        )
        if not same:
            self.featuriser = Featuriser(self._encoder, spec.grid, spec.budget, spec.modality)

    def config(self) -> dict[str, Any]:
        doc = super().config()
        doc["variant"] = {**VARIANTS[self.name], "context": self.context_mode}
        return doc

    def _begin(self, goals: np.ndarray) -> None:
        from agl_bench.agents.gomaa.gasp import Context

        self.context = Context(
            self.model.gasp,
            goals,
            self.spec.grid,
            self.context_mode,
            self.device,
            hide_goal=self.hide_goal,
        )

    def logits(self, latent: Any) -> np.ndarray:
        """``(n, 4)`` action scores from ``(n, width)`` latents."""
        import torch

        with torch.no_grad():
            if not self.uses_planner:
                return self.model.gasp.head(latent).cpu().numpy()
            policy = self.model.planner
            feats = policy.extract_features(latent.to(policy.device))
            return policy.action_net(policy.mlp_extractor.forward_actor(feats)).cpu().numpy()

    def _choose(self, logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return sample_masked(logits, mask, self.rng if self.stochastic else None)

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        self.rng = EpisodeRandom([seed])
        d = int(self.ckpt_config.embed_dim)
        self._begin(self.featuriser.single(observation)[:, d : 2 * d])
        self._last = np.array([-1])

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        d = int(self.ckpt_config.embed_dim)
        patch = self.featuriser.single(observation)[:, :d]
        pos = np.asarray(observation["position"], dtype=np.int64).reshape(1, 2)
        latent = self.context.latent(patch, pos, self._last)
        mask = np.asarray(info["action_mask"], dtype=bool).reshape(1, 4)
        action = self._choose(self.logits(latent), mask)
        self._last = action
        return int(action[0])

    def reset_batch(self, batch: Any, seed: int) -> None:
        self.rng = batch.rng
        self._rows = np.arange(batch.n)  # the episodes of the batch the context still holds
        self._begin(self.featuriser.batch_goals(batch))

    def act_batch(self, batch: Any) -> np.ndarray:
        """Actions of the episodes still running; the context drops the ones that ended (their
        actions are ignored, 0 is returned for them). Every episode's random stream advances
        as before, so the records are those of running every episode to the budget."""
        rows = np.flatnonzero(batch.active) if self.drop_finished else np.arange(batch.n)
        actions = np.zeros(batch.n, dtype=np.int64)
        if len(rows) == 0:
            return actions
        if len(rows) < len(self._rows):  # ended episodes never run again: rows <= _rows
            self.context.select(np.searchsorted(self._rows, rows))
            self._rows = rows
        patches = self.featuriser.batch_patches(batch)[rows]
        latent = self.context.latent(patches, batch.positions[rows], batch.last_actions[rows])
        logits = self.logits(latent)
        mask = batch.action_mask[rows]
        rng = self.rng if self.stochastic else None
        actions[rows] = sample_masked(logits, mask, rng, rows=rows)
        return actions


class MaskGomaaAgent(GomaaAgent):
    """Mask-GOMAA, as the paper and its public code run it: the trained ``gomaa`` checkpoint
    with the goal token masked out of attention at test time (nothing retrained)."""

    name = "mask-gomaa"
    summary = "ablation (paper): trained GOMAA-Geo with the goal token masked at test time"
    shipped = "gomaa"
    checkpoint_agent = "gomaa"
    hide_goal = True


class GoalBlindGomaaAgent(GomaaAgent):
    """A goal-blind GOMAA-Geo: GASP pretrained and the planner trained with the goal token
    replaced by a learned mask vector (another ablation than the paper's Mask-GOMAA)."""

    name = "gomaa-goalblind"
    summary = "ablation: GOMAA-Geo retrained with the goal token masked (GASP and planner)"
    shipped = "gomaa-goalblind"


class SparseGomaaAgent(GomaaAgent):
    """Sparse-GOMAA ablation: the planner trained with the sparse reward."""

    name = "gomaa-sparse"
    summary = "ablation: GOMAA-Geo planner trained with the sparse reward"
    shipped = "gomaa-sparse"


class NoHistoryGomaaAgent(GomaaAgent):
    """No-history ablation: the transformer's context is masked to the goal and current cell."""

    name = "gomaa-nohistory"
    summary = "ablation: GOMAA-Geo with the context masked to the goal and the current cell"
    shipped = "gomaa-nohistory"


class LlmGeoAgent(GomaaAgent):
    """LLM-Geo ablation: no planner; greedy on the GASP head among valid actions."""

    name = "llm-geo"
    summary = "ablation: GASP head only, no planner (greedy among valid actions)"
    stochastic = False
    shipped = "gomaa"
    uses_planner = False


AGENT_CLASSES: dict[str, type[GomaaAgent]] = {
    cls.name: cls
    for cls in (
        GomaaAgent,
        MaskGomaaAgent,
        GoalBlindGomaaAgent,
        SparseGomaaAgent,
        NoHistoryGomaaAgent,
        LlmGeoAgent,
    )
}


def make_family_agent(
    name: str, model: Any, config: CheckpointConfig, encoder: Any, device: str = "cpu"
) -> GomaaAgent:
    """An agent of the family around an in-memory model (used for selection on val)."""
    return AGENT_CLASSES[name](model=model, config=config, encoder=encoder, device=device)
