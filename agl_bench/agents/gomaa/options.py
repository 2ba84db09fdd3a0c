"""GOMAA-Geo's training options (``agl-bench train --agent gomaa --options JSON``): GASP's, the
planner's (MaskablePPO's, the PPO baseline's :class:`~agl_bench.agents.ppo.PPOOptions`), the
backbone and the stages. One declaration; both stages read it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from agl_bench.agents.ppo import PPOOptions

#: The walks GASP pretrains on (``gasp_walks``): valid moves of B - 1 steps (the default), or the
#: public code's 1..B moves with stay-in-place moves (docs/gomaa.md).
GASP_WALKS = ("valid-fixed", "public")
#: The planner's training episodes (``episode_lengths``): always B steps (the default), or a
#: random length in [C, B] as the public code draws them.
EPISODE_LENGTHS = ("budget", "random")
#: Stages a run trains (``stage``).
STAGES = ("all", "gasp", "planner")
#: Options whose kind is not their default's (a folder or name, a stage): checked by
#: :func:`agl_bench.agents.gomaa.train.gomaa_options`.
FREE = ("stage", "gasp_from", "pretrained")


@dataclass(frozen=True)
class GomaaOptions(PPOOptions):
    """GOMAA-Geo's options. The planner trains with the PPO baseline's settings (the paper's
    alpha 0.5, beta 0.01, clip 0.2, gamma 0.99, 4 epochs per rollout), so the two differ only in
    what they observe. GASP's defaults: the paper used Adam 1e-4, batch 1, 300 epochs on an A100;
    a CPU run needs larger batches and a larger step size to learn in minutes."""

    gasp_steps: int = 3000
    gasp_batch: int = 64
    gasp_lr: float = 5e-4
    gasp_eval_every: int = 0
    backbone: str = "gpt2"
    backbone_config: dict[str, Any] = field(default_factory=dict)
    gasp_walks: str = GASP_WALKS[0]
    episode_lengths: str = EPISODE_LENGTHS[0]
    stage: str = "all"
    gasp_from: str | None = None
    pretrained: str | None = None

    @classmethod
    def checked_defaults(cls) -> dict[str, Any]:
        """The defaults :func:`~agl_bench.agents.options.checked_options` checks kinds by (the
        :data:`FREE` options are checked by hand)."""
        return {k: v for k, v in cls.defaults().items() if k not in FREE}
