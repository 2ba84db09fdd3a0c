"""Decision Transformer (Chen et al. 2021), the GOMAA-Geo paper's "DiT" baseline.

Hugging Face ``transformers.DecisionTransformerModel`` (a GPT-2 over interleaved return-to-go,
state and action tokens, with a learned timestep embedding) is trained by supervised learning on
**offline shortest-path trajectories** between random start and goal cells of random train areas
(distance-uniform, as the protocol asks of training tasks). Along a shortest path every move gets
the dense reward +1 and the last +2, so the return-to-go at step ``t`` of a path of length ``C``
is ``C - t + 1``. Where several moves shorten the path, one is drawn uniformly, so the data holds
every shortest path.

States are the shared step features (:mod:`agl_bench.agents._features`): patch and goal vectors,
the position feature and the budget fraction. Actions are one-hot. The loss is the cross-entropy
of the predicted action over the valid actions.

At evaluation the agent cannot observe rewards, and the distance to the goal is unknown, so it
starts from a target return ``R0`` and lowers it by 1 per step (the reward of a step that
shortens the path), never below 1. ``R0`` is chosen on **val** among ``3, 5, .., rows + cols - 1``
after training, like the checkpoint itself. Actions are the argmax over valid actions
(deterministic, as in the paper's evaluation).

Reproduce the shipped checkpoint with::

    agl-bench train --agent dit --steps 160 --eval-every 80 --seed 0 \
        --out agl_bench/agents/checkpoints/dit
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from agl_bench.agents._features import feature_dim
from agl_bench.agents.checkpoint import (
    CheckpointConfig,
    LearnedAgent,
    load_weights,
    sample_masked,
    save_weights,
)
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
    val_sr,
)


@dataclass(frozen=True)
class DiTOptions(TrainOptions):
    """The Decision Transformer's options (``--options``)."""

    hidden: int = 64
    layers: int = 3
    heads: int = 1
    batch: int = 128
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    dropout: float = 0.1
    return_scale: float = 10.0
    #: Candidates of R0 tried on val (None: 3, 5, .., rows + cols - 1).
    target_returns: list[float] | None = None


#: The same options as a dict (name -> default).
DEFAULTS: dict[str, Any] = DiTOptions.defaults()


def network(config: CheckpointConfig) -> Any:
    from transformers import DecisionTransformerConfig, DecisionTransformerModel

    m = config.model
    cfg = DecisionTransformerConfig(
        state_dim=feature_dim(config.embed_dim),
        act_dim=4,
        hidden_size=int(m["hidden"]),
        n_layer=int(m["layers"]),
        n_head=int(m["heads"]),
        n_inner=4 * int(m["hidden"]),
        max_ep_len=config.budget + 1,
        n_positions=3 * (config.budget + 1),
        action_tanh=False,
        vocab_size=1,
        bos_token_id=None,
        eos_token_id=None,
        resid_pdrop=float(m["dropout"]),
        embd_pdrop=float(m["dropout"]),
        attn_pdrop=float(m["dropout"]),
    )
    return DecisionTransformerModel(cfg)


class DecisionTransformerAgent(LearnedAgent):
    """Decision Transformer on offline shortest paths, conditioned on return-to-go."""

    name = "dit"
    summary = "Decision Transformer (HF transformers) on offline shortest paths; checkpoint"
    stochastic = False

    @classmethod
    def build(cls, config: CheckpointConfig) -> Any:
        return network(config)

    @property
    def target_return(self) -> float:
        m = self.ckpt_config.model
        default = self.ckpt_config.grid[0] + self.ckpt_config.grid[1] - 1
        return float(m.get("target_return", default))

    def begin(self, n: int) -> None:
        b, f = self.ckpt_config.budget, feature_dim(self.ckpt_config.embed_dim)
        self.states = np.zeros((n, b, f), dtype=np.float32)
        self.actions = np.zeros((n, b, 4), dtype=np.float32)
        self.rtg = np.zeros((n, b, 1), dtype=np.float32)
        self._t = 0

    def decide(self, features: np.ndarray, mask: np.ndarray, steps: np.ndarray) -> np.ndarray:
        import torch

        # The step index of the running episodes: every running episode of a batch has taken the
        # same number of steps, and the agent is called once per step, so count the calls. (The
        # evaluator's `steps` stop counting for episodes that have ended, so `steps[0]` would be
        # wrong whenever the first episode ends early.)
        t = self._t
        self._t += 1
        if t >= self.states.shape[1]:  # a longer budget than trained with: grow the buffers
            grow = self.states.shape[1]
            self.states = np.concatenate([self.states, np.zeros_like(self.states[:, :grow])], 1)
            self.actions = np.concatenate([self.actions, np.zeros_like(self.actions[:, :grow])], 1)
            self.rtg = np.concatenate([self.rtg, np.zeros_like(self.rtg[:, :grow])], 1)
        scale = float(self.ckpt_config.model["return_scale"])
        self.states[:, t] = features
        self.rtg[:, t, 0] = max(1.0, self.target_return - t) / scale
        n = len(features)
        # The context is the last `budget` steps the model was trained with (a sliding window, as
        # in the Decision Transformer paper), and timesteps beyond training reuse the last one.
        k = self.ckpt_config.budget
        lo = max(0, t + 1 - k)
        with torch.no_grad():
            out = self.model(
                states=torch.as_tensor(self.states[:, lo : t + 1]),
                actions=torch.as_tensor(self.actions[:, lo : t + 1]),
                returns_to_go=torch.as_tensor(self.rtg[:, lo : t + 1]),
                timesteps=torch.arange(lo, t + 1).clamp(max=k).repeat(n, 1),
                attention_mask=torch.ones(n, t + 1 - lo, dtype=torch.long),
                return_dict=True,
            )
        logits = out.action_preds[:, -1].numpy()
        action = sample_masked(logits, mask, None)
        self.actions[:, t] = 0.0
        self.actions[np.arange(n), t, action] = 1.0
        return action


def shortest_paths(world: VectorWorld, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """``n`` shortest-path trajectories: states, actions, returns-to-go, masks, valid actions."""
    world.reset(np.ones(world.n, dtype=bool))
    _grid, b = world.grid, world.budget
    f = world.features().shape[1]
    states = np.zeros((n, b, f), dtype=np.float32)
    actions = np.zeros((n, b), dtype=np.int64)
    valid = np.zeros((n, b, 4), dtype=bool)
    length = np.abs(world.pos - world.goal).sum(axis=1)
    alive = np.ones(n, dtype=bool)
    for t in range(b):
        states[:, t] = world.features()
        valid[:, t] = world.action_mask()
        d = world.goal - world.pos
        good = np.stack([d[:, 0] < 0, d[:, 1] > 0, d[:, 0] > 0, d[:, 1] < 0], axis=1)
        noise = rng.random((n, 4)) + good * 2.0
        act = noise.argmax(axis=1)
        actions[:, t] = np.where(alive, act, 0)
        _, reached, _ = world.step(act)
        alive &= ~reached
        if not alive.any():
            break
    steps = np.arange(b)[None, :]
    mask = steps < length[:, None]
    rtg = np.where(mask, length[:, None] - steps + 1, 0).astype(np.float32)
    return states, actions, rtg, mask, valid


def train(job: TrainJob) -> dict[str, Any]:
    """Supervised training on shortest paths; ``job.steps`` counts gradient steps."""
    import torch

    opts = DiTOptions.from_options(job.agent, job.options)
    encoder = make_encoder_for(job)
    keys = ("hidden", "layers", "heads", "dropout", "return_scale")
    base = base_config(job, encoder, {k: getattr(opts, k) for k in keys})
    net = network(base)
    selector = Selector(
        job, base, lambda cfg: DecisionTransformerAgent(model=net, config=cfg, encoder=encoder)
    )
    saved = selector.resume()
    step = int(saved["step"]) if saved else 0
    torch.manual_seed(job.seed + step)
    rng = np.random.default_rng([job.seed, step, 1])
    n = opts.batch
    world = VectorWorld.from_split(
        encoder, job.manifest, "train", job.budget, n, np.random.default_rng([job.seed, step])
    )
    optim = torch.optim.AdamW(
        net.parameters(), lr=opts.learning_rate, weight_decay=opts.weight_decay
    )
    restore(saved, net, optim, job.out)
    restore_random(saved, job.out, world, rng=rng)
    every = job.eval_every or max(1, job.steps // 10)
    scale = opts.return_scale
    b = job.budget
    net.train()
    while step < job.steps:
        states, actions, rtg, mask, valid = shortest_paths(world, n, rng)
        onehot = np.zeros((n, b, 4), dtype=np.float32)
        onehot[np.arange(n)[:, None], np.arange(b)[None, :], actions] = 1.0
        onehot *= mask[..., None]
        out = net(
            states=torch.as_tensor(states),
            actions=torch.as_tensor(onehot),
            returns_to_go=torch.as_tensor(rtg[..., None] / scale),
            timesteps=torch.arange(b).repeat(n, 1),
            attention_mask=torch.as_tensor(mask.astype(np.int64)),
            return_dict=True,
        )
        logits = out.action_preds.masked_fill(~torch.as_tensor(valid), -1e9)
        m = torch.as_tensor(mask)
        loss = torch.nn.functional.cross_entropy(logits[m], torch.as_tensor(actions)[m])
        optim.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 0.25)
        optim.step()
        step += 1
        selector.advance(step, {"train/loss": float(loss.item())})
        if step % every == 0 or step >= job.steps:
            selector.checkpoint(
                step, net, lambda: {"optimizer": optim.state_dict(), **random_state(world, rng=rng)}
            )
            net.train()
    record = selector.finish(step)
    return choose_target_return(job, encoder, record, opts.target_returns)


def choose_target_return(
    job: TrainJob, encoder: Any, record: dict[str, Any], candidates: Any = None
) -> dict[str, Any]:
    """Pick the initial return-to-go on val for the selected weights; rewrite the config."""
    config, state = load_weights(job.out)
    grid = job.manifest.grid
    scores = {}
    for target in candidates or range(3, grid.rows + grid.cols, 2):
        cfg = replace(config, model={**config.model, "target_return": target})
        agent = DecisionTransformerAgent(model=network(cfg), config=cfg, encoder=encoder)
        agent.model.load_state_dict(state)
        agent.model.eval()
        scores[target] = val_sr(agent, job.manifest, job.budget)["sr"]
    best = max(scores, key=lambda k: scores[k])
    job.log(f"[dit] target return on val: {scores} -> {best}")
    train = {**config.train, "target_return_val_sr": scores}
    final = replace(config, model={**config.model, "target_return": best}, train=train)
    save_weights(job.out, state, final)
    return dict(final.train)
