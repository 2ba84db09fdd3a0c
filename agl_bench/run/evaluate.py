"""Run an agent on a manifest's fixed episodes and collect one record per episode and trial.

Two paths, same rules, same records:

* **batched**: for agents with ``reset_batch`` / ``act_batch``. All episodes of a chunk advance
  together as numpy arrays (positions, step counters, action masks), so there is no Python loop
  per step and episode. The agent sees a read-only :class:`~agl_bench.agent_api.base.BatchView`:
  the current patches (or their cached vectors), the goals, its positions, steps, masks and past
  actions, and nothing of the episodes themselves.
* **gym loop**: the plain per-episode ``gymnasium`` loop over :class:`~agl_bench.run.env.AGLEnv`,
  for
  every other agent; its ``info`` carries an opaque token instead of the episode id.

Every episode's random stream is seeded from ``(run salt, seed + trial, episode id)`` alone
(:func:`episode_seed`), so records do not depend on batch size, episode order or sharding. The
**salt** is a per-run secret (drawn at random unless the caller passes one, and written to the
results only after the run): without it, an agent cannot invert the seed it is handed, or its
``rng``, back to the episode with the public episode generator. The episodes also run in a
salt-keyed shuffled order (records come back in manifest order), so the order in which an agent
meets them says nothing either. Passing the recorded salt again (``reproduce`` does) repeats a run
record for record.

Vectors (``batch.patch_vectors(cache)``) are looked up evaluator-side: no object an agent supplies
ever receives the manifest, an area id, a goal cell or an unvisited cell (:class:`Vectors`).

Both record, per episode and trial: ``episode_id``, ``area_id``, ``distance``, ``start``, ``goal``,
``success``, ``steps``, ``path`` (visited cells, start first), ``final_distance`` and ``trial``.
"""

from __future__ import annotations

import gc
import hashlib
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from agl_bench.agent_api.base import (
    AgentProtocol,
    BatchView,
    EpisodeRandom,
    PrivilegedBatchView,
    TaskSpec,
    _splitmix,
    as_agent,
    splitmix_int,
)
from agl_bench.core.errors import AglError, ProtocolError
from agl_bench.core.protocol import action_masks, step_batch
from agl_bench.core.specs import Episode
from agl_bench.data.areas import AreaStore
from agl_bench.data.manifest import Manifest
from agl_bench.run.env import AGLEnv
from agl_bench.run.spec import RunSettings, RunSpec
from agl_bench.score.results import EpisodeRecord

if TYPE_CHECKING:
    from typing import Unpack  # Python 3.11; annotations only (the package runs on 3.10)

Record = EpisodeRecord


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


#: The salt of runs before salts existed (and of a caller who passes ``salt=""`` on purpose): the
#: episode seeds are then public functions of the episode ids, and results say so.
PUBLIC_SALT = ""


def episode_key(episode_id: str, salt: str = PUBLIC_SALT) -> int:
    """A 64-bit hash (sha256) of an episode id and the run's salt: the episode's part of its
    seed. With the public salt it is the hash of the id alone (as before salts existed)."""
    if salt:
        text = f"agl-bench/v2|episode|{salt}|{episode_id}"
    else:
        text = f"agl-bench/v1|episode|{episode_id}"
    digest = hashlib.sha256(text.encode()).digest()
    return int.from_bytes(digest[:8], "little")


def episode_seed(trial_seed: int, episode_id: str, salt: str = PUBLIC_SALT) -> int:
    """The seed of one episode's random stream: a function of ``(salt, trial seed, episode id)``
    alone, so no result depends on batch size, episode order or sharding (``< 2**62``)."""
    key = episode_key(episode_id, salt)
    mixed = splitmix_int(key ^ splitmix_int(int(trial_seed) & (2**64 - 1)))
    return mixed >> 2


def run_order(episodes: Sequence[Episode], salt: str) -> list[int]:
    """The order in which a run meets its episodes: sorted by a salt-keyed hash of their ids (a
    shuffle nobody can predict without the salt); manifest order under the public salt."""
    if not salt:
        return list(range(len(episodes)))
    keys = [
        hashlib.sha256(f"agl-bench/v2|order|{salt}|{e.episode_id}".encode()).digest()
        for e in episodes
    ]
    return sorted(range(len(episodes)), key=keys.__getitem__)


def episode_seeds(trial_seed: int, keys: np.ndarray) -> np.ndarray:
    """:func:`episode_seed` of many episodes at once, from their :func:`episode_key` values."""
    t = np.uint64(splitmix_int(int(trial_seed) & (2**64 - 1)))
    with np.errstate(over="ignore"):
        return (_splitmix(keys ^ t) >> np.uint64(2)).astype(np.int64)


#: Encoders the evaluator built itself from a built-in spec, by ``(spec, device, half, batch)``.
_REBUILT: dict[tuple[str, str | None, bool, int], Any] = {}
#: Backends whose code is the evaluator's own (an entry-point encoder is the submitter's code).
_OWN_BACKENDS = "agl_bench.encoders."


def _rebuild(encoder: Any, encoder_id: str) -> Any:
    """The evaluator's own copy of a built-in encoder, from the ``build_args`` that
    :func:`~agl_bench.encoders.base.make_encoder` attached; None unless that gives an encoder of
    one of agl_bench's own backends with the same ``encoder_id``."""
    from agl_bench.encoders.base import make_encoder

    args = getattr(encoder, "build_args", None)
    if not isinstance(args, dict):
        return None
    spec, device = args.get("spec"), args.get("device")
    half, batch = args.get("half"), args.get("batch_size")
    if not (
        isinstance(spec, str)
        and (device is None or isinstance(device, str))
        and isinstance(half, bool)
        and isinstance(batch, int)
        and not isinstance(batch, bool)
    ):
        return None
    key = (spec, device, half, batch)
    built = _REBUILT.get(key)
    if built is None:
        try:
            built = make_encoder(spec, device=device, half=half, batch_size=batch)
        except AglError:
            return None
        if not type(built).__module__.startswith(_OWN_BACKENDS):
            return None
        _REBUILT[key] = built
    return built if str(built.encoder_id) == encoder_id else None


class Vectors:
    """Evaluator-side vector look-ups for the batched view (``batch.patch_vectors(cache)``).

    An agent names its encoder by passing its cache (or the encoder itself); the evaluator reads
    only the encoder's ``encoder_id`` and ``build_args``, then

    * **cache**: uses an encoder the caller trusted (``evaluate(encoders=[...])``) with that id,
      or builds the same built-in encoder itself (checked: one of agl_bench's own backends, the
      same ``encoder_id``), and reads *its* embedding cache of the split;
    * **observed**: for any other encoder, encodes exactly what the agent observes (its current
      patches and its goals) with the agent's encoder, rounded to float16 as the cache stores
      vectors. Nothing else reaches the agent's code: no manifest, area id, goal cell or unvisited
      cell.

    Args:
        trusted: Encoders the caller vouches for (their code runs on every cell of the split).
        root: Embedding cache folder (default: the data home's).
    """

    def __init__(
        self, trusted: Sequence[Any] = (), root: Any = None, progress: bool = False
    ) -> None:
        self._trusted = {str(e.encoder_id): e for e in trusted}
        self.root = root
        #: Show a bar per split and view while the cache embeds (a first run's longest wait).
        self.progress = progress
        self._caches: dict[str, Any] = {}
        #: encoder_id -> ``cache`` or ``observed``: how the run's vectors were computed.
        self.used: dict[str, str] = {}

    def resolve(self, cache: Any) -> tuple[str, Any, Any]:
        """``(encoder_id, the evaluator's EmbeddingCache or None, the agent's encoder)``."""
        from agl_bench.data.cache import EmbeddingCache

        encoder = getattr(cache, "encoder", None)
        if encoder is None:
            encoder = cache
        encoder_id = str(encoder.encoder_id)
        if encoder_id not in self.used:
            trusted = self._trusted.get(encoder_id) or _rebuild(encoder, encoder_id)
            if trusted is not None:
                self._caches[encoder_id] = EmbeddingCache(
                    trusted, root=self.root, progress=self.progress
                )
                self.used[encoder_id] = "cache"
            else:
                self.used[encoder_id] = "observed"
        return encoder_id, self._caches.get(encoder_id), encoder


def _observed_vectors(encoder: Any, items: Any, modality: str, n: int) -> np.ndarray:
    """The agent's encoder on what the agent observes, checked and rounded as the cache rounds."""
    try:
        out = np.asarray(encoder.encode(items, modality), dtype=np.float32)
    except AglError:
        raise
    except Exception as exc:
        raise AglError(
            f"the agent's encoder failed on {n} observed {modality} items: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    dim = int(encoder.dim)
    if out.shape != (n, dim) or not np.isfinite(out).all():
        raise AglError(
            f"the agent's encoder returned {out.shape} vectors for {n} {modality} items; "
            f"expected ({n}, {dim}) finite rows"
        )
    return out.astype(np.float16).astype(np.float32)


class _World:
    """What the evaluator knows about a chunk of episodes, behind a :class:`BatchView`.

    Agents never get this object; the view asks it only for the current cells and the goals.
    """

    def __init__(
        self,
        episodes: Sequence[Episode],
        store: AreaStore,
        modality: str,
        vectors: Vectors | None = None,
    ) -> None:
        self.episodes, self.store, self.modality = episodes, store, modality
        self.vectors = vectors if vectors is not None else Vectors()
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

    def _embeddings(self, key: str, cache: Any) -> tuple[Any, np.ndarray]:
        from agl_bench.data.cache import SplitEmbeddings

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
        key, own, encoder = self.vectors.resolve(cache)
        if own is None:
            return _observed_vectors(encoder, self.patches(positions), "aerial", len(positions))
        emb, index = self._embeddings(key, own)
        win = self.windows
        return np.asarray(
            emb.cells.lookup(index, positions[:, 0] + win[:, 0], positions[:, 1] + win[:, 1]),
            dtype=np.float32,
        )

    def goal_vectors(self, cache: Any) -> np.ndarray:
        key, own, encoder = self.vectors.resolve(cache)
        if key not in self._goal_vectors:
            if own is None:
                vectors = _observed_vectors(
                    encoder, self.goals(), self.modality, len(self.episodes)
                )
            else:
                emb, _ = self._embeddings(key, own)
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
        _, _, encoder = self.vectors.resolve(cache)
        return np.zeros((len(positions), int(encoder.dim)), dtype=np.float32)

    def goal_vectors(self, cache: Any) -> np.ndarray:
        _, _, encoder = self.vectors.resolve(cache)
        return np.zeros((len(self.episodes), int(encoder.dim)), dtype=np.float32)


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
    #: What the agent was told (:class:`TaskSpec`).
    spec: TaskSpec
    #: The run's settings, settled for the agent (:meth:`RunSpec.for_agent`).
    settings: RunSpec
    #: The run's episodes, in the order its records follow (within each trial).
    episodes: list[Episode]
    #: How the batched view's vectors were computed, per encoder id (``cache`` / ``observed``).
    vectors: dict[str, str]

    @property
    def trials(self) -> int:
        assert self.settings.trials is not None
        return self.settings.trials

    @property
    def seeds(self) -> list[int]:
        return self.settings.seeds

    @property
    def mode(self) -> str:
        """``batched`` or ``gym``."""
        return self.settings.mode

    @property
    def salt(self) -> str:
        """The run's salt (secret until the run is over; pass it again to repeat it exactly)."""
        return self.settings.salt


def evaluate(
    agent: AgentProtocol,
    manifest: Manifest,
    *,
    episodes: Sequence[Episode] | None = None,
    progress: bool = False,
    blank_observations: bool = False,
    encoders: Sequence[Any] = (),
    shuffle: bool = True,
    **settings: Unpack[RunSettings],
) -> Run:
    """Run ``agent`` on the split's fixed episodes, ``trials`` times with seeds ``seed + t``.

    The run's settings (``split`` ... ``batch_size``, :class:`~agl_bench.run.spec.RunSettings`)
    go, unread, to :meth:`RunSpec.resolve <agl_bench.run.spec.RunSpec.resolve>`, which decides
    their defaults; :func:`run_spec` runs a spec already resolved.

    Args:
        agent: Any object following the agent protocol (or a minimal one with ``act``).
        manifest: The manifest.
        split: Split to evaluate (``test`` or ``val``).
        budget: Step budget B (default: the manifest's track's for its grid: 10 on the paper
            track's 5 x 5, 14 on the search track's 8 x 8).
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
        salt: The run's secret salt (default: a fresh random one). Every episode seed and the
            episode order depend on it; the run returns it (``Run.salt``) and results record it
            after the run. Pass a recorded salt to repeat a run exactly; ``""`` (public seeds, as
            before salts) only to repeat such an old run.
        encoders: Encoders the caller trusts to run on every cell of the split (their vectors
            come from the embedding cache); built-in encoders are trusted without it.
        shuffle: Meet the episodes in the salt-keyed order (the default); False: in the order
            given (the agent checker's order test). Records come back in the given order.
    """
    agent = as_agent(agent, str(getattr(agent, "name", type(agent).__name__)))
    spec = RunSpec.resolve(manifest, episodes=episodes, **settings)
    return run_spec(
        agent,
        manifest,
        spec,
        episodes=episodes,
        progress=progress,
        blank_observations=blank_observations,
        encoders=encoders,
        shuffle=shuffle,
    )


def run_spec(
    agent: AgentProtocol,
    manifest: Manifest,
    spec: RunSpec,
    *,
    episodes: Sequence[Episode] | None = None,
    progress: bool = False,
    blank_observations: bool = False,
    encoders: Sequence[Any] = (),
    shuffle: bool = True,
) -> Run:
    """Run ``agent`` as ``spec`` says (:class:`~agl_bench.run.spec.RunSpec`, resolved once by
    the caller); :func:`evaluate` is this with the spec built from its keyword arguments.
    ``episodes``, ``progress``, ``blank_observations``, ``encoders`` and ``shuffle`` are as in
    :func:`evaluate`."""
    agent = as_agent(agent, str(getattr(agent, "name", type(agent).__name__)))
    spec = spec.for_agent(agent)
    if episodes is None:
        episodes = manifest.select(spec.split, spec.distances)[0]
    listed = list(episodes)  # the order given: records come back in it
    if not listed:
        raise ProtocolError(f"no episodes to run in split {spec.split!r}")
    assert spec.trials is not None and spec.batch_size is not None
    split, budget, modality, wanted = spec.split, spec.budget, spec.modality, spec.distances
    n_trials, mode, batch_size, salt = spec.trials, spec.mode, spec.batch_size, spec.salt
    privileged = bool(agent.privileged)
    store = AreaStore(manifest)
    first = store.area(episodes[0].area_id)
    task = TaskSpec(
        manifest.grid,
        budget,
        modality,
        (*first.cell_px, 3),
        tuple(wanted),
        privileged,
        manifest.track.name,
    )
    with agent_code(agent):
        agent.setup(task)
    seeds = spec.seeds
    # The run meets its episodes in a salt-keyed order; records go back to manifest order below.
    order = run_order(episodes, salt) if shuffle else list(range(len(episodes)))
    episodes = [listed[i] for i in order]
    keys = np.array([episode_key(e.episode_id, salt) for e in episodes], dtype=np.uint64)
    vectors = Vectors(encoders, progress=progress)
    records: list[Record] = []
    bar = tqdm(total=len(episodes) * n_trials, unit="ep", disable=not progress, desc=agent.name)
    with gc_paused(), agent_code(agent):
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
                            task,
                            trial,
                            trial_seed,
                            chunk_seeds,
                            blank_observations,
                            vectors,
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
                    records.append(_run_gym(agent, env, episode, trial, trial_seed, salt))
                    bar.update(1)
    bar.close()
    # Back to manifest order within each trial: records never show the run's order.
    n = len(order)
    rank = np.empty(n, dtype=np.int64)
    rank[np.asarray(order, dtype=np.int64)] = np.arange(n)
    records = [records[t * n + int(rank[i])] for t in range(n_trials) for i in range(n)]
    return Run(records, task, spec, listed, dict(vectors.used))


class AgentCodeError(AglError):
    """An exception raised inside an agent's own code (a plug-in's ``act``, ``reset``, ...): the
    agent's to fix, not agl-bench's; ``agl-bench --debug`` shows the agent's traceback."""


#: Files whose frames lead from the evaluator into an agent: the evaluator and the agent API
#: (``PluginAgent``, the views). The first frame past them is the agent's own method.
_RUNNER_FILES = (
    str(Path(__file__).resolve()),
    str(Path(sys.modules["agl_bench.agent_api.base"].__file__ or "").resolve()),
)
#: agl-bench's own code (the package root, the built-in agents inside it): a built-in agent's
#: exception is agl-bench's to fix.
_PACKAGE_DIR = str(Path(__file__).resolve().parents[1]) + os.sep


def _agent_raise_site(exc: BaseException) -> str | None:
    """Where a plug-in's own method raised ``exc`` (``file:line in function`` of the innermost
    frame), or None when it did not: the first frame of the traceback past the evaluator and
    the agent API decides, outside agl-bench a plug-in's, inside it a built-in agent's."""
    tb, plugin, last = exc.__traceback__, None, None
    while tb is not None:
        if plugin is None:
            name = str(Path(tb.tb_frame.f_code.co_filename).resolve())
            if name not in _RUNNER_FILES:
                plugin = not name.startswith(_PACKAGE_DIR)
        last, tb = tb, tb.tb_next
    if not plugin or last is None:
        return None
    code = last.tb_frame.f_code
    return f"{Path(code.co_filename).name}:{last.tb_lineno} in {code.co_name}"


@contextmanager
def agent_code(agent: Any) -> Iterator[None]:
    """Name the agent when its own code raises during a run: "agent 'x' raised KeyError: ...
    in its code (not agl-bench's)", instead of the catch-all that asks to report an agl-bench
    bug. agl-bench's own errors, and exceptions raised inside agl-bench's code, pass as they are."""
    try:
        yield
    except (AglError, KeyboardInterrupt, MemoryError, RecursionError):
        raise
    except Exception as exc:
        where = _agent_raise_site(exc)
        if where is None:
            raise
        name = getattr(agent, "name", type(agent).__name__)
        first = (str(exc).splitlines() or [""])[0][:200]
        raise AgentCodeError(
            f"agent {name!r} raised {type(exc).__name__}: {first} ({where}); that is the "
            f"agent's code, not agl-bench's: fix it there (agl-bench --debug COMMAND shows its "
            f"traceback)"
        ) from exc


def _run_gym(
    agent: AgentProtocol,
    env: AGLEnv,
    episode: Episode,
    trial: int,
    trial_seed: int,
    salt: str = PUBLIC_SALT,
) -> Record:
    obs, info = env.reset(options={"task": _task_option(episode)})
    agent.reset(obs, info, episode_seed(trial_seed, episode.episode_id, salt))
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
        live = active.copy()
        # In place: the view's arrays are these very arrays.
        step = step_batch(grid, pos, goals, actions, steps, budget, live=live)
        np.copyto(arrays["last_actions"], actions, where=live)
        arrays["actions"][:, t] = np.where(live, actions, -1)
        paths[:, t + 1] = np.where(live, pos[:, 0] * grid.cols + pos[:, 1], -1)
        success |= step.terminated
        active &= ~step.done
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
    vectors: Vectors | None = None,
) -> list[Record]:
    grid = spec.grid
    starts = np.array([e.start for e in episodes], dtype=np.int64)
    goals = np.array([e.goal for e in episodes], dtype=np.int64)
    source = (_BlankWorld if blank else _World)(episodes, store, spec.modality, vectors)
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
    out: list[Record] = []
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
