"""Run an agent on a manifest's fixed episodes and collect one record per episode and trial.

Two paths, same rules:

* **batched**: for agents with ``reset_batch`` / ``act_batch``. All episodes of a chunk advance
  together as numpy arrays (positions, step counters, action masks), so there is no Python loop
  per step and episode. Observations (patches, goals) are gathered only if the agent asks.
* **gym loop**: the plain per-episode ``gymnasium`` loop over :class:`~agl_bench.env.AGLEnv`, for
  every other agent.

Both record, per episode and trial: ``episode_id``, ``area_id``, ``distance``, ``start``, ``goal``,
``success``, ``steps``, ``path`` (visited cells, start first), ``final_distance`` and ``trial``.
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from agl_bench.agents.base import AgentProtocol, TaskSpec, supports_batch
from agl_bench.areas import AreaStore
from agl_bench.env import AGLEnv
from agl_bench.episodes import stream
from agl_bench.errors import AglError, ProtocolError
from agl_bench.manifest import Manifest
from agl_bench.protocol import ACTION_DELTAS, Grid, check_budget, check_modality
from agl_bench.specs import Episode

Record = dict[str, Any]


@contextmanager
def gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector while many acyclic records are built.

    Episode records hold no reference cycles, yet allocating hundreds of thousands of them makes
    the collector scan every young object again and again (most of the batched evaluator's time).
    Reference counting still frees everything; the collector is restored afterwards.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


@dataclass
class BatchState:
    """The state of ``n`` episodes that advance together, as an agent's ``act_batch`` sees it.

    Attributes:
        grid: The agent's grid.
        budget: Step budget B.
        modality: Goal modality.
        episodes: The episodes, in batch order.
        positions: ``(n, 2)`` current ``(row, col)``.
        steps: ``(n,)`` steps taken so far.
        active: ``(n,)`` episodes still running (the others' actions are ignored).
        action_mask: ``(n, 4)`` valid actions at the current positions.
        last_actions: ``(n,)`` previous action (-1 before the first step).
        goal_positions: ``(n, 2)`` goal cells, only for privileged agents (else None).
    """

    grid: Grid
    budget: int
    modality: str
    episodes: Sequence[Episode]
    positions: np.ndarray
    steps: np.ndarray
    active: np.ndarray
    action_mask: np.ndarray
    last_actions: np.ndarray
    goal_positions: np.ndarray | None
    _store: AreaStore = field(repr=False)
    _cells: np.ndarray | None = field(default=None, repr=False)
    _area_index: np.ndarray | None = field(default=None, repr=False)
    _windows: np.ndarray | None = field(default=None, repr=False)

    @property
    def n(self) -> int:
        return len(self.episodes)

    def _gather(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._cells is None:
            ids = sorted({e.area_id for e in self.episodes})
            where = {a: i for i, a in enumerate(ids)}
            self._cells = np.stack([self._store.cells(a) for a in ids])
            self._area_index = np.array([where[e.area_id] for e in self.episodes])
            self._windows = np.array([e.window for e in self.episodes], dtype=np.int64)
        assert self._area_index is not None and self._windows is not None
        return self._cells, self._area_index, self._windows

    def patches(self) -> np.ndarray:
        """``(n, h, w, 3)`` patches under the agents now."""
        cells, area, win = self._gather()
        rows = self.positions[:, 0] + win[:, 0]
        cols = self.positions[:, 1] + win[:, 1]
        return cells[area, rows, cols]

    def goals(self) -> np.ndarray | list[str]:
        """Goal descriptions: ``(n, h, w, 3)`` patches or photos, or a list of texts."""
        if self.modality == "text":
            out = []
            for e in self.episodes:
                gr, gc = e.goal[0] + e.window[0], e.goal[1] + e.window[1]
                out.append(e.text if e.text is not None else self._store.text(e.area_id, gr, gc))
            return out
        if self.modality == "ground":
            shape = self._gather()[0].shape[3:5]
            return np.stack([self._store.ground(str(e.ground), shape) for e in self.episodes])
        goal_cells = {a: self._store.cells(a, "goal") for a in {e.area_id for e in self.episodes}}
        return np.stack(
            [
                goal_cells[e.area_id][e.goal[0] + e.window[0], e.goal[1] + e.window[1]]
                for e in self.episodes
            ]
        )


def batch_action_mask(grid: Grid, positions: np.ndarray) -> np.ndarray:
    """``(n, 4)`` valid actions (up, right, down, left) at ``(n, 2)`` positions."""
    r, c = positions[:, 0], positions[:, 1]
    return np.stack([r > 0, c < grid.cols - 1, r < grid.rows - 1, c > 0], axis=1)


@dataclass(frozen=True)
class Run:
    """Everything an evaluation produced, before scoring."""

    records: list[Record]
    trials: int
    seeds: list[int]
    mode: str
    spec: TaskSpec


def select_episodes(
    manifest: Manifest, split: str, distances: Sequence[int] | None
) -> tuple[list[Episode], tuple[int, ...]]:
    """The split's fixed episodes at ``distances`` (default: the manifest's distance set)."""
    episodes = manifest.episodes(split)
    available = manifest.distances
    wanted = tuple(distances) if distances is not None else available
    for d in wanted:
        manifest.grid.check_distance(d)
    missing = sorted(set(wanted) - set(available))
    if missing:
        raise ProtocolError(
            f"manifest {manifest.id} holds no episodes at C={missing}; its distance set is "
            f"{list(available)} (build a manifest with other distances, or pass --distances "
            f"{available[0]}-{available[-1]})"
        )
    keep = set(wanted)
    return [e for e in episodes if e.distance in keep], wanted


def evaluate(
    agent: AgentProtocol,
    manifest: Manifest,
    split: str = "test",
    budget: int = 10,
    distances: Sequence[int] | None = None,
    modality: str = "aerial",
    trials: int | None = None,
    seed: int = 0,
    mode: str = "auto",
    episodes: Sequence[Episode] | None = None,
    batch_size: int = 1 << 16,
    progress: bool = False,
) -> Run:
    """Run ``agent`` on the split's fixed episodes, ``trials`` times with seeds ``seed + t``.

    Args:
        agent: Any object following the agent protocol.
        manifest: The manifest.
        split: Split to evaluate (``test`` or ``val``).
        budget: Step budget B.
        distances: Distances to evaluate (default: the manifest's set).
        modality: Goal modality.
        trials: Trials (default 5 for stochastic agents, 1 otherwise).
        seed: Seed of trial 0; trial ``t`` uses ``seed + t``.
        mode: ``auto`` (batched when the agent supports it), ``batched`` or ``gym``.
        episodes: Episodes to run instead of the split's (e.g. every pair of the grid).
        batch_size: Episodes per chunk on the batched path.
        progress: Show a progress bar.
    """
    check_budget(budget)
    check_modality(modality)
    if modality not in manifest.modalities:
        raise ProtocolError(
            f"manifest {manifest.id} has no {modality!r} goals; it has {list(manifest.modalities)}"
        )
    allowed = getattr(agent, "modalities", None)
    if allowed is not None and modality not in allowed:
        raise ProtocolError(
            f"agent {agent.name!r} does not apply to {modality!r} goals (it takes "
            f"{', '.join(allowed)}): not applicable"
        )
    if episodes is None:
        episodes, _ = select_episodes(manifest, split, distances)
    if not episodes:
        raise ProtocolError(f"no episodes to run in split {split!r}")
    n_trials = trials if trials is not None else (5 if agent.stochastic else 1)
    if n_trials < 1:
        raise ProtocolError(f"trials must be >= 1, got trials={n_trials}")
    if mode == "auto":
        mode = "batched" if supports_batch(agent) else "gym"
    if mode == "batched" and not supports_batch(agent):
        raise AglError(f"agent {agent.name!r} has no act_batch/reset_batch; use mode='gym'")
    if mode not in ("batched", "gym"):
        raise ProtocolError(f"mode must be auto, batched or gym, got mode={mode!r}")

    store = AreaStore(manifest)
    first = store.area(episodes[0].area_id)
    spec = TaskSpec(
        manifest.grid, budget, modality, (*first.cell_px, 3), manifest.id, manifest.sha256
    )
    agent.setup(spec)
    seeds = [seed + t for t in range(n_trials)]
    records: list[Record] = []
    bar = tqdm(total=len(episodes) * n_trials, unit="ep", disable=not progress, desc=agent.name)
    with gc_paused():
        for trial, trial_seed in enumerate(seeds):
            if mode == "batched":
                for start in range(0, len(episodes), batch_size):
                    chunk = episodes[start : start + batch_size]
                    chunk_seed = int(stream(trial_seed, "chunk", start).integers(2**62))
                    records.extend(_run_batched(agent, chunk, store, spec, trial, chunk_seed))
                    bar.update(len(chunk))
            else:
                env = AGLEnv(
                    manifest,
                    split=split,
                    budget=budget,
                    modality=modality,
                    privileged=agent.privileged,
                )
                env.store = store
                for episode in episodes:
                    records.append(_run_gym(agent, env, episode, trial, trial_seed))
                    bar.update(1)
    bar.close()
    return Run(records, n_trials, seeds, mode, spec)


def _run_gym(
    agent: AgentProtocol, env: AGLEnv, episode: Episode, trial: int, trial_seed: int
) -> Record:
    obs, info = env.reset(options={"task": _task_option(episode)})
    episode_seed = int(stream(trial_seed, episode.episode_id).integers(2**62))
    agent.reset(obs, info, episode_seed)
    success, steps = False, 0
    while True:
        action = agent.act(obs, info)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if terminated or truncated:
            success = bool(terminated)
            break
    path = env.path
    final = env.grid.coords(path[-1])
    return _record(episode, trial, success, steps, path, final)


def _task_option(episode: Episode) -> dict[str, Any]:
    return {
        "episode_id": episode.episode_id,
        "area_id": episode.area_id,
        "start": episode.start,
        "goal": episode.goal,
        "window": episode.window,
    }


def _record(
    episode: Episode,
    trial: int,
    success: bool,
    steps: int,
    path: list[int],
    final: tuple[int, int],
) -> Record:
    return {
        "episode_id": episode.episode_id,
        "area_id": episode.area_id,
        "distance": episode.distance,
        "start": list(episode.start),
        "goal": list(episode.goal),
        "success": success,
        "steps": steps,
        "path": path,
        "final_distance": abs(final[0] - episode.goal[0]) + abs(final[1] - episode.goal[1]),
        "trial": trial,
    }


def run_batched_arrays(
    agent: Any,
    grid: Grid,
    budget: int,
    starts: np.ndarray,
    goals: np.ndarray,
    state_factory: Callable[..., BatchState],
    seed: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vectorised core: returns ``(success, steps, paths)``; ``paths`` is ``(n, B+1)`` cell
    indices padded with -1 after the episode ends."""
    n = len(starts)
    pos = starts.astype(np.int64, copy=True)
    steps = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    active = np.ones(n, dtype=bool)
    paths = np.full((n, budget + 1), -1, dtype=np.int32)
    paths[:, 0] = pos[:, 0] * grid.cols + pos[:, 1]
    state = state_factory(
        positions=pos,
        steps=steps,
        active=active,
        action_mask=batch_action_mask(grid, pos),
        last_actions=np.full(n, -1, dtype=np.int64),
    )
    agent.reset_batch(state, seed)
    for t in range(budget):
        state.action_mask = batch_action_mask(grid, pos)
        actions = np.asarray(agent.act_batch(state), dtype=np.int64)
        if actions.shape != (n,) or actions.min(initial=0) < 0 or actions.max(initial=0) > 3:
            raise AglError(
                f"agent {getattr(agent, 'name', agent)!r}: act_batch must return {n} actions in "
                f"0..3, got shape {actions.shape}"
            )
        moved = pos + ACTION_DELTAS[actions]
        inside = (
            (moved[:, 0] >= 0)
            & (moved[:, 0] < grid.rows)
            & (moved[:, 1] >= 0)
            & (moved[:, 1] < grid.cols)
        )
        step_now = active & inside
        pos[step_now] = moved[step_now]
        steps += active
        state.last_actions = np.where(active, actions, state.last_actions)
        paths[active, t + 1] = pos[active, 0] * grid.cols + pos[active, 1]
        reached = active & (pos[:, 0] == goals[:, 0]) & (pos[:, 1] == goals[:, 1])
        success |= reached
        active &= ~reached
        state.active = active
        if not active.any():
            break
    return success, steps, paths


def _run_batched(
    agent: Any,
    episodes: Sequence[Episode],
    store: AreaStore,
    spec: TaskSpec,
    trial: int,
    seed: int,
) -> list[Record]:
    grid = spec.grid
    starts = np.array([e.start for e in episodes], dtype=np.int64)
    goals = np.array([e.goal for e in episodes], dtype=np.int64)

    def factory(**arrays: np.ndarray) -> BatchState:
        return BatchState(
            grid=grid,
            budget=spec.budget,
            modality=spec.modality,
            episodes=episodes,
            goal_positions=goals.copy() if agent.privileged else None,
            _store=store,
            **arrays,
        )

    success, steps, paths = run_batched_arrays(
        agent, grid, spec.budget, starts, goals, factory, seed
    )
    # Build the records from whole-array conversions: one tolist() per array, not per episode.
    n = len(episodes)
    final = paths[np.arange(n), steps]
    final_distance = np.abs(final // grid.cols - goals[:, 0]) + np.abs(
        final % grid.cols - goals[:, 1]
    )
    rows, wins = paths.tolist(), success.tolist()
    out = []
    for episode, row, n_steps, win, dist in zip(
        episodes, rows, steps.tolist(), wins, final_distance.tolist(), strict=True
    ):
        out.append(
            {
                "episode_id": episode.episode_id,
                "area_id": episode.area_id,
                "distance": episode.distance,
                "start": list(episode.start),
                "goal": list(episode.goal),
                "success": win,
                "steps": n_steps,
                "path": row[: n_steps + 1],
                "final_distance": dist,
                "trial": trial,
            }
        )
    return out
