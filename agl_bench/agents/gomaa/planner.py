"""The GOMAA-Geo planner stage: PPO on the frozen GASP latent of the last token.

What was chosen, and why: ``sb3_contrib.MaskablePPO``, not a hand-written PPO. GASP is frozen in
this stage, so the planner's observation *is* the GASP latent of the last token of the episode's
history; :class:`LatentWorld` (a :class:`~agl_bench.agents.training.VectorWorld` that keeps each
episode's history) computes it once per environment step and hands it to MaskablePPO as a plain
vector observation. The policy is then MaskablePPO's own actor-critic MLP (three hidden layers,
Tanh, as in the paper), and MaskablePPO applies the action mask both when acting and inside the
PPO ratio and entropy (the public code masks only when acting). Running the transformer inside
a features extractor over a padded history would give the same policy but re-run the frozen
transformer in every PPO epoch.

Settings follow the paper: value coefficient alpha 0.5, entropy coefficient beta 0.01, clip 0.2,
gamma 0.99, the old policy refreshed every 4 epochs (``n_epochs = 4`` per rollout); tasks are
the track's training tasks on the train split (distance-uniform on the paper track), the reward
dense (or sparse for ``gomaa-sparse``), and the
checkpoint is selected on val. One deviation: Adam at 3e-4 instead of 1e-4 (the same choice as
the PPO baseline, so that training fits a CPU budget of minutes).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agl_bench.agents.gomaa.gasp import position_features
from agl_bench.agents.training import VectorWorld
from agl_bench.core.protocol import Grid, sparse_rewards
from agl_bench.data.episodes import TaskSampler


class LatentWorld(VectorWorld):
    """A :class:`VectorWorld` whose features are the frozen GASP latent of each episode's history.

    Args:
        cells, goal_cells, grid, budget, n, rng, sampler: As for :class:`VectorWorld`.
        gasp: The frozen GASP model.
        context: ``full`` (the whole history) or ``current`` (goal and current cell only).
        reward: ``dense`` (the protocol's) or ``sparse`` (+1 on reaching the goal, else 0).
        device: Torch device of ``gasp``.
    """

    def __init__(
        self,
        cells: np.ndarray,
        goal_cells: np.ndarray,
        grid: Grid,
        budget: int,
        n: int,
        rng: np.random.Generator,
        gasp: Any = None,
        context: str = "full",
        reward: str = "dense",
        device: str = "cpu",
        sampler: TaskSampler | None = None,
    ) -> None:
        self.gasp, self.context, self.reward_kind, self.device = gasp, context, reward, device
        self.obs_hist = np.zeros((n, budget + 1, cells.shape[-1]), dtype=np.float32)
        self.pos_hist = np.zeros((n, budget + 1, 2), dtype=np.int64)
        self.act_hist = np.zeros((n, budget), dtype=np.int64)
        self.dirty = np.ones(n, dtype=bool)
        self.latents: np.ndarray | None = None
        super().__init__(cells, goal_cells, grid, budget, n, rng, sampler=sampler)

    def _record(self, idx: np.ndarray) -> None:
        t = self.steps[idx]
        self.obs_hist[idx, t] = self.cells[self.area[idx], self.pos[idx, 0], self.pos[idx, 1]]
        self.pos_hist[idx, t] = self.pos[idx]
        self.dirty[idx] = True

    def reset(self, which: np.ndarray) -> None:
        super().reset(which)
        self._record(np.flatnonzero(which))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        actions = np.asarray(actions, dtype=np.int64)
        everyone = np.arange(self.n)
        self.act_hist[everyone, np.minimum(self.steps, self.budget - 1)] = actions
        reward, terminated, truncated = super().step(actions)
        self._record(everyone)
        if self.reward_kind == "sparse":
            reward = sparse_rewards(terminated)
        return reward, terminated, truncated

    def features(self) -> np.ndarray:
        import torch

        idx = np.flatnonzero(self.dirty)
        if self.latents is None or len(idx):
            if self.latents is None:
                idx = np.arange(self.n)
            t = self.steps[idx]
            goal = torch.as_tensor(self.goal_vec[idx], device=self.device)
            if self.context == "current":
                obs = self.obs_hist[idx, t][:, None]
                pos = self.pos_hist[idx, t][:, None]
                acts = np.zeros((len(idx), 0), dtype=np.int64)
                where = np.zeros(len(idx), dtype=np.int64)
            else:
                length = int(t.max()) + 1
                obs, pos = self.obs_hist[idx, :length], self.pos_hist[idx, :length]
                acts, where = self.act_hist[idx, : max(length - 1, 0)], t
            feats = position_features(pos, self.grid.rows, self.grid.cols)
            with torch.no_grad():
                lat = self.gasp.observation_latents(
                    goal,
                    torch.as_tensor(obs, device=self.device),
                    torch.as_tensor(feats, device=self.device),
                    torch.as_tensor(acts, device=self.device),
                )
                picked = lat[torch.arange(len(idx)), torch.as_tensor(where)].float().cpu().numpy()
            if self.latents is None:
                self.latents = np.zeros((self.n, picked.shape[1]), dtype=np.float32)
            self.latents[idx] = picked
            self.dirty[idx] = False
        return self.latents.copy()


def train_planner(
    job: Any, encoder: Any, gasp_config: Any, gasp_state: dict[str, Any], device: str
) -> dict[str, Any]:
    """Train the planner on the frozen GASP of ``gasp_config``/``gasp_state`` into ``job.out``;
    ``job.steps`` counts environment steps. Returns the training record."""
    import torch

    from agl_bench.agents.gomaa.agent import VARIANTS, gomaa_network, make_family_agent
    from agl_bench.agents.gomaa.options import FREE, GomaaOptions
    from agl_bench.agents.ppo import learn_selecting_on_val, maskable_ppo
    from agl_bench.agents.training import Selector, base_config, restore

    opts = GomaaOptions.from_options(job.agent, job.options, free=FREE)
    variant = VARIANTS[job.agent]
    model_cfg = {
        "stage": "planner",
        "gasp": gasp_config.model["gasp"],
        "planner": {
            "hidden": [int(h) for h in opts.hidden],
            "context": variant["context"],
            "reward": variant["reward"],
        },
        "gasp_trained": gasp_config.train.get("steps"),
        "gasp_val_sr": gasp_config.train.get("val_sr"),
    }
    base = base_config(job, encoder, model_cfg)
    gasp_only = gomaa_network(gasp_config).to(device)
    gasp_only.load_state_dict(gasp_state)
    gasp = gasp_only.gasp.eval()
    for p in gasp.parameters():
        p.requires_grad_(False)

    selector = Selector(
        job, base, lambda cfg: make_family_agent(job.agent, net, cfg, encoder, device)
    )
    saved = selector.resume()
    start = int(saved["step"]) if saved else 0
    train = VectorWorld.from_split(
        encoder, job.manifest, "train", job.budget, 1, np.random.default_rng(0)
    )
    world = LatentWorld(
        train.cells,
        train.goal_cells,
        job.manifest.grid,
        job.budget,
        opts.n_envs,
        np.random.default_rng([job.seed, start]),
        gasp=gasp,
        context=str(variant["context"]),
        reward=str(variant["reward"]),
        device=device,
        sampler=train.sampler,  # the manifest's track's training tasks
    )
    if opts.episode_lengths == "random":
        # The public code's planner episodes: a random length in [C, B] (docs/gomaa.md).
        world.random_lengths = True
        world.reset(np.ones(world.n, dtype=bool))
    rollout = opts.n_envs * opts.n_steps
    policy_kwargs = {
        "net_arch": {
            "pi": model_cfg["planner"]["hidden"],
            "vf": model_cfg["planner"]["hidden"],
        },
        "activation_fn": torch.nn.Tanh,
    }
    model = maskable_ppo(world, opts, policy_kwargs, job.seed + start, device)
    net = gomaa_network(base).to(device)
    net.gasp = gasp
    net.planner = model.policy
    if saved:
        restore(saved, net, model.policy.optimizer, job.out)
        model.num_timesteps = start
    every = job.eval_every or max(rollout, (job.steps // 8) // rollout * rollout)
    return learn_selecting_on_val(
        model, job, start, every, selector, net, net.gasp.eval, world=world, saved=saved
    )
