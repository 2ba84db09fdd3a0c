"""The agent plug-in API: what an agent is, and exactly what it may see.

An agent is any object with an ``act`` method. The full shape (structural typing: subclassing
:class:`Agent` is optional but gives sensible defaults)::

    class MyAgent:
        name = "my-agent"          # registry name
        privileged = False         # True only for upper bounds that read the goal (the oracle)
        stochastic = True          # True: run T trials with seeds 0..T-1

        def setup(self, spec: TaskSpec) -> None: ...                 # once per run
        def reset(self, observation, info, seed: int) -> None: ...   # once per episode
        def act(self, observation, info) -> int: ...                 # one action in 0..3

and optionally, to run many episodes at once in the batched evaluator::

        def reset_batch(self, batch: BatchView, seed: int) -> None: ...
        def act_batch(self, batch: BatchView) -> np.ndarray: ...  # (n,) actions

A minimal plug-in may define ``act`` alone (and optionally ``reset``): :func:`as_agent` fills in
the rest (its registry name, not privileged, stochastic).

**What an agent observes** (the protocol's sealed boundary): the current cell's patch, the goal
description, its own position and step, the action mask and its own past actions. ``observation``
holds ``patch``, ``goal``, ``position`` and ``step``; ``info`` holds ``action_mask``, ``step``,
``position`` and an opaque ``episode_token`` (a salted hash: equal within an episode, meaningless
across runs). The batched :class:`BatchView` holds the same per episode and nothing else: no
episode id, no distance, no goal position, no manifest, no unvisited cell. Privileged agents get a
:class:`PrivilegedBatchView` (and ``info["goal_position"]``), and results mark them.

Randomness: every episode has its own stream, derived from ``(run salt, seed + trial, episode
id)`` alone, so a result never depends on batch size, episode order or sharding; the salt is a
per-run secret (recorded in the results after the run), so no seed names its episode, and the
run meets its episodes in a secret shuffled order. In the batched evaluator it
is ``batch.rng``; in the gym loop :meth:`Agent.reset` builds the same stream from ``seed`` as
``self.rng``. Both are :class:`EpisodeRandom`: ``rng.random(k)`` gives ``(n, k)`` uniforms.

Agents must act among the action mask; an invalid action is counted (the agent stays), not
refused. :func:`agl_bench.run.check.check_agent` tests an agent against all of this.

The Python process is shared with the agent, so the boundary keeps every documented and named
channel closed (the view's state lives in a closure, its arrays are read-only copies, vectors
are looked up evaluator-side); it cannot stop deliberate introspection of private interpreter
state or reading files from disk. See ``docs/leaderboard.md`` for what a self-reported and a
reproduced entry prove.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid

_MASK64 = (1 << 64) - 1


@dataclass(frozen=True)
class TaskSpec:
    """What an agent may know about a run before it starts: the protocol, not the data.

    Attributes:
        grid: The agent's grid.
        budget: Step budget B.
        modality: Goal modality (``aerial``, ``ground``, ``text``).
        patch_shape: ``(h, w, 3)`` of an observed patch.
        distances: The run's distance set (episodes are drawn over it: on the paper track each C
            equally weighted, on the search track ordered pairs uniform).
        privileged: The run is a privileged one (only for agents that declare ``privileged``).
        track: The protocol track (``paper`` or ``search``): the episode distribution, a rule
            of the run like the distance set (:mod:`agl_bench.core.tracks`).
    """

    grid: Grid
    budget: int
    modality: str
    patch_shape: tuple[int, int, int]
    distances: tuple[int, ...] = ()
    privileged: bool = False
    track: str = "paper"


# -- per-episode random streams ------------------------------------------------------------------
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _splitmix(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser on a uint64 array (wrapping arithmetic)."""
    z = x + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def splitmix_int(x: int) -> int:
    """:func:`_splitmix` on one Python int (the same numbers, for the one-episode fast path)."""
    z = (x + 0x9E3779B97F4A7C15) & _MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


_BITS = np.array([1, 2, 4, 8], dtype=np.int64)
#: For each of the 16 masks (bit a = action a valid): how many actions are valid, and the k-th one.
_COUNTS = np.array([bin(m).count("1") for m in range(16)], dtype=np.int64)
_NTH_VALID = np.array(
    [([a for a in range(4) if m >> a & 1] + [0] * 4)[:4] for m in range(16)], dtype=np.int64
)


class EpisodeRandom:
    """Counter-based uniform numbers, one independent stream per episode.

    Draw ``j`` of the episode with seed ``s`` is ``splitmix64(splitmix64(s) + j * golden)``,
    mapped to ``[0, 1)`` with 53 bits: a pure function of the seed and the draw count, so the
    numbers an episode gets do not depend on which other episodes share its batch.

    Args:
        seeds: ``(n,)`` episode seeds (what :meth:`Agent.reset` receives, one per episode).
    """

    __slots__ = ("_count", "_keys", "_seeds")

    def __init__(self, seeds: Sequence[int] | np.ndarray | int) -> None:
        try:  # the common case: seeds in 0 .. 2**63 - 1 (what the evaluator draws)
            keys = np.atleast_1d(np.asarray(seeds, dtype=np.int64)).astype(np.uint64)
        except (OverflowError, TypeError, ValueError):
            raw = np.atleast_1d(np.asarray(seeds, dtype=object))
            keys = np.array([int(s) & _MASK64 for s in raw], dtype=np.uint64)
        self._seeds = keys
        with np.errstate(over="ignore"):
            self._keys = _splitmix(keys)
        self._count = 0

    def state(self) -> tuple[np.ndarray, int]:
        """``(seeds as uint64, draws taken)``: what :meth:`from_state` rebuilds the streams from
        (an isolated agent's process gets its streams this way)."""
        return self._seeds.copy(), self._count

    @classmethod
    def from_state(cls, seeds: np.ndarray, count: int) -> EpisodeRandom:
        """The streams of :meth:`state`: the same numbers from the same draw on."""
        out = cls.__new__(cls)
        out._seeds = np.array(seeds, dtype=np.uint64).reshape(-1)
        with np.errstate(over="ignore"):
            out._keys = _splitmix(out._seeds)
        out._count = int(count)
        return out

    @property
    def n(self) -> int:
        return len(self._keys)

    def random(self, k: int = 1) -> np.ndarray:
        """``(n, k)`` float64 uniforms in ``[0, 1)``; each call advances every stream by ``k``."""
        if len(self._keys) == 1:  # one episode (the gym loop): plain ints, same numbers
            key = int(self._keys[0])
            out = [
                (splitmix_int((key + j * 0x9E3779B97F4A7C15) & _MASK64) >> 11) * (1.0 / (1 << 53))
                for j in range(self._count, self._count + k)
            ]
            self._count += k
            return np.array([out])
        j = np.arange(self._count, self._count + k, dtype=np.uint64)
        self._count += k
        with np.errstate(over="ignore"):
            z = _splitmix(self._keys[:, None] + j[None, :] * _GOLDEN)
        return (z >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))

    def choice(self, mask: np.ndarray) -> np.ndarray:
        """``(n,)`` actions uniform among the valid ones of each ``(n, 4)`` mask row: the
        ``floor(u * count)``-th valid action, in action order, for one uniform ``u`` per episode
        (action 0 where no action is valid)."""
        mask = np.asarray(mask, dtype=bool).reshape(self.n, 4)
        u = self.random(1)[:, 0]
        code = mask @ _BITS
        counts = _COUNTS[code]
        pick = np.minimum((u * counts).astype(np.int64), np.maximum(counts - 1, 0))
        return _NTH_VALID[code, pick]


# -- the batched view ------------------------------------------------------------------------------
class _Source(Protocol):
    """What the evaluator supplies behind a view (never handed to agents)."""

    def patches(self, positions: np.ndarray) -> np.ndarray: ...

    def goals(self) -> np.ndarray | list[str]: ...

    def patch_vectors(self, cache: Any, positions: np.ndarray) -> np.ndarray: ...

    def goal_vectors(self, cache: Any) -> np.ndarray: ...


def _frozen(array: np.ndarray) -> np.ndarray:
    """A read-only copy: it shares no memory with the evaluator's array, so neither it nor its
    ``base`` can be written back into the run."""
    out = np.array(array, copy=True)
    out.flags.writeable = False
    return out


class BatchView:
    """What ``act_batch`` sees of ``n`` episodes that advance together: their observations only.

    Arrays are read-only copies taken when read; the evaluator updates its own after every step.
    Episodes that have ended stay in the batch (``active`` is False); their actions are ignored.
    The evaluator's state lives in a closure, not in an attribute: nothing of it can be read or
    written by name (only the methods below reach it).

    Attributes:
        n: Number of episodes.
        grid, budget, modality: The run's protocol (as in :class:`TaskSpec`).
        positions: ``(n, 2)`` current ``(row, col)`` (at ``reset_batch``: the starts).
        steps: ``(n,)`` steps taken so far.
        active: ``(n,)`` episodes still running.
        action_mask: ``(n, 4)`` valid actions at the current positions.
        last_actions: ``(n,)`` previous action (-1 before the first step).
        actions: ``(n, budget)`` the agent's own past actions, -1 where no step was taken yet.
        rng: The per-episode random streams (:class:`EpisodeRandom`).
    """

    __slots__ = ("_read", "budget", "grid", "modality", "n", "rng")

    _ARRAYS: ClassVar[tuple[str, ...]] = (
        "positions",
        "steps",
        "active",
        "action_mask",
        "last_actions",
        "actions",
    )

    def __init__(
        self,
        source: _Source,
        grid: Grid,
        budget: int,
        modality: str,
        arrays: dict[str, np.ndarray],
        rng: EpisodeRandom,
    ) -> None:
        held = {key: arrays[key] for key in self._ARRAYS}

        def read(what: str, cache: Any = None) -> Any:
            if what == "patches":
                return source.patches(held["positions"].copy())
            if what == "goals":
                return source.goals()
            if what == "patch_vectors":
                return source.patch_vectors(cache, held["positions"].copy())
            if what == "goal_vectors":
                return source.goal_vectors(cache)
            return _frozen(held[what])

        self._read = read
        self.grid, self.budget, self.modality = grid, budget, modality
        self.n = len(arrays["positions"])
        self.rng = rng

    @property
    def positions(self) -> np.ndarray:
        return self._read("positions")

    @property
    def steps(self) -> np.ndarray:
        return self._read("steps")

    @property
    def active(self) -> np.ndarray:
        return self._read("active")

    @property
    def action_mask(self) -> np.ndarray:
        return self._read("action_mask")

    @property
    def last_actions(self) -> np.ndarray:
        return self._read("last_actions")

    @property
    def actions(self) -> np.ndarray:
        return self._read("actions")

    def patches(self) -> np.ndarray:
        """``(n, h, w, 3)`` uint8 patches of the cells the agents stand on now."""
        return self._read("patches")

    def goals(self) -> np.ndarray | list[str]:
        """Goal descriptions: ``(n, h, w, 3)`` patches or photos, or a list of texts."""
        return self._read("goals")

    def patch_vectors(self, cache: Any) -> np.ndarray:
        """``(n, dim)`` float32 vectors of the current cells for the encoder of ``cache`` (an
        :class:`~agl_bench.data.cache.EmbeddingCache`, or an encoder): the same values encoding
        :meth:`patches` would give, rounded to float16 as the cache stores them.

        The evaluator computes them, never the agent's object: for a built-in encoder it builds
        its own from the encoder's spec (or uses one the caller trusted) and reads its embedding
        cache; for any other encoder it encodes only what the agent observes (the current
        patches and the goals) with the agent's encoder. Nothing of the episode, the manifest or
        an unvisited cell reaches agent code either way."""
        return self._read("patch_vectors", cache)

    def goal_vectors(self, cache: Any) -> np.ndarray:
        """``(n, dim)`` float32 vectors of the goal descriptions (as :meth:`patch_vectors`)."""
        return self._read("goal_vectors", cache)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={self.n}, grid={self.grid.label()}, budget={self.budget})"


class PrivilegedBatchView(BatchView):
    """The view of a privileged run: a :class:`BatchView` plus the goals' positions and
    distances. Only agents that declare ``privileged = True`` get it, and results mark them."""

    __slots__ = ("distances", "goal_positions")

    def __init__(self, *args: Any, goal_positions: np.ndarray, distances: np.ndarray) -> None:
        super().__init__(*args)
        self.goal_positions = _frozen(goal_positions)
        self.distances = _frozen(distances)


# -- the agent protocol ----------------------------------------------------------------------------
@runtime_checkable
class AgentProtocol(Protocol):
    """The shape every agent has once :func:`as_agent` has filled in the defaults."""

    name: str
    privileged: bool
    stochastic: bool

    def setup(self, spec: TaskSpec) -> None: ...

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None: ...

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int: ...


class Agent:
    """Convenience base class with default ``setup``, ``reset`` and ``config``."""

    name: ClassVar[str] = "agent"
    summary: ClassVar[str] = ""
    privileged: ClassVar[bool] = False
    stochastic: ClassVar[bool] = True
    #: Goal modalities the agent can use; others are reported as not applicable.
    modalities: ClassVar[tuple[str, ...]] = ("aerial", "ground", "text")

    def setup(self, spec: TaskSpec) -> None:
        self.spec = spec

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        self.rng = EpisodeRandom([seed])

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        raise NotImplementedError

    def config(self) -> dict[str, Any]:
        """Settings recorded in results (JSON only)."""
        return {}


def is_factory(obj: object) -> bool:
    """True for something that builds an agent when called (a class, or a callable without
    ``act``), False for an agent object itself (even one that defines ``__call__``)."""
    return isinstance(obj, type) or (callable(obj) and not hasattr(obj, "act"))


def supports_batch(agent: object) -> bool:
    """True when the agent implements both batched methods."""
    return callable(getattr(agent, "act_batch", None)) and callable(
        getattr(agent, "reset_batch", None)
    )


class PluginAgent:
    """A minimal plug-in (an object with ``act``, maybe ``reset``) with the protocol's defaults.

    Args:
        inner: The plug-in object.
        name: Its registry name (the entry-point name).
    """

    def __init__(self, inner: Any, name: str) -> None:
        self.inner = inner
        self.name = str(getattr(inner, "name", None) or name)
        self.privileged = bool(getattr(inner, "privileged", False))
        self.stochastic = bool(getattr(inner, "stochastic", True))
        self.modalities = tuple(getattr(inner, "modalities", ("aerial", "ground", "text")))
        self._reset = _adapt_reset(getattr(inner, "reset", None))

    def setup(self, spec: TaskSpec) -> None:
        setup = getattr(self.inner, "setup", None)
        if callable(setup):
            setup(spec)

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        if self._reset is not None:
            self._reset(observation, info, seed)

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        action = self.inner.act(observation, info)
        # The actions gymnasium's Discrete(4) holds: whole numbers, never a float cast down.
        whole = isinstance(action, int | np.integer) or (
            isinstance(action, np.ndarray)
            and action.shape == ()
            and np.issubdtype(action.dtype, np.integer)
        )
        if not whole:
            raise AglError(
                f"agent {self.name!r}: act must return an int action in 0..3, got {action!r:.40} "
                f"({type(action).__name__}); a float is not cast down (gymnasium's Discrete "
                f"space refuses it too)"
            )
        return int(action)

    def config(self) -> dict[str, Any]:
        config = getattr(self.inner, "config", None)
        return dict(config()) if callable(config) else {}


def _adapt_reset(reset: Any) -> Callable[[dict[str, Any], dict[str, Any], int], None] | None:
    """Call a plug-in's ``reset`` with as many of ``(observation, info, seed)`` as it takes."""
    if not callable(reset):
        return None
    try:
        params = [
            p
            for p in inspect.signature(reset).parameters.values()
            if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]
        varargs = any(
            p.kind == p.VAR_POSITIONAL for p in inspect.signature(reset).parameters.values()
        )
    except (TypeError, ValueError):
        params, varargs = [], True
    n = 3 if varargs else min(len(params), 3)

    def call(observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        reset(*(observation, info, seed)[:n])

    return call


REQUIRED_ATTRIBUTES = ("name", "privileged", "stochastic", "setup", "reset", "act")


def as_agent(obj: Any, name: str) -> Any:
    """``obj`` as a full agent: itself when it has the whole shape, a :class:`PluginAgent` when
    it has ``act`` only; an :class:`~agl_bench.core.errors.AglError` naming what is missing
    otherwise."""
    if not callable(getattr(obj, "act", None)):
        kind = type(obj).__name__
        raise AglError(
            f"agent {name!r} ({kind}) has no act(observation, info) method; an agent needs at "
            f"least `def act(self, observation, info) -> int` returning an action in 0..3 "
            f"(see the agent API in agl_bench.agent_api.base)"
        )
    if all(hasattr(obj, a) for a in REQUIRED_ATTRIBUTES):
        return obj
    return PluginAgent(obj, name)
