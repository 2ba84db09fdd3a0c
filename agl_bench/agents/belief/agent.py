"""The belief agents: a posterior over the goal's cell, planned against the remaining budget.

| agent | prior | likelihood | planner |
|---|---|---|---|
| ``belief`` | the track's ``P(goal | start)`` | learned offset model | best path (beam search) |
| ``belief-noprior`` | uniform over the other cells | learned | best path |
| ``belief-nolikelihood`` | the track's | none ("not here" only) | best path |
| ``belief-greedy`` | the track's | learned | first step towards the posterior's mode |

At every step the agent adds the evidence of the patch it stands on (a cell counts once), removes
the cell's mass (the episode goes on, so the goal is not there), and re-plans the path of the
steps left that collects the most posterior mass (:class:`~.planner.PathPlanner`). Everything is
deterministic: one trial. ``belief-nolikelihood`` needs no checkpoint and no encoder (it never
looks); it is the planner's check, since the exact blind optimum is what it should reach.

Both evaluator paths run the same row-wise numpy code; the batched path drops ended episodes
from the network and the planner, and the gym loop runs one row. ``record=True`` keeps the
posterior of every step of the episodes last run (for :mod:`.render`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from agl_bench.agent_api.base import TaskSpec
from agl_bench.agents.belief.model import (
    Posterior,
    likelihood_network,
    track_prior,
    uniform_prior,
)
from agl_bench.agents.belief.planner import PathPlanner
from agl_bench.agents.checkpoint import CheckpointConfig, LearnedAgent
from agl_bench.core.errors import CheckpointError

#: States the planner keeps per episode and level when the checkpoint names none.
DEFAULT_BEAM = 16
#: Agents whose checkpoints the family reads.
CHECKPOINT_AGENT = "belief"
#: Rows per block of the likelihood network (see :func:`likelihoods`).
BLOCK = 128


def likelihoods(model: Any, patches: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``(m, offsets)`` float64 log-probabilities of the goal's offset for ``m`` patch/goal pairs.

    The network runs on fixed blocks of :data:`BLOCK` rows (the last one padded with zeros):
    a matrix product's rounding depends on how many rows it multiplies, and with blocks of one
    size an episode's numbers, hence its path, never depend on its batch (the batched evaluator,
    its chunks, the gym loop's single row). It computes in the network's precision (float64 for
    a loaded checkpoint: the same numbers on every CPU)."""
    import torch

    m = len(patches)
    pad = (-m) % BLOCK
    dtype = np.float64 if next(model.parameters()).dtype == torch.float64 else np.float32
    p = np.zeros((m + pad, patches.shape[1]), dtype=dtype)
    g = np.zeros((m + pad, goals.shape[1]), dtype=dtype)
    p[:m], g[:m] = patches, goals
    out = []
    with torch.no_grad():
        for i in range(0, m + pad, BLOCK):
            out.append(
                model(torch.from_numpy(p[i : i + BLOCK]), torch.from_numpy(g[i : i + BLOCK]))
            )
    return torch.cat(out).numpy()[:m].astype(np.float64)


class BeliefAgent(LearnedAgent):
    """Belief search: track prior x learned offset likelihood, best-path planner."""

    name = "belief"
    summary = "belief search: track prior x learned likelihood, plans P(reach) over steps left"
    privileged = False
    stochastic = False
    modalities = ("aerial", "ground", "text")
    shipped = CHECKPOINT_AGENT
    checkpoint_agent = CHECKPOINT_AGENT
    uses_prior: ClassVar[bool] = True
    uses_likelihood: ClassVar[bool] = True
    greedy: ClassVar[bool] = False
    #: Episodes per chunk of the batched evaluator (bounds the planner's arrays).
    eval_batch_size: ClassVar[int] = 1024

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        model: Any = None,
        config: CheckpointConfig | None = None,
        encoder: Any = None,
        beam: int | None = None,
        temperature: float | None = None,
        record: bool = False,
    ) -> None:
        whole = isinstance(beam, int | np.integer) and not isinstance(beam, bool)
        if beam is not None and not (whole and 0 <= int(beam) <= 4096):
            raise CheckpointError(f"beam must be a whole number 0..4096 (0: exact), got {beam!r}")
        number = isinstance(temperature, int | float | np.floating) and not isinstance(
            temperature, bool
        )
        if temperature is not None and not (number and 0.0 <= float(temperature) <= 100.0):
            raise CheckpointError(f"temperature must be a number in [0, 100], got {temperature!r}")
        if self.uses_likelihood:
            super().__init__(checkpoint, model, config, encoder)
        elif checkpoint is not None or model is not None:
            raise CheckpointError(f"{self.name} uses no model: it takes no checkpoint")
        else:
            # Loads nothing, so results record no checkpoint for it.
            self.loads_checkpoint = False
            self._start_state(encoder, default_checkpoint=False)
        self._beam = beam
        self._temperature = temperature
        self.record = bool(record)
        #: With ``record``: per episode of the last batch, the ``(cell, posterior)`` of each step.
        self.frames: list[list[tuple[int, np.ndarray]]] = []

    @classmethod
    def build(cls, config: CheckpointConfig) -> Any:
        # Evaluated in float64: in float32 the beam's order, hence the path, followed the CPU's
        # kernels (1,052 of 1,250 paper-track paths the same under oneDNN's SSE4.1 kernels);
        # training keeps its in-memory float32 network.
        return likelihood_network(config.embed_dim, config.model).double()

    def _model_settings(self) -> dict[str, Any]:
        return dict(self.ckpt_config.model) if self.uses_likelihood else {}

    @property
    def beam(self) -> int:
        if self._beam is not None:
            return int(self._beam)
        return int(self._model_settings().get("beam", DEFAULT_BEAM))

    @property
    def temperature(self) -> float:
        if not self.uses_likelihood:
            return 0.0
        if self._temperature is not None:
            return float(self._temperature)
        return float(self._model_settings().get("temperature", 1.0))

    def config(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "prior": "track" if self.uses_prior else "uniform",
            "likelihood": self.uses_likelihood,
            "planner": "greedy-mode" if self.greedy else "best-path",
            "beam": self.beam,
            "temperature": self.temperature,
        }
        if self.uses_likelihood:
            doc.update(super().config())
        return doc

    # -- setup ----------------------------------------------------------------------------------
    def setup(self, spec: TaskSpec) -> None:
        if self.uses_likelihood:
            super().setup(spec)  # the track's checkpoint, its grid and encoder, the featuriser
        self.spec = spec
        grid = self.grid = spec.grid
        track = str(getattr(spec, "track", "paper") or "paper")
        distances = tuple(getattr(spec, "distances", ()) or ())
        self.prior = track_prior(grid, track, distances) if self.uses_prior else uniform_prior(grid)
        self.planner = PathPlanner(grid, beam=self.beam)

    # -- the filter and the planner ---------------------------------------------------------------
    def _begin(self, starts: np.ndarray, goals: np.ndarray | None) -> None:
        self.post = Posterior(self.grid, self.prior, starts)
        self.goals = goals
        self.frames = [[] for _ in range(len(starts))] if self.record else []

    def _evidence(self, rows: np.ndarray, cells: np.ndarray, patches: np.ndarray | None) -> None:
        """Stand on ``cells``: their evidence (first visits only), then no mass there."""
        first = self.post.visit(rows, cells)
        if self.uses_likelihood and patches is not None and first.any():
            assert self.goals is not None
            new = np.flatnonzero(first)
            log_q = likelihoods(self.model, patches[new], self.goals[rows[new]])
            self.post.update(rows[new], cells[new], log_q, self.temperature)

    def _decide(self, rows: np.ndarray, cells: np.ndarray, left: np.ndarray) -> np.ndarray:
        mass = self.post.mass(rows)
        if self.record:
            for r, cell, m in zip(rows, cells, mass, strict=True):
                self.frames[int(r)].append((int(cell), m.copy()))
        if self.greedy:
            return self._towards_mode(mass, cells)
        horizon = int(left.max()) if len(left) else 1
        if np.all(left == horizon):  # the batched evaluator: every running episode is in step
            actions, _ = self.planner.plan(mass, cells, horizon)
            return actions
        out = np.zeros(len(rows), dtype=np.int64)
        for h in np.unique(left):
            idx = np.flatnonzero(left == h)
            out[idx], _ = self.planner.plan(mass[idx], cells[idx], int(h))
        return out

    def _towards_mode(self, mass: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """The first move of a shortest path to the posterior's mode (up, right, down, left
        first; where no mass is left, the first valid move)."""
        cols = self.grid.cols
        mode = mass.argmax(axis=1)
        mr, mc = np.divmod(mode, cols)
        r, c = np.divmod(cells, cols)
        out = np.where(mr < r, 0, np.where(mc > c, 1, np.where(mr > r, 2, np.where(mc < c, 3, -1))))
        empty = (out < 0) | ~(mass.max(axis=1) > 0)
        if empty.any():
            nbr = self.planner.nbr[cells[empty]]
            out[empty] = (nbr >= 0).argmax(axis=1)
        return out.astype(np.int64)

    # -- gym loop ---------------------------------------------------------------------------------
    def _single(self, observation: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        feats = self.featuriser.single(observation)
        d = int(self._encoder.dim)
        return feats[:, :d], feats[:, d : 2 * d]

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        super().reset(observation, info, seed)
        row, col = (int(x) for x in np.asarray(observation["position"]).reshape(2))
        cell = np.array([row * self.grid.cols + col])
        if self.uses_likelihood:
            patch, goal = self._single(observation)
            self._begin(cell, goal)
            self._evidence(np.array([0]), cell, patch)
        else:
            self._begin(cell, None)

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        row, col = (int(x) for x in np.asarray(observation["position"]).reshape(2))
        cell = np.array([row * self.grid.cols + col])
        rows = np.array([0])
        patch = self._single(observation)[0] if self.uses_likelihood else None
        self._evidence(rows, cell, patch)
        left = np.array([int(self.spec.budget) - int(observation["step"])])
        return int(self._decide(rows, cell, left)[0])

    # -- batched ----------------------------------------------------------------------------------
    def reset_batch(self, batch: Any, seed: int) -> None:
        pos = np.asarray(batch.positions, dtype=np.int64)
        cells = pos[:, 0] * self.grid.cols + pos[:, 1]
        goals = self.featuriser.batch_goals(batch) if self.uses_likelihood else None
        self._begin(cells, goals)
        patches = self.featuriser.batch_patches(batch) if self.uses_likelihood else None
        self._evidence(np.arange(batch.n), cells, patches)

    def act_batch(self, batch: Any) -> np.ndarray:
        """Actions of the running episodes (0 for those that ended: ignored)."""
        actions = np.zeros(batch.n, dtype=np.int64)
        rows = np.flatnonzero(batch.active)
        if not len(rows):
            return actions
        pos = np.asarray(batch.positions, dtype=np.int64)[rows]
        cells = pos[:, 0] * self.grid.cols + pos[:, 1]
        patches = None
        if self.uses_likelihood:
            patches = self.featuriser.batch_patches(batch)[rows]
        self._evidence(rows, cells, patches)
        left = int(batch.budget) - np.asarray(batch.steps, dtype=np.int64)[rows]
        actions[rows] = self._decide(rows, cells, left)
        return actions


class NoPriorBeliefAgent(BeliefAgent):
    """Ablation: a uniform prior over the other cells instead of the track's."""

    name = "belief-noprior"
    summary = "ablation: belief search with a uniform prior (not the track's)"
    uses_prior = False


class NoLikelihoodBeliefAgent(BeliefAgent):
    """Ablation: the prior alone (each visited cell only says "not here"); never looks, so it
    should reach the exact blind optimum: the planner's check."""

    name = "belief-nolikelihood"
    summary = "ablation: belief search on the track prior alone (should equal the blind optimum)"
    uses_likelihood = False


class GreedyBeliefAgent(BeliefAgent):
    """Ablation: no planning; one step towards the posterior's mode."""

    name = "belief-greedy"
    summary = "ablation: belief search walking to the posterior's mode (no planner)"
    greedy = True
