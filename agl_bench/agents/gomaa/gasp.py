"""GASP: GOMAA-Geo's goal-aware supervised pretraining of a causal transformer.

The model reads one episode as a token sequence ``[goal, obs0, a0, obs1, a1, ..., obs_t]``:

* ``goal``: the goal vector (any modality, one shared encoder space) through a linear
  projection into the transformer's width, plus a learned "goal" type vector; no position is
  added to it (as in the paper). With ``mask_goal`` (the Mask-GOMAA ablation) a learned mask
  vector replaces it;
* ``obs_t``: the vector of the patch under the agent after ``t`` steps through the same
  projection, plus a linear map of :func:`position_features` of its cell;
* ``a_t``: a learned embedding of the action taken.

The transformer is any Hugging Face causal-LM backbone (GPT-2 by default; any ``model_type``
that ``transformers.AutoConfig.for_model`` knows, e.g. ``falcon``, built from scratch, or
pretrained weights from a name or folder when available). It is fed ``inputs_embeds`` only: its
word embeddings are shrunk to one row, and GPT-2's learned absolute positions are zeroed and
frozen, so a sequence longer than any seen in training (10 x 10, B = 20) reads the same way as a
short one; order comes from causality and the explicit cell positions.

Pretraining: random walks on the train split (uniform valid moves, so never a stay-in-place
step), the start and goal drawn from the manifest's track's training tasks (distance-uniform on
the paper track, uniform pairs on the search track); at every observation token a 4-way head is
trained with binary cross-entropy against the multi-hot set of actions that reduce the Manhattan
distance to the goal (:func:`distance_reducing`). The weights are selected on val by the SR of
acting from the head (the LLM-Geo agent), never on test.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from agl_bench.core.protocol import Grid, action_masks, apply_actions

if TYPE_CHECKING:
    from agl_bench.data.episodes import TaskSampler

#: Length of :func:`position_features`.
POSITION_DIM = 6
POSITION_KIND = "normalised-rowcol+sinusoid-v1"

#: From-scratch backbone settings per ``model_type`` (small enough for a CPU).
BACKBONES: dict[str, dict[str, Any]] = {
    "gpt2": {"n_embd": 128, "n_layer": 3, "n_head": 4, "n_positions": 128},
    "falcon": {"hidden_size": 128, "num_hidden_layers": 3, "num_attention_heads": 4},
}
#: Settings that make a backbone fit this use: no token vocabulary, no dropout.
_COMMON = {"vocab_size": 1, "bos_token_id": 0, "eos_token_id": 0, "pad_token_id": 0}
_NO_DROPOUT = (
    "resid_pdrop",
    "embd_pdrop",
    "attn_pdrop",
    "hidden_dropout",
    "attention_dropout",
    "dropout",
)


def position_features(positions: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """``(..., POSITION_DIM)`` float32 features of ``(..., 2)`` cell positions on a grid.

    ``[r / (rows - 1), c / (cols - 1), sin, cos of pi (r + 0.5) / rows, sin, cos of
    pi (c + 0.5) / cols]``: the normalised row and column alone already tell every cell of any
    grid apart (strictly increasing in the index), and the sinusoid angles lie in ``(0, pi)``,
    where ``(sin, cos)`` is one-to-one, so column 0 and column ``cols - 1`` never share a code
    (the public code's sinusoid gives them the same one). Both parts are relative to the grid
    size, so a 5 x 5 model reads 10 x 10 positions on the same scale.
    """
    pos = np.asarray(positions, dtype=np.float64)
    r, c = pos[..., 0], pos[..., 1]
    ar = math.pi * (r + 0.5) / rows
    ac = math.pi * (c + 0.5) / cols
    parts = [
        r / max(rows - 1, 1),
        c / max(cols - 1, 1),
        np.sin(ar),
        np.cos(ar),
        np.sin(ac),
        np.cos(ac),
    ]
    return np.stack(parts, axis=-1).astype(np.float32)


def distance_reducing(positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``(..., 4)`` bool: which of up, right, down, left reduce the Manhattan distance to the goal.

    ``positions`` and ``goals`` are ``(..., 2)`` and broadcast. At the goal no action does (all
    False). A distance-reducing move never leaves the grid, since the goal is on it.
    """
    p = np.asarray(positions)
    g = np.asarray(goals)
    dr = g[..., 0] - p[..., 0]
    dc = g[..., 1] - p[..., 1]
    return np.stack([dr < 0, dc > 0, dr > 0, dc < 0], axis=-1)


def sample_walks(
    cells: np.ndarray,
    goal_cells: np.ndarray,
    grid: Grid,
    length: int,
    n: int,
    rng: np.random.Generator,
    sampler: TaskSampler | None = None,
    public: bool = False,
) -> dict[str, np.ndarray]:
    """``n`` random-walk training sequences of ``length`` moves on random areas.

    With ``public=True`` the walks are the public GOMAA-Geo code's instead: every move uniform
    among all four actions (a move off the grid stays in place), and each sequence cut at a
    length uniform in ``1..length`` moves; ``lengths`` (n,) is returned and the loss must ignore
    observations after it (attention is causal, so that is training on the cut sequences).

    Start and goal come from ``sampler``, the training tasks of the manifest's track
    (:meth:`~agl_bench.data.episodes.TaskSampler.for_track`; default distance-uniform, the paper
    track's, with the same random draws as before tracks existed); every move is uniform among
    the valid ones, so the agent never stays in place. Returns ``goal`` (n, d),
    ``obs`` (n, length + 1, d), ``positions`` (n, length + 1, 2), ``actions`` (n, length) and
    ``labels`` (n, length + 1, 4) (:func:`distance_reducing` at every observed cell).
    """
    if sampler is None:
        from agl_bench.data.episodes import TaskSampler

        sampler = TaskSampler(grid)
    starts, goals = sampler.sample_batch(rng, n)
    area = rng.integers(len(cells), size=n)
    pos = np.empty((n, length + 1, 2), dtype=np.int64)
    actions = np.empty((n, length), dtype=np.int64)
    pos[:, 0] = starts
    for t in range(length):
        if public:
            actions[:, t] = rng.integers(0, 4, size=n)
        else:
            keys = rng.random((n, 4)) * action_masks(grid, pos[:, t])
            actions[:, t] = keys.argmax(axis=1)
        pos[:, t + 1] = apply_actions(grid, pos[:, t], actions[:, t])[0]
    obs = cells[area[:, None], pos[..., 0], pos[..., 1]]
    extra = {"lengths": rng.integers(1, length + 1, size=n)} if public else {}
    return {
        **extra,
        "goal": goal_cells[area, goals[:, 0], goals[:, 1]],
        "obs": obs,
        "positions": pos,
        "actions": actions,
        "labels": distance_reducing(pos, goals[:, None, :]),
        "goals": goals,
    }


def backbone_settings(opts: dict[str, Any]) -> dict[str, Any]:
    """The backbone description stored in a checkpoint: ``{"model_type", "pretrained", "config"}``.

    ``opts["backbone"]`` is a ``model_type`` (``gpt2``, ``falcon``, ...) built from scratch with
    :data:`BACKBONES` sizes updated by ``opts["backbone_config"]``; ``opts["pretrained"]`` (a
    Hugging Face name or local folder) starts from those weights instead.
    """
    model_type = str(opts.get("backbone", "gpt2"))
    sizes = {**BACKBONES.get(model_type, {}), **dict(opts.get("backbone_config") or {})}
    return {"model_type": model_type, "pretrained": opts.get("pretrained"), "config": sizes}


def build_backbone(settings: dict[str, Any], load_pretrained: bool) -> Any:
    """A Hugging Face base model (no LM head) from :func:`backbone_settings` output.

    With ``load_pretrained`` and a ``pretrained`` source the weights are downloaded or read; when
    a checkpoint is loaded they come from the checkpoint, so only the configuration is built.
    """
    from transformers import AutoConfig, AutoModel

    from agl_bench.core.errors import TrainingError

    source = settings.get("pretrained")
    overrides = {k: 0.0 for k in _NO_DROPOUT}
    try:
        if source:
            config = AutoConfig.from_pretrained(source)
        else:
            config = AutoConfig.for_model(
                settings["model_type"], **{**_COMMON, **settings["config"]}
            )
    except (OSError, ValueError, KeyError) as exc:
        raise TrainingError(
            f"cannot build the GASP backbone {settings!r} ({exc}); pass a transformers "
            f"model_type such as 'gpt2' or 'falcon', or a pretrained name or folder"
        ) from None
    for key, value in overrides.items():
        if hasattr(config, key):
            setattr(config, key, value)
    if source and load_pretrained:
        return AutoModel.from_pretrained(source, config=config)
    return AutoModel.from_config(config)


def gasp_network(embed_dim: int, settings: dict[str, Any], load_pretrained: bool = False) -> Any:
    """The GASP model for ``embed_dim``-long vectors (``settings``: a checkpoint's ``gasp``)."""
    import torch
    from torch import nn

    backbone = build_backbone(settings["backbone"], load_pretrained)
    width = int(backbone.config.hidden_size)
    mask_goal = bool(settings.get("mask_goal", False))

    class GASP(nn.Module):
        """Projection, position and action embeddings, the causal backbone and the 4-way head."""

        def __init__(self) -> None:
            super().__init__()
            self.backbone = backbone
            self.project = nn.Linear(embed_dim, width)
            self.position = nn.Linear(POSITION_DIM, width)
            self.action = nn.Embedding(4, width)
            self.kind = nn.Embedding(3, width)  # goal, observation, action
            self.goal_mask = nn.Parameter(torch.zeros(width))
            self.head = nn.Linear(width, 4)
            self.width = width
            wpe = getattr(backbone, "wpe", None)
            if wpe is not None:  # GPT-2's absolute positions: off (see the module docs)
                with torch.no_grad():
                    wpe.weight.zero_()
                wpe.weight.requires_grad_(False)

        def goal_token(self, goal: Any) -> Any:
            masked = self.goal_mask.expand(goal.shape[0], width) if mask_goal else None
            g = masked if masked is not None else self.project(goal)
            return (g + self.kind.weight[0])[:, None, :]

        def obs_tokens(self, obs: Any, pos: Any) -> Any:
            return self.project(obs) + self.position(pos) + self.kind.weight[1]

        def action_tokens(self, actions: Any) -> Any:
            return self.action(actions) + self.kind.weight[2]

        def run(
            self, tokens: Any, cache: Any = None, attention_mask: Any = None
        ) -> tuple[Any, Any]:
            extra = {} if attention_mask is None else {"attention_mask": attention_mask}
            out = self.backbone(
                inputs_embeds=tokens, cache=cache, use_cache=cache is not None, **extra
            )
            cache = out["cache"] if "cache" in out else out.get("past_key_values")
            return out["last_hidden_state"], cache

        def sequence(self, goal: Any, obs: Any, pos: Any, actions: Any) -> Any:
            """``(n, 2T, width)`` tokens ``[g, o0, a0, ..., o_{T-1}]`` for ``T`` observations."""
            o = self.obs_tokens(obs, pos)
            n, t = o.shape[:2]
            if t > 1:
                a = self.action_tokens(actions[:, : t - 1])
                pairs = torch.stack([a, o[:, 1:]], dim=2).reshape(n, 2 * (t - 1), width)
                body = torch.cat([o[:, :1], pairs], dim=1)
            else:
                body = o
            return torch.cat([self.goal_token(goal), body], dim=1)

        def observation_latents(self, goal: Any, obs: Any, pos: Any, actions: Any) -> Any:
            """``(n, T, width)`` latents at every observation token (right padding is harmless:
            attention is causal)."""
            hidden, _ = self.run(self.sequence(goal, obs, pos, actions))
            return hidden[:, 1::2]

        def forward(self, goal: Any, obs: Any, pos: Any, actions: Any) -> Any:
            """``(n, T, 4)`` head logits at every observation token."""
            return self.head(self.observation_latents(goal, obs, pos, actions))

    return GASP()


class Context:
    """Per-episode history of ``n`` episodes, turned into the GASP latent of the last token.

    ``full`` context keeps the backbone's key/value cache, so each step feeds two tokens (the
    last action and the new observation); ``current`` context (the no-history ablation) feeds
    ``[goal, obs_t]`` afresh at every step.

    Args:
        gasp: The GASP model (eval mode).
        goals: ``(n, d)`` goal vectors.
        grid: The grid the episodes run on.
        context: ``full`` or ``current``.
        device: Torch device of ``gasp``.
        hide_goal: Mask the goal token out of attention at every step (the paper's Mask-GOMAA:
            the trained model run with the goal unseen, as the public code's
            ``validate_mask_goal`` does with ``attention_mask[:, 0] = 0``).
    """

    def __init__(
        self,
        gasp: Any,
        goals: np.ndarray,
        grid: Grid,
        context: str,
        device: Any,
        hide_goal: bool = False,
    ) -> None:
        import torch

        self.gasp, self.grid, self.context, self.device = gasp, grid, context, device
        self.goal = torch.as_tensor(np.asarray(goals, dtype=np.float32), device=device)
        self.cache: Any = None
        self.t = 0
        self.hide_goal = hide_goal
        self.seen = 0  # tokens fed so far (the attention mask covers them all)

    def latent(self, obs: np.ndarray, positions: np.ndarray, last_actions: np.ndarray) -> Any:
        """``(n, width)`` latent after observing ``obs`` at ``positions``; ``last_actions`` are
        the actions taken since the previous call (ignored on the first)."""
        import torch
        from transformers import DynamicCache

        g = self.gasp
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)[:, None]
        feats = position_features(positions, self.grid.rows, self.grid.cols)
        p = torch.as_tensor(feats, device=self.device)[:, None]
        with torch.no_grad():
            obs_tok = g.obs_tokens(o, p)
            if self.context == "current" or self.t == 0:
                tokens = torch.cat([g.goal_token(self.goal), obs_tok], dim=1)
                cache = DynamicCache() if self.context == "full" else None
            else:
                a = torch.as_tensor(np.array(last_actions, dtype=np.int64), device=self.device)
                tokens = torch.cat([g.action_tokens(a)[:, None], obs_tok], dim=1)
                cache = self.cache
            if self.context == "current" or self.t == 0:
                self.seen = 0
            self.seen += int(tokens.shape[1])
            mask = None
            if self.hide_goal:
                mask = torch.ones(len(tokens), self.seen, dtype=torch.long, device=self.device)
                mask[:, 0] = 0  # the goal token, first of every context
            hidden, self.cache = g.run(tokens, cache, mask)
        self.t += 1
        return hidden[:, -1]

    def select(self, keep: np.ndarray) -> None:
        """Keep only the episodes at ``keep`` (indices into the current ones, ascending): the
        goal vectors and the key/value cache drop the others, so the transformer computes
        nothing more for episodes that have ended."""
        import torch

        index = torch.as_tensor(np.asarray(keep, dtype=np.int64), device=self.device)
        self.goal = self.goal.index_select(0, index)
        if self.cache is not None:
            self.cache.batch_select_indices(index)


def gasp_settings(opts: dict[str, Any], mask_goal: bool) -> dict[str, Any]:
    """The ``gasp`` part of a checkpoint's model config."""
    return {
        "backbone": backbone_settings(opts),
        "mask_goal": bool(mask_goal),
        "position": POSITION_KIND,
        "position_dim": POSITION_DIM,
        "absolute_positions": False,
    }


def pretrain(job: Any, encoder: Any, settings: dict[str, Any], device: str) -> dict[str, Any]:
    """GASP pretraining into ``job.out`` (its own resumable checkpoint); ``job.steps`` counts
    gradient steps. Returns the training record."""
    import torch

    from agl_bench.agents.gomaa.agent import gomaa_network, make_family_agent
    from agl_bench.agents.gomaa.options import FREE, GomaaOptions
    from agl_bench.agents.training import (
        Selector,
        VectorWorld,
        base_config,
        random_state,
        restore,
        restore_random,
    )

    opts = GomaaOptions.from_options(job.agent, job.options, free=FREE)
    model_cfg = {"stage": "gasp", "gasp": settings, "planner": None}
    base = base_config(job, encoder, model_cfg)
    net = gomaa_network(base, load_pretrained=True).to(device)
    selector = Selector(
        job, base, lambda cfg: make_family_agent("llm-geo", net, cfg, encoder, device)
    )
    saved = selector.resume()
    step = int(saved["step"]) if saved else 0
    params = [p for p in net.parameters() if p.requires_grad]
    optim = torch.optim.Adam(params, lr=opts.gasp_lr)
    restore(saved, net, optim, job.out)
    torch.manual_seed(job.seed + step)
    rng = np.random.default_rng([job.seed, step, 11])
    train = VectorWorld.from_split(encoder, job.manifest, "train", job.budget, 1, rng)
    grid = job.manifest.grid
    # "public": the public code's walks, 1..B moves with stay-in-place moves (docs/gomaa.md).
    public = opts.gasp_walks == "public"
    length = job.budget if public else job.budget - 1
    batch = opts.gasp_batch
    every = opts.gasp_eval_every or max(1, job.steps // 6)
    loss_fn = torch.nn.BCEWithLogitsLoss(reduction="none" if public else "mean")
    running = saved.get("running") if saved else None
    restore_random(saved, job.out, train, rng=rng)

    def resumable() -> dict[str, Any]:  # after validation: what the run goes on from
        return {"optimizer": optim.state_dict(), "running": running, **random_state(train, rng=rng)}

    net.train()
    while step < job.steps:
        walks = sample_walks(
            train.cells,
            train.goal_cells,
            grid,
            length,
            batch,
            rng,
            sampler=train.sampler,
            public=public,
        )
        pos = position_features(walks["positions"], grid.rows, grid.cols)
        tensors = [
            torch.as_tensor(x, device=device)
            for x in (walks["goal"], walks["obs"], pos, walks["actions"])
        ]
        labels = torch.as_tensor(walks["labels"], dtype=torch.float32, device=device)
        logits = net.gasp(*tensors)
        loss = loss_fn(logits, labels)
        if public:  # only the observations up to each walk's own length count
            t = torch.arange(length + 1, device=device)[None, :]
            keep = (t <= torch.as_tensor(walks["lengths"], device=device)[:, None]).float()
            loss = (loss * keep[..., None]).sum() / (4 * keep.sum())
        optim.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optim.step()
        step += 1
        value = loss.item()
        running = value if running is None else 0.98 * running + 0.02 * value
        selector.advance(step, {"train/bce": running} if step % 10 == 0 else None)
        if step % every == 0 or step >= job.steps:
            job.log(f"[{job.agent} gasp] step {step}  train BCE {running:.4f}")
            selector.checkpoint(step, net, resumable)
            net.train()
    return selector.finish(step)
