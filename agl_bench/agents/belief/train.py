"""``agl-bench train --agent belief``: the likelihood network by maximum likelihood, then the
temperature on val.

Each gradient step draws ``batch`` pairs ``(x, g)`` of distinct cells of random train-split areas,
uniformly (whatever the track: the likelihood describes the world, the track's episode
distribution enters as the prior), and minimises the cross-entropy of the offset class of
``g - x`` given the two cells' cached vectors (aerial goals: zero-shot for text and ground).
Every ``eval_every`` steps the belief agent runs on val through the official evaluator and the best
weights are kept; at the end the temperature ``lambda`` is chosen on val among
``temperatures``. The test split is never read.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from agl_bench.agents.belief.agent import DEFAULT_BEAM, BeliefAgent
from agl_bench.agents.belief.model import likelihood_network, offset_table
from agl_bench.agents.checkpoint import load_weights, save_weights
from agl_bench.agents.options import TrainOptions
from agl_bench.agents.training import (
    Selector,
    TrainJob,
    base_config,
    make_encoder_for,
    random_state,
    restore,
    restore_random,
    val_sr,
)
from agl_bench.core.errors import TrainingError


@dataclass(frozen=True)
class BeliefOptions(TrainOptions):
    """The belief agent's likelihood training options (``--options``)."""

    hidden: list[int] = field(default_factory=lambda: [512, 512])
    batch: int = 2048
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    beam: int = DEFAULT_BEAM
    temperatures: list[float] = field(default_factory=lambda: [0.25, 0.5, 0.75, 1.0])
    selection_temperature: float = 0.5
    goal_noise: float = 0.0


#: The same options as a dict (name -> default).
DEFAULTS: dict[str, Any] = BeliefOptions.defaults()
#: Default training length (gradient steps; what the shipped checkpoints used).
DEFAULT_STEPS = 3000


def split_vectors(encoder: Any, manifest: Any, split: str) -> tuple[np.ndarray, np.ndarray]:
    """``(areas, cells, dim)`` float32 observed-cell and goal-cell vectors of a split (cached)."""
    from agl_bench.data.cache import EmbeddingCache, SplitEmbeddings

    emb = SplitEmbeddings(EmbeddingCache(encoder), manifest, split, "aerial")
    ids = list(manifest.areas(split))
    n = manifest.grid.n_cells
    cells = np.stack([np.asarray(emb.cells.area(a), dtype=np.float32).reshape(n, -1) for a in ids])
    assert emb.goal_cells is not None
    goals = np.stack(
        [np.asarray(emb.goal_cells.area(a), dtype=np.float32).reshape(n, -1) for a in ids]
    )
    return cells, goals


def train(job: TrainJob) -> dict[str, Any]:
    """Train the likelihood; ``job.steps`` counts gradient steps."""
    import torch

    opts = BeliefOptions.from_options(job.agent, job.options)
    temps = [float(t) for t in opts.temperatures]
    if not temps or not all(0.0 < t <= 100.0 for t in temps):
        raise TrainingError(f"temperatures must be numbers in (0, 100], got {temps}")
    encoder = make_encoder_for(job)
    grid = job.manifest.grid
    model = {
        "grid": [grid.rows, grid.cols],
        "hidden": [int(h) for h in opts.hidden],
        "beam": opts.beam,
        "temperature": opts.selection_temperature,
        "features": "patch, goal, product, |difference|",
    }
    base = base_config(job, encoder, model)
    net = likelihood_network(base.embed_dim, model)
    selector = Selector(job, base, lambda cfg: BeliefAgent(model=net, config=cfg, encoder=encoder))
    saved = selector.resume()
    step = int(saved["step"]) if saved else 0
    torch.manual_seed(job.seed + step)
    rng = np.random.default_rng([job.seed, step, 7])
    cells, goals = split_vectors(encoder, job.manifest, "train")
    off = torch.from_numpy(offset_table(grid))
    n_cells = grid.n_cells
    optim = torch.optim.AdamW(
        net.parameters(), lr=opts.learning_rate, weight_decay=opts.weight_decay
    )
    restore(saved, net, optim, job.out)
    restore_random(saved, job.out, rng=rng)
    every = job.eval_every or max(1, job.steps // 6)
    batch = opts.batch
    noise = opts.goal_noise
    if not 0.0 <= noise <= 10.0:
        raise TrainingError(f"goal_noise must be in [0, 10], got {noise}")
    cells_t, goals_t = torch.from_numpy(cells), torch.from_numpy(goals)
    net.train()
    while step < job.steps:
        area = rng.integers(len(cells), size=batch)
        x = rng.integers(n_cells, size=batch)
        g = rng.integers(n_cells - 1, size=batch)
        g = g + (g >= x)  # a cell other than x, uniformly
        a_t, x_t, g_t = (torch.from_numpy(v) for v in (area, x, g))
        goal = goals_t[a_t, g_t]
        if noise > 0:  # robustness to other goal modalities, without seeing any
            goal = torch.nn.functional.normalize(
                goal + noise * torch.randn_like(goal) / goal.shape[1] ** 0.5, dim=1
            )
        log_q = net(cells_t[a_t, x_t], goal)
        loss = torch.nn.functional.nll_loss(log_q, off[x_t, g_t])
        optim.zero_grad()
        loss.backward()
        optim.step()
        step += 1
        selector.advance(step, {"train/loss": float(loss.item())})
        if step % every == 0 or step >= job.steps:
            selector.checkpoint(
                step, net, lambda: {"optimizer": optim.state_dict(), **random_state(rng=rng)}
            )
            net.train()
    record = selector.finish(step)
    return choose_temperature(job, encoder, record, temps)


def choose_temperature(
    job: TrainJob, encoder: Any, record: dict[str, Any], candidates: list[float]
) -> dict[str, Any]:
    """Pick the evidence temperature on val for the selected weights; rewrite the config."""
    config, state = load_weights(job.out)
    scores = {}
    for t in candidates:
        cfg = replace(config, model={**config.model, "temperature": t})
        net = likelihood_network(cfg.embed_dim, cfg.model)
        net.load_state_dict(state)
        agent = BeliefAgent(model=net, config=cfg, encoder=encoder)
        scores[str(t)] = val_sr(agent, job.manifest, job.budget)["sr"]
    best = max(candidates, key=lambda t: (scores[str(t)], -t))  # ties: the smaller temperature
    job.log(f"[belief] temperature on val: {scores} -> {best}")
    train = {**config.train, "temperature_val_sr": scores}
    final = replace(config, model={**config.model, "temperature": best}, train=train)
    save_weights(job.out, state, final)
    return dict(final.train)
