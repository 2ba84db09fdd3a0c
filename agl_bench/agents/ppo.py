"""PPO: the GOMAA-Geo paper's PPO baseline (Schulman et al. 2017), on the current observation only.

The policy sees one step's features and nothing of the past: the cached encoder vectors of the
patch under the agent and of the goal, a sinusoidal position feature that tells every cell apart,
and the fraction of the budget spent (:mod:`agl_bench.agents._features`). It is
``sb3_contrib.MaskablePPO`` (stable-baselines3), so invalid actions get zero probability both in
training and at evaluation. Settings follow the paper's planner where it gives them (three
hidden Tanh layers for actor and critic, clip 0.2, gamma 0.99, entropy 0.01, value coefficient
0.5, four epochs per rollout); the learning rate is 3e-4 (the paper's 1e-4 trains too slowly
for a CPU budget of minutes).

Training: distance-uniform tasks on the train split (:class:`~agl_bench.agents.training.
VectorWorld`, 64 episodes at once), the dense reward, the checkpoint selected on val. At
evaluation actions are sampled from the masked policy with the trial's seed (a memoryless greedy
policy gets stuck between two cells).

Reproduce the shipped checkpoint with::

    agl-bench train --agent ppo --steps 172032 --eval-every 28672 --seed 0 \\
        --out agl_bench/agents/checkpoints/ppo
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agl_bench.agents._features import feature_dim
from agl_bench.agents.checkpoint import CheckpointConfig, LearnedAgent, sample_masked
from agl_bench.agents.options import TrainOptions
from agl_bench.agents.training import (
    Selector,
    TrainJob,
    VectorWorld,
    base_config,
    make_encoder_for,
    restore,
)


@dataclass(frozen=True)
class PPOOptions(TrainOptions):
    """MaskablePPO's options (``--options``): the policy's hidden widths and SB3's settings."""

    hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    n_envs: int = 64
    n_steps: int = 32
    batch_size: int = 256
    n_epochs: int = 4
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5


#: The same options as a dict (name -> default).
DEFAULTS: dict[str, Any] = PPOOptions.defaults()


def _spaces(config: CheckpointConfig) -> tuple[Any, Any]:
    from gymnasium import spaces

    dim = feature_dim(config.embed_dim)
    return spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float32), spaces.Discrete(4)


def _policy_kwargs(config: CheckpointConfig) -> dict[str, Any]:
    import torch

    hidden = list(config.model["hidden"])
    return {"net_arch": {"pi": hidden, "vf": hidden}, "activation_fn": torch.nn.Tanh}


class PPOAgent(LearnedAgent):
    """MaskablePPO on the current observation (the paper's PPO baseline)."""

    name = "ppo"
    summary = "PPO (MaskablePPO) on the current observation only; trained checkpoint"
    stochastic = True

    @classmethod
    def build(cls, config: CheckpointConfig) -> Any:
        from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

        obs_space, act_space = _spaces(config)
        return MaskableActorCriticPolicy(
            obs_space, act_space, lambda _: 0.0, **_policy_kwargs(config)
        )

    def logits(self, features: np.ndarray) -> np.ndarray:
        import torch

        policy = self.model
        with torch.no_grad():
            x = torch.as_tensor(features, dtype=torch.float32)
            latent = policy.mlp_extractor.forward_actor(policy.extract_features(x))
            return policy.action_net(latent).numpy()

    def decide(self, features: np.ndarray, mask: np.ndarray, steps: np.ndarray) -> np.ndarray:
        return sample_masked(self.logits(features), mask, self.rng)


def vec_env(world: VectorWorld) -> Any:
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnv

    dim = world.features().shape[1]
    # Each episode's return and length so far (world.ep_return, ep_length): SB3 logs
    # rollout/ep_rew_mean, ep_len_mean and success_rate from the "episode" and "is_success" infos
    # of ended episodes. Kept on the world, so that a resumed run's state carries them.
    world.ep_return[:] = 0.0
    world.ep_length[:] = 0

    class WorldVecEnv(VecEnv):
        """A stable-baselines3 VecEnv over a :class:`VectorWorld` (auto-reset, action masks,
        Monitor-style episode infos)."""

        def __init__(self) -> None:
            obs = spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float32)
            super().__init__(world.n, obs, spaces.Discrete(4))
            self._actions = np.zeros(world.n, dtype=np.int64)

        def reset(self) -> Any:
            world.reset(np.ones(world.n, dtype=bool))
            return world.features()

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions, dtype=np.int64)

        def step_wait(self) -> Any:
            reward, terminated, truncated = world.step(self._actions)
            done = terminated | truncated
            world.ep_return += reward
            world.ep_length += 1
            infos: list[dict[str, Any]] = [{} for _ in range(world.n)]
            if done.any():
                final = world.features()
                for i in np.flatnonzero(done):
                    infos[i]["terminal_observation"] = final[i]
                    infos[i]["episode"] = {
                        "r": round(float(world.ep_return[i]), 6),
                        "l": int(world.ep_length[i]),
                    }
                    infos[i]["is_success"] = bool(terminated[i])
                world.ep_return[done] = 0.0
                world.ep_length[done] = 0
                world.reset(done)
            return world.features(), reward, done, infos

        def close(self) -> None:
            pass

        def action_masks(self) -> np.ndarray:
            return world.action_mask()

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            if attr_name == "action_masks":
                return [self.action_masks] * world.n
            if attr_name == "render_mode":
                return [None] * world.n
            raise AttributeError(attr_name)

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            raise AttributeError(attr_name)

        def env_method(
            self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any
        ) -> list[Any]:
            if method_name == "action_masks":
                return list(world.action_mask())
            raise AttributeError(method_name)

        def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
            return [False] * world.n

    return WorldVecEnv()


def maskable_ppo(
    world: Any, opts: PPOOptions, policy_kwargs: dict[str, Any], seed: int, device: str
) -> Any:
    """sb3-contrib's MaskablePPO on a training world, with the settings in ``opts``."""
    from sb3_contrib import MaskablePPO

    return MaskablePPO(
        "MlpPolicy",
        vec_env(world),
        learning_rate=opts.learning_rate,
        n_steps=opts.n_steps,
        batch_size=opts.batch_size,
        n_epochs=opts.n_epochs,
        gamma=opts.gamma,
        gae_lambda=opts.gae_lambda,
        clip_range=opts.clip_range,
        ent_coef=opts.ent_coef,
        vf_coef=opts.vf_coef,
        policy_kwargs=policy_kwargs,
        seed=seed,
        device=device,
        verbose=0,
    )


def learn_selecting_on_val(
    model: Any,
    job: TrainJob,
    start: int,
    every: int,
    selector: Any,
    module: Any,
    after_chunk: Any = None,
    world: Any = None,
    saved: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train ``model`` in chunks of ``every`` steps up to ``job.steps``; after each chunk the
    selector evaluates ``module`` on val and keeps the best (and the resumable last) state, with
    the random state of the run and of its training ``world``, so that a run resumed from
    ``saved`` goes on as the uninterrupted one."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from agl_bench.agents.training import random_state, restore_random

    class Progress(BaseCallback):
        """Moves the run's progress bar after every rollout."""

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            selector.advance(int(self.model.num_timesteps))

    # SB3's own scalars (train/*, rollout/*, time/*) go to the run's TensorBoard and CSV logs.
    model.set_logger(selector.monitor.logger)
    step = start
    torch.manual_seed(job.seed + start)
    restore_random(saved, job.out, world, sb3=model)

    def resumable() -> dict[str, Any]:
        return {"optimizer": model.policy.optimizer.state_dict(), **random_state(world, sb3=model)}

    while step < job.steps:
        chunk = min(every, job.steps - step)
        model.learn(
            max(chunk, 1), reset_num_timesteps=False, progress_bar=False, callback=Progress()
        )
        step = int(model.num_timesteps)
        selector.checkpoint(step, module, resumable)
        if after_chunk is not None:
            after_chunk()
    return dict(selector.finish(step))


def train(job: TrainJob) -> dict[str, Any]:
    """Train MaskablePPO; see the module docs. ``job.steps`` counts environment steps."""

    opts = PPOOptions.from_options(job.agent, job.options)
    encoder = make_encoder_for(job)
    base = base_config(job, encoder, {"hidden": list(opts.hidden)})
    selector = Selector(
        job, base, lambda cfg: PPOAgent(model=model.policy, config=cfg, encoder=encoder)
    )
    saved = selector.resume()
    start = int(saved["step"]) if saved else 0
    world = VectorWorld.from_split(
        encoder,
        job.manifest,
        "train",
        job.budget,
        opts.n_envs,
        np.random.default_rng([job.seed, start]),
    )
    rollout = opts.n_envs * opts.n_steps
    model = maskable_ppo(world, opts, _policy_kwargs(base), job.seed + start, "cpu")
    if saved:
        restore(saved, model.policy, model.policy.optimizer, job.out)
        model.num_timesteps = start
    every = job.eval_every or max(rollout, (job.steps // 10) // rollout * rollout)
    return learn_selecting_on_val(
        model, job, start, every, selector, model.policy, world=world, saved=saved
    )
