"""Run an agent on a manifest's fixed episodes and collect one record per episode and trial.

Two paths, same rules, same records:

* **batched**: for agents with ``reset_batch`` / ``act_batch``. All episodes of a chunk advance
  together as numpy arrays (positions, step counters, action masks), so there is no Python loop
  per step and episode. The agent sees a read-only :class:`~agl_bench.agents.base.BatchView`:
  the current patches (or their cached vectors), the goals, its positions, steps, masks and past
  actions, and nothing of the episodes themselves.
* **gym loop**: the plain per-episode ``gymnasium`` loop over :class:`~agl_bench.env.AGLEnv`, for
  every other agent; its ``info`` carries an opaque token instead of the episode id.

Every episode's random stream is seeded from ``(seed + trial, episode id)`` alone
(:func:`episode_seed`), so records do not depend on batch size, episode order or sharding.

Both record, per episode and trial: ``episode_id``, ``area_id``, ``distance``, ``start``, ``goal``,
``success``, ``steps``, ``path`` (visited cells, start first), ``final_distance`` and ``trial``.
"""

from __future__ import annotations

import gc
import hashlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from agl_bench.agents.base import (
    AgentProtocol,
    BatchView,
    EpisodeRandom,
    PrivilegedBatchView,
    TaskSpec,
    _splitmix,
    as_agent,
    splitmix_int,
    supports_batch,
)
from agl_bench.areas import AreaStore
from agl_bench.env import AGLEnv
from agl_bench.errors import AglError, ProtocolError
from agl_bench.manifest import Manifest
from agl_bench.protocol import action_masks, apply_actions, check_budget, check_modality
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


def episode_key(episode_id: str) -> int:
    """A 64-bit hash of an episode id (sha256), the episode's part of its seed."""
    digest = hashlib.sha256(f"agl-bench/v1|episode|{episode_id}".encode()).digest()
    return int.from_bytes(digest[:8], "little")


def episode_seed(trial_seed: int, episode_id: str) -> int:
    """The seed of one episode's random stream: a function of ``(trial seed, episode id)`` alone,
    so no result depends on batch size, episode order or sharding (``< 2**62``)."""
    mixed = splitmix_int(episode_key(episode_id) ^ splitmix_int(int(trial_seed) & (2**64 - 1)))
    return mixed >> 2


def episode_seeds(trial_seed: int, keys: np.ndarray) -> np.ndarray:
    """:func:`episode_seed` of many episodes at once, from their :func:`episode_key` values."""
    t = np.uint64(splitmix_int(int(trial_seed) & (2**64 - 1)))
    with np.errstate(over="ignore"):
        return (_splitmix(keys ^ t) >> np.uint64(2)).astype(np.int64)


class _World:
    """What the evaluator knows about a chunk of episodes, behind a :class:`BatchView`.

    Agents never get this object; the view asks it only for the current cells and the goals.
    """

    def __init__(self, episodes: Sequence[Episode], store: AreaStore, modality: str) -> None:
        self.episodes, self.store, self.modality = episodes, store, modality
        self._cells: np.ndarray | None = None
        self._area_index: np.ndarray | None = None
        self.windows = np.array([e.window for e in episodes], dtype=np.int64).reshape(-1, 2)
        self._emb: dict[str, Any] = {}
        self._goal_vectors: dict[str, np.ndarray] = {}

    def _gather(self) -> tuple[np.ndarray, np.ndarray]:
        if self._cells is None:
            ids = sorted({e.area_id for e in self.episodes})
            where = {a: i for i, a in enumerate(ids)}
            self._cells = np.stack([self.store.cells(a) for a in ids])
            self._area_index = np.array([where[e.area_id] for e in self.episodes])
        assert self._area_index is not None
        return self._cells, self._area_index

    def patches(self, positions: np.ndarray) -> np.ndarray:
        cells, area = self._gather()
        rows = positions[:, 0] + self.windows[:, 0]
        cols = positions[:, 1] + self.windows[:, 1]
        return cells[area, rows, cols]

    def goals(self) -> np.ndarray | list[str]:
        if self.modality == "text":
            out = []
            for e in self.episodes:
                gr, gc = e.goal[0] + e.window[0], e.goal[1] + e.window[1]
                out.append(e.text if e.text is not None else self.store.text(e.area_id, gr, gc))
            return out
        if self.modality == "ground":
            shape = self._gather()[0].shape[3:5]
            return np.stack([self.store.ground(str(e.ground), shape) for e in self.episodes])
        goal_cells = {a: self.store.cells(a, "goal") for a in {e.area_id for e in self.episodes}}
        return np.stack(
            [
                goal_cells[e.area_id][e.goal[0] + e.window[0], e.goal[1] + e.window[1]]
                for e in self.episodes
            ]
        )

    def _embeddings(self, cache: Any) -> tuple[Any, np.ndarray]:
        from agl_bench.cache import SplitEmbeddings

        key = str(cache.encoder.encoder_id)
        if key not in self._emb:
            manifest = self.store.manifest
            area = self.episodes[0].area_id
            split = next((s for s in manifest.splits if area in manifest.areas(s)), None)
            if split is None:
                raise AglError(f"area {area!r} is in no split of manifest {manifest.id}")
            emb = SplitEmbeddings(cache, manifest, split, self.modality)
            index = np.array([emb.cells.index_of(e.area_id) for e in self.episodes])
            self._emb[key] = (emb, index)
        return self._emb[key]

    def patch_vectors(self, cache: Any, positions: np.ndarray) -> np.ndarray:
        emb, index = self._embeddings(cache)
        win = self.windows
        return np.asarray(
            emb.cells.lookup(index, positions[:, 0] + win[:, 0], positions[:, 1] + win[:, 1]),
            dtype=np.float32,
        )

    def goal_vectors(self, cache: Any) -> np.ndarray:
        key = str(cache.encoder.encoder_id)
        if key not in self._goal_vectors:
            emb, _ = self._embeddings(cache)
            vectors = np.stack([emb.goal(e) for e in self.episodes]).astype(np.float32)
            self._goal_vectors[key] = vectors
        return self._goal_vectors[key].copy()


class _BlankWorld(_World):
    """A world whose every patch and goal is blank (zeros, empty texts): what the checker's leak
    test runs on. An agent that only uses its observations becomes a blind agent here, so it
    cannot beat the exact blind reference; one that reads the goal some other way can."""

    def patches(self, positions: np.ndarray) -> np.ndarray:
        return np.zeros_like(super().patches(positions))

    def goals(self) -> np.ndarray | list[str]:
        goals = super().goals()
        return [""] * len(goals) if isinstance(goals, list) else np.zeros_like(goals)

    def patch_vectors(self, cache: Any, positions: np.ndarray) -> np.ndarray:
        return np.zeros((len(positions), int(cache.encoder.dim)), dtype=np.float32)

    def goal_vectors(self, cache: Any) -> np.ndarray:
        return np.zeros((len(self.episodes), int(cache.encoder.dim)), dtype=np.float32)


def batch_arrays(n: int, budget: int) -> dict[str, np.ndarray]:
    """The per-episode arrays the batched core updates in place (and a view shows read-only)."""
    return {
        "positions": np.zeros((n, 2), dtype=np.int64),
        "steps": np.zeros(n, dtype=np.int64),
        "active": np.ones(n, dtype=bool),
        "action_mask": np.zeros((n, 4), dtype=bool),
        "last_actions": np.full(n, -1, dtype=np.int64),
        "actions": np.full((n, budget), -1, dtype=np.int64),
    }


def make_view(
    source: Any,
    spec: TaskSpec,
    arrays: dict[str, np.ndarray],
    seeds: Sequence[int] | np.ndarray,
    goals: np.ndarray | None = None,
) -> BatchView:
    """The view an agent gets; a privileged one (with the goals) only for a privileged run."""
    rng = EpisodeRandom(seeds)
    args = (source, spec.grid, spec.budget, spec.modality, arrays, rng)
    if goals is not None:
        distances = np.abs(goals - arrays["positions"]).sum(axis=1)
        return PrivilegedBatchView(*args, goal_positions=goals.copy(), distances=distances)
    return BatchView(*args)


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
    batch_size: int | None = None,
    progress: bool = False,
    blank_observations: bool = False,
) -> Run:
    """Run ``agent`` on the split's fixed episodes, ``trials`` times with seeds ``seed + t``.

    Args:
        agent: Any object following the agent protocol (or a minimal one with ``act``).
        manifest: The manifest.
        split: Split to evaluate (``test`` or ``val``).
        budget: Step budget B.
        distances: Distances to evaluate (default: the manifest's set).
        modality: Goal modality.
        trials: Trials (default 5 for stochastic agents, 1 otherwise).
        seed: Seed of trial 0; trial ``t`` uses ``seed + t``.
        mode: ``auto`` (batched when the agent supports it), ``batched`` or ``gym``.
        episodes: Episodes to run instead of the split's (e.g. every pair of the grid).
        batch_size: Episodes per chunk on the batched path (never changes a record; default:
            the agent's ``eval_batch_size`` if it has one, else 65,536). Learned agents bound it
            so that their activations stay small; chunks are evaluated one after another.
        progress: Show a progress bar.
        blank_observations: Replace every patch and goal by a blank one (zeros, empty text):
            the agent checker's leak test.
    """
    agent = as_agent(agent, str(getattr(agent, "name", type(agent).__name__)))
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
        episodes, wanted = select_episodes(manifest, split, distances)
    else:
        wanted = tuple(distances) if distances is not None else ()
    if not episodes:
        raise ProtocolError(f"no episodes to run in split {split!r}")
    if not wanted:
        wanted = tuple(sorted({e.distance for e in episodes}))
    if batch_size is None:
        batch_size = int(getattr(agent, "eval_batch_size", None) or 1 << 16)
    if batch_size < 1:
        raise ProtocolError(f"batch_size must be >= 1, got batch_size={batch_size}")
    n_trials = trials if trials is not None else (5 if agent.stochastic else 1)
    if n_trials < 1:
        raise ProtocolError(f"trials must be >= 1, got trials={n_trials}")
    if mode == "auto":
        mode = "batched" if supports_batch(agent) else "gym"
    if mode == "batched" and not supports_batch(agent):
        raise AglError(f"agent {agent.name!r} has no act_batch/reset_batch; use mode='gym'")
    if mode not in ("batched", "gym"):
        raise ProtocolError(f"mode must be auto, batched or gym, got mode={mode!r}")

    privileged = bool(agent.privileged)
    store = AreaStore(manifest)
    first = store.area(episodes[0].area_id)
    spec = TaskSpec(
        manifest.grid,
        budget,
        modality,
        (*first.cell_px, 3),
        tuple(wanted),
        privileged,
        manifest.track.name,
    )
    agent.setup(spec)
    seeds = [seed + t for t in range(n_trials)]
    keys = np.array([episode_key(e.episode_id) for e in episodes], dtype=np.uint64)
    records: list[Record] = []
    bar = tqdm(total=len(episodes) * n_trials, unit="ep", disable=not progress, desc=agent.name)
    with gc_paused():
        for trial, trial_seed in enumerate(seeds):
            if mode == "batched":
                for start in range(0, len(episodes), batch_size):
                    chunk = episodes[start : start + batch_size]
                    chunk_seeds = episode_seeds(trial_seed, keys[start : start + batch_size])
                    records.extend(
                        _run_batched(
                            agent,
                            chunk,
                            store,
                            spec,
                            trial,
                            trial_seed,
                            chunk_seeds,
                            blank_observations,
                        )
                    )
                    bar.update(len(chunk))
            else:
                env = AGLEnv(
                    manifest, split=split, budget=budget, modality=modality, privileged=privileged
                )
                env.store = store
                env.blank_observations = blank_observations
                for episode in episodes:
                    records.append(_run_gym(agent, env, episode, trial, trial_seed))
                    bar.update(1)
    bar.close()
    return Run(records, n_trials, seeds, mode, spec)


def _run_gym(
    agent: AgentProtocol, env: AGLEnv, episode: Episode, trial: int, trial_seed: int
) -> Record:
    obs, info = env.reset(options={"task": _task_option(episode)})
    agent.reset(obs, info, episode_seed(trial_seed, episode.episode_id))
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
        **({"text": episode.text} if episode.text is not None else {}),
        **({"ground": episode.ground} if episode.ground is not None else {}),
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
    spec: TaskSpec,
    starts: np.ndarray,
    goals: np.ndarray,
    source: Any,
    seeds: Sequence[int] | np.ndarray,
    reset_seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vectorised core: returns ``(success, steps, paths)``; ``paths`` is ``(n, B+1)`` cell
    indices padded with -1 after the episode ends.

    Args:
        agent: A batched agent.
        spec: The run's task spec (``spec.privileged`` decides which view the agent gets).
        starts, goals: ``(n, 2)`` cells.
        source: What answers the view's ``patches`` / ``goals`` / vector look-ups.
        seeds: ``(n,)`` per-episode seeds of the view's :class:`EpisodeRandom`.
        reset_seed: The ``seed`` argument of ``reset_batch`` (agents should use ``batch.rng``).
    """
    grid, budget = spec.grid, spec.budget
    n = len(starts)
    arrays = batch_arrays(n, budget)
    pos, steps, active = arrays["positions"], arrays["steps"], arrays["active"]
    pos[:] = starts
    arrays["action_mask"][:] = action_masks(grid, pos)
    success = np.zeros(n, dtype=bool)
    paths = np.full((n, budget + 1), -1, dtype=np.int32)
    paths[:, 0] = pos[:, 0] * grid.cols + pos[:, 1]
    view = make_view(source, spec, arrays, seeds, goals if spec.privileged else None)
    agent.reset_batch(view, reset_seed)
    for t in range(budget):
        actions = np.asarray(agent.act_batch(view))
        if (
            actions.shape != (n,)
            or actions.dtype.kind not in "iu"
            or (n and (actions.min() < 0 or actions.max() > 3))
        ):
            raise AglError(
                f"agent {getattr(agent, 'name', agent)!r}: act_batch must return {n} integer "
                f"actions in 0..3, got shape {actions.shape} dtype {actions.dtype}"
            )
        actions = actions.astype(np.int64)
        moved, _valid = apply_actions(grid, pos, actions)
        live = active.copy()
        # Whole-array updates (np.where / in place), no boolean gather-scatter.
        np.copyto(pos, moved, where=live[:, None])
        steps += live
        np.copyto(arrays["last_actions"], actions, where=live)
        arrays["actions"][:, t] = np.where(live, actions, -1)
        paths[:, t + 1] = np.where(live, pos[:, 0] * grid.cols + pos[:, 1], -1)
        reached = live & (pos[:, 0] == goals[:, 0]) & (pos[:, 1] == goals[:, 1])
        success |= reached
        active &= ~reached
        arrays["action_mask"][:] = action_masks(grid, pos)
        if not active.any():
            break
    return success, steps, paths


def _run_batched(
    agent: Any,
    episodes: Sequence[Episode],
    store: AreaStore,
    spec: TaskSpec,
    trial: int,
    trial_seed: int,
    seeds: np.ndarray,
    blank: bool = False,
) -> list[Record]:
    grid = spec.grid
    starts = np.array([e.start for e in episodes], dtype=np.int64)
    goals = np.array([e.goal for e in episodes], dtype=np.int64)
    source = (_BlankWorld if blank else _World)(episodes, store, spec.modality)
    success, steps, paths = run_batched_arrays(
        agent, spec, starts, goals, source, seeds, reset_seed=trial_seed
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
