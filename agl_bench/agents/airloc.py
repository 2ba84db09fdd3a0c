"""AiRLoc (Pirinen et al. 2022, "Aerial View Goal Localization with Reinforcement Learning"):
an LSTM policy over the history of what the agent has seen, trained with REINFORCE.

As in AiRLoc:

* a **patch embedder** first pretrained, on its own, on the adjacent-patch direction task
  (Doersch et al. 2015): given two neighbouring cells of a train area, predict in which of the
  8 directions the second lies; it embeds both the patch under the agent and the goal patch;
* a **position encoding** of the agent's cell, sinusoidal, here one that tells every cell apart
  (:func:`agl_bench.agents._features.position_features`);
* an **LSTM** over the sequence of steps (embedded patch, embedded goal, position), whose state is
  the agent's memory, and a linear policy head; invalid actions get zero probability;
* **REINFORCE** (policy gradient on discounted returns), the embedder fine-tuned with the policy;
* **aerial goals only**: for text or ground-level goals the evaluator reports "not applicable",
  as the GOMAA-Geo paper does.

Deviations from the public AiRLoc code, each for this benchmark or for a CPU budget:

1. The embedder reads the frozen benchmark encoder's cell vector (the same input every baseline
   gets), not raw pixels through its own ResNet; pretraining and RL train an MLP on top.
2. Rewards are the benchmark's dense reward (PROTOCOL.md), not AiRLoc's own reward shaping, and
   episodes have no STOP action (success on arrival), since the protocol has none.
3. The return baseline is the batch mean return at each step (no learned critic), returns are
   normalised, and an entropy bonus (0.01) is added; gamma is 0.9 over the 10-step budget.
4. Sizes are small (embedder 128, LSTM 128) so that training takes minutes on two CPU cores.

Reproduce the shipped checkpoint with::

    agl-bench train --agent airloc --steps 100000 --seed 0 --out agl_bench/agents/checkpoints/airloc
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from agl_bench.agents._features import position_dim
from agl_bench.agents.checkpoint import CheckpointConfig, LearnedAgent, sample_masked
from agl_bench.agents.options import TrainOptions
from agl_bench.agents.training import (
    Selector,
    TrainJob,
    VectorWorld,
    base_config,
    make_encoder_for,
    random_state,
    restore,
    restore_random,
)


@dataclass(frozen=True)
class AirLocOptions(TrainOptions):
    """AiRLoc's options (``--options``): the network, REINFORCE and the direction pretext task."""

    embed: int = 128
    hidden: int = 128
    episodes_per_update: int = 256
    learning_rate: float = 5e-4
    gamma: float = 0.9
    ent_coef: float = 0.01
    pretrain_steps: int = 600
    pretrain_batch: int = 512
    pretrain_lr: float = 1e-3


#: The same options as a dict (name -> default).
DEFAULTS: dict[str, Any] = AirLocOptions.defaults()

#: The 8 neighbour directions of the pretext task (row, col offsets), Doersch-style.
DIRECTIONS = np.array(
    [[-1, -1], [-1, 0], [-1, 1], [0, 1], [1, 1], [1, 0], [1, -1], [0, -1]], dtype=np.int64
)


def network(config: CheckpointConfig) -> Any:
    import torch
    from torch import nn

    d, e, h = config.embed_dim, int(config.model["embed"]), int(config.model["hidden"])
    extra = position_dim() + 1

    class AirLocNet(nn.Module):
        """Patch embedder, direction head (pretext task only), LSTM core and policy head."""

        def __init__(self) -> None:
            super().__init__()
            self.embedder = nn.Sequential(nn.Linear(d, e), nn.GELU(), nn.Linear(e, e), nn.GELU())
            self.direction = nn.Linear(2 * e, len(DIRECTIONS))
            self.inp = nn.Sequential(nn.Linear(2 * e + extra, h), nn.ReLU())
            self.lstm = nn.LSTMCell(h, h)
            self.policy = nn.Linear(h, 4)

        def step(self, features: Any, state: tuple[Any, Any]) -> tuple[Any, tuple[Any, Any]]:
            patch, goal, rest = features[:, :d], features[:, d : 2 * d], features[:, 2 * d :]
            x = torch.cat([self.embedder(patch), self.embedder(goal), rest], dim=1)
            hx, cx = self.lstm(self.inp(x), state)
            return self.policy(hx), (hx, cx)

        def initial(self, n: int) -> tuple[Any, Any]:
            zeros = torch.zeros(n, h)
            return zeros, zeros.clone()

    return AirLocNet()


class AirLocAgent(LearnedAgent):
    """AiRLoc: LSTM over the history, pretrained patch embedder, REINFORCE (aerial goals only)."""

    name = "airloc"
    summary = "AiRLoc baseline: LSTM over the history, aerial goals only; trained checkpoint"
    stochastic = True
    modalities = ("aerial",)

    @classmethod
    def build(cls, config: CheckpointConfig) -> Any:
        return network(config)

    def begin(self, n: int) -> None:
        self.state = self.model.initial(n)

    def decide(self, features: np.ndarray, mask: np.ndarray, steps: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            logits, self.state = self.model.step(torch.as_tensor(features), self.state)
        return sample_masked(logits.numpy(), mask, self.rng)


def pretrain_embedder(
    net: Any, world: VectorWorld, val: VectorWorld, opts: AirLocOptions, seed: int
) -> dict[str, float]:
    """The adjacent-patch direction task on train cells; returns train/val accuracy."""
    import torch

    rng = np.random.default_rng([seed, 7])
    params = list(net.embedder.parameters()) + list(net.direction.parameters())
    optim = torch.optim.Adam(params, lr=opts.pretrain_lr)

    def pairs(w: VectorWorld, n: int) -> tuple[Any, Any, Any]:
        rows, cols = w.grid.rows, w.grid.cols
        a = rng.integers(len(w.cells), size=n)
        k = rng.integers(len(DIRECTIONS), size=n)
        # A first cell whose neighbour in direction k exists.
        dr, dc = DIRECTIONS[k, 0], DIRECTIONS[k, 1]
        r = rng.integers(np.maximum(0, -dr), rows - np.maximum(0, dr))
        c = rng.integers(np.maximum(0, -dc), cols - np.maximum(0, dc))
        x = torch.as_tensor(w.cells[a, r, c])
        y = torch.as_tensor(w.cells[a, r + dr, c + dc])
        return x, y, torch.as_tensor(k)

    def logits(x: Any, y: Any) -> Any:
        return net.direction(torch.cat([net.embedder(x), net.embedder(y)], dim=1))

    acc = 0.0
    for _ in range(opts.pretrain_steps):
        x, y, k = pairs(world, opts.pretrain_batch)
        out = logits(x, y)
        loss = torch.nn.functional.cross_entropy(out, k)
        optim.zero_grad()
        loss.backward()
        optim.step()
        acc = 0.9 * acc + 0.1 * float((out.argmax(1) == k).float().mean())
    with torch.no_grad():
        x, y, k = pairs(val, 4096)
        val_acc = float((logits(x, y).argmax(1) == k).float().mean())
    return {"train_accuracy": round(acc, 4), "val_accuracy": round(val_acc, 4)}


def train(job: TrainJob) -> dict[str, Any]:
    """Pretrain the embedder, then REINFORCE; ``job.steps`` counts environment steps."""
    import torch

    opts = AirLocOptions.from_options(job.agent, job.options)
    encoder = make_encoder_for(job)
    model_cfg = {"embed": opts.embed, "hidden": opts.hidden}
    base = base_config(job, encoder, model_cfg)
    net = network(base)
    selector = Selector(job, base, lambda cfg: AirLocAgent(model=net, config=cfg, encoder=encoder))
    saved = selector.resume()
    step = int(saved["step"]) if saved else 0
    torch.manual_seed(job.seed + step)
    n = opts.episodes_per_update
    world = VectorWorld.from_split(
        encoder, job.manifest, "train", job.budget, n, np.random.default_rng([job.seed, step])
    )
    optim = torch.optim.Adam(net.parameters(), lr=opts.learning_rate)
    if saved:
        restore(saved, net, optim, job.out)
    else:
        val = VectorWorld.from_split(
            encoder, job.manifest, "val", job.budget, 1, np.random.default_rng(job.seed)
        )
        pre = pretrain_embedder(net, world, val, opts, job.seed)
        job.options.setdefault("pretext", pre)  # recorded in the config
        job.log(f"[airloc] direction pretext task: {pre}")
    if saved and isinstance(saved.get("pretext"), str):
        job.options.setdefault("pretext", json.loads(saved["pretext"]))
    pretext = json.dumps(job.options.get("pretext"))
    every = job.eval_every or max(1, job.steps // 10)
    gamma, ent_coef = opts.gamma, opts.ent_coef
    next_eval = (step // every + 1) * every
    gen = torch.Generator().manual_seed(job.seed + step)
    restore_random(saved, job.out, world, gen=gen)
    net.train()
    while step < job.steps:
        world.reset(np.ones(n, dtype=bool))
        state = net.initial(n)
        alive = np.ones(n, dtype=bool)
        logps, ents, rewards, alives = [], [], [], []
        for _ in range(job.budget):
            logits, state = net.step(torch.as_tensor(world.features()), state)
            mask = torch.as_tensor(world.action_mask())
            logits = logits.masked_fill(~mask, -1e9)
            dist = torch.distributions.Categorical(logits=logits)
            probs = dist.probs
            action = torch.multinomial(probs, 1, generator=gen).squeeze(1)
            logps.append(dist.log_prob(action))
            ents.append(dist.entropy())
            reward, terminated, truncated = world.step(action.numpy())
            rewards.append(np.where(alive, reward, 0.0))
            alives.append(alive.copy())
            alive &= ~(terminated | truncated)
            if not alive.any():
                break
        alive_t = np.stack(alives)  # (T, n)
        rew = np.stack(rewards)
        returns = np.zeros_like(rew)
        running = np.zeros(n)
        for t in range(len(rew) - 1, -1, -1):
            running = rew[t] + gamma * running * alive_t[t]
            returns[t] = running
        adv = np.zeros_like(returns)
        for t in range(len(rew)):
            live = alive_t[t]
            if live.sum() > 1:
                g = returns[t, live]
                adv[t, live] = (g - g.mean()) / (g.std() + 1e-6)
        w = torch.as_tensor(alive_t, dtype=torch.float32)
        logp = torch.stack(logps)
        ent = torch.stack(ents)
        count = w.sum()
        loss = -(torch.as_tensor(adv, dtype=torch.float32) * logp * w).sum() / count
        loss = loss - ent_coef * (ent * w).sum() / count
        optim.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        optim.step()
        step += int(alive_t.sum())
        selector.advance(
            step, {"train/loss": float(loss.item()), "train/reward": float(rew.sum(0).mean())}
        )
        if step >= next_eval or step >= job.steps:
            selector.checkpoint(
                step,
                net,
                lambda: {
                    "optimizer": optim.state_dict(),
                    "pretext": pretext,
                    **random_state(world, gen=gen),
                },
            )
            net.train()
            next_eval = (step // every + 1) * every
    return selector.finish(step)
