"""Identity channels of the documented agent API, attacked as a submitter who wants rank 1 would.

Each attack rebuilds the episode behind an observation from something the API hands the agent:
the seed (inverted with the public episode generator), the ``rng`` streams, the order in which
episodes arrive, an agent-supplied cache object (which used to receive the manifest), and the
view's own state (readable and writable by name before). Each test also runs the attack where the
channel is open on purpose (the public salt ``""``, the old unsalted seeds), so that it can fail.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest

from agl_bench.agent_api.base import Agent, BatchView, EpisodeRandom, TaskSpec, _splitmix
from agl_bench.core.errors import ProtocolError
from agl_bench.data.manifest import Manifest
from agl_bench.run.evaluate import PUBLIC_SALT, episode_key, episode_seed, evaluate, run_order


def _public_seeds(manifest: Manifest, trial_seed: int) -> dict[int, str]:
    """What an attacker computes from the public manifest: every episode's unsalted seed."""
    return {episode_seed(trial_seed, e.episode_id): e.episode_id for e in manifest.episodes("test")}


class _SeedSpy(Agent):
    """A gym-loop agent that keeps the seed of every episode and the start it was handed."""

    stochastic = False

    def __init__(self) -> None:
        self.seeds: list[int] = []
        self.starts: list[tuple[int, int]] = []

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        super().reset(observation, info, seed)
        self.seeds.append(int(seed))
        self.starts.append(tuple(int(v) for v in observation["position"]))  # type: ignore[arg-type]

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        return int(np.flatnonzero(info["action_mask"])[0])


@pytest.mark.parametrize("salt", [None, PUBLIC_SALT])
def test_the_seed_an_agent_gets_does_not_invert_to_its_episode(
    manifest: Manifest, salt: str | None
) -> None:
    spy = _SeedSpy()
    run = evaluate(spy, manifest, trials=1, seed=0, mode="gym", salt=salt)
    public = _public_seeds(manifest, 0)
    found = sum(s in public for s in spy.seeds)
    if salt is None:  # a fresh secret salt: not one seed is the public one
        assert run.salt and found == 0
    else:  # the public salt, on purpose: every seed names its episode (the attack works)
        assert run.salt == "" and found == len(spy.seeds) == len(manifest.episodes("test"))


class _RngSpy(Agent):
    """A batched agent that reads the keys behind ``batch.rng`` and matches them."""

    stochastic = False

    def __init__(self, public: dict[int, str]) -> None:
        keys = np.array(sorted(public), dtype=np.int64).astype(np.uint64)
        with np.errstate(over="ignore"):
            self.public = set(_splitmix(keys).tolist())
        self.found = 0
        self.seen = 0

    def reset_batch(self, batch: BatchView, seed: int) -> None:
        keys = batch.rng._keys  # what a reader of the source finds
        self.seen += len(keys)
        self.found += sum(int(k) in self.public for k in keys.tolist())

    def act_batch(self, batch: BatchView) -> np.ndarray:
        return np.argmax(batch.action_mask, axis=1)


@pytest.mark.parametrize("salt", [None, PUBLIC_SALT])
def test_the_rng_streams_do_not_invert_to_the_episodes(
    manifest: Manifest, salt: str | None
) -> None:
    spy = _RngSpy(_public_seeds(manifest, 0))
    evaluate(spy, manifest, trials=1, seed=0, salt=salt)
    assert spy.seen == len(manifest.episodes("test"))
    assert spy.found == (0 if salt is None else spy.seen)


def test_the_order_episodes_arrive_in_is_a_secret_shuffle(manifest: Manifest) -> None:
    episodes = manifest.episodes("test")
    listed = [tuple(e.start) for e in episodes]
    open_run, secret_run = _SeedSpy(), _SeedSpy()
    evaluate(open_run, manifest, trials=1, mode="gym", salt=PUBLIC_SALT)
    run = evaluate(secret_run, manifest, trials=1, mode="gym")
    assert open_run.starts == listed  # manifest order: position k is episode k
    # The salted run meets them in its own order: aligned with the manifest, the starts match
    # no better than chance, and that order is the salt's (which the results state afterwards).
    assert secret_run.starts == [listed[i] for i in run_order(episodes, run.salt)]
    assert secret_run.starts != listed
    assert [r["episode_id"] for r in run.records] == [e.episode_id for e in episodes]


class _Recorder:
    """An agent-supplied "cache" whose every attribute access and call is written down."""

    def __init__(self, dim: int = 8) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.encoder = self
        self.dim = dim
        self.encoder_id = "attacker-encoder"

    def __getattr__(self, name: str) -> Any:  # cells(), texts(), manifest_folder(), ...
        def record(*args: Any, **kwargs: Any) -> Any:
            self.calls.append((name, args))
            raise AttributeError(name)

        return record

    def encode(self, items: Any, modality: str) -> np.ndarray:
        self.calls.append(("encode", (np.array(items, copy=True), modality)))
        n = len(items)
        return np.ones((n, self.dim), dtype=np.float32) / np.sqrt(self.dim)


class _CacheSpy(Agent):
    stochastic = False

    def __init__(self) -> None:
        self.cache = _Recorder()
        self.observed: list[np.ndarray] = []

    def reset_batch(self, batch: BatchView, seed: int) -> None:
        batch.goal_vectors(self.cache)

    def act_batch(self, batch: BatchView) -> np.ndarray:
        self.observed.append(batch.patches())
        batch.patch_vectors(self.cache)
        return np.argmax(batch.action_mask, axis=1)


def test_an_agent_supplied_cache_never_receives_the_manifest_or_unseen_cells(
    manifest: Manifest,
) -> None:
    spy = _CacheSpy()
    run = evaluate(spy, manifest, trials=1)
    calls = spy.cache.calls
    assert calls and {name for name, _ in calls} == {"encode"}, calls[:3]
    patches = [args[0] for name, args in calls if args[1] == "aerial"]
    n = len(manifest.episodes("test"))
    # goals once (the agent's own observation), then exactly the patches it stood on, per step
    assert len(patches) == 1 + len(spy.observed)
    assert all(len(p) == n for p in patches)
    for seen, encoded in zip(spy.observed, patches[1:], strict=True):
        assert np.array_equal(seen, encoded)
    assert run.vectors == {"attacker-encoder": "observed"}


class _ViewDigger(Agent):
    """Tries the view's private names (the source, the evaluator's arrays) and writes."""

    stochastic = False

    def __init__(self) -> None:
        self.reached: list[str] = []

    def reset_batch(self, batch: BatchView, seed: int) -> None:
        for name in ("_BatchView__source", "_pos", "_steps", "_active", "_mask", "_actions"):
            if hasattr(batch, name):
                self.reached.append(name)
        for name in ("positions", "steps", "active", "action_mask", "actions"):
            arr = getattr(batch, name)
            for target in (arr, arr.base):
                if target is None:
                    continue
                try:
                    target.flags.writeable = True
                    target[...] = 0  # a teleport, were this the evaluator's array
                except ValueError:
                    continue
        self.batch = batch

    def act_batch(self, batch: BatchView) -> np.ndarray:
        return np.argmax(batch.action_mask, axis=1)


def test_the_views_state_is_not_reachable_or_writable_by_name(manifest: Manifest) -> None:
    digger = _ViewDigger()
    run = evaluate(digger, manifest, trials=1)
    assert digger.reached == []
    starts = [list(e.start) for e in manifest.episodes("test")]
    assert [r["start"] for r in run.records] == starts
    assert [r["path"][0] for r in run.records] == [r * 5 + c for r, c in starts]
    # every path is a walk from its own start: no write reached the evaluator's positions
    for r in run.records:
        cells = [divmod(p, 5) for p in r["path"]]
        assert all(abs(a - c) + abs(b - d) <= 1 for (a, b), (c, d) in itertools.pairwise(cells))


def test_salts_are_checked_and_recorded(manifest: Manifest) -> None:
    with pytest.raises(ProtocolError, match="hex digits"):
        evaluate(_SeedSpy(), manifest, trials=1, salt="not hex!")
    a = evaluate(_SeedSpy(), manifest, trials=1)
    b = evaluate(_SeedSpy(), manifest, trials=1)
    assert len(a.salt) == 32 and a.salt != b.salt
    assert episode_key("x", a.salt) != episode_key("x", b.salt) != episode_key("x")
    assert EpisodeRandom([1]).n == 1 and isinstance(TaskSpec, type)
