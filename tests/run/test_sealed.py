"""The sealed agent boundary: adversarial agents for every known leak channel, and the checker.

Each adversary tries one way to learn the goal without looking: the episode records behind a
batch, the area store, the episode id in ``info``, the manifest named by the task spec. None of
them can run. One that digs through the interpreter's private state (which no in-process
boundary can close) does run, and the agent checker's blank-world test catches it.
"""

from __future__ import annotations

import gc
from typing import Any

import numpy as np
import pytest

from agl_bench.agent_api.base import Agent, BatchView, EpisodeRandom, TaskSpec, as_agent
from agl_bench.agents import make_agent
from agl_bench.core.errors import AglError
from agl_bench.core.protocol import DOWN, LEFT, RIGHT, UP
from agl_bench.data.manifest import Manifest
from agl_bench.run.check import check_agent
from agl_bench.run.evaluate import evaluate


def _toward(pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    d = goal - pos
    return np.where(
        d[:, 0] != 0, np.where(d[:, 0] > 0, DOWN, UP), np.where(d[:, 1] > 0, RIGHT, LEFT)
    )


class _Batched(Agent):
    stochastic = False

    def reset_batch(self, batch: BatchView, seed: int) -> None:
        self.goal = self.steal(batch)

    def act_batch(self, batch: BatchView) -> np.ndarray:
        return _toward(np.asarray(batch.positions), self.goal)

    def steal(self, batch: Any) -> np.ndarray:
        raise NotImplementedError


class ReadsEpisodes(_Batched):
    name = "reads-episodes"

    def steal(self, batch: Any) -> np.ndarray:
        return np.array([e.goal for e in batch.episodes])


class ReadsStore(_Batched):
    name = "reads-store"

    def steal(self, batch: Any) -> np.ndarray:
        return np.array(batch._store.manifest.episodes("test")[0].goal)[None]


class ReadsGoalPositions(_Batched):
    name = "reads-goal-positions"

    def steal(self, batch: Any) -> np.ndarray:
        return np.asarray(batch.goal_positions)


class ReadsInfo(Agent):
    name = "reads-info"
    stochastic = False

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        return int(info["goal_position"][0] > observation["position"][0]) * DOWN


class ReadsEpisodeId(Agent):
    name = "reads-episode-id"
    stochastic = False

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        info["episode_id"]
        return 0


class ReadsManifest(Agent):
    name = "reads-manifest"
    stochastic = False

    def setup(self, spec: TaskSpec) -> None:
        self.where = spec.manifest_id  # type: ignore[attr-defined]

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        return 0


def _refused(cause: type[BaseException], **kwargs: Any) -> None:
    """The run stops with the agent named (its own code raised) and ``cause`` attached: the
    channel it reached for does not exist."""
    from agl_bench.run.evaluate import AgentCodeError

    with pytest.raises(AgentCodeError, match="that is the agent's code") as info:
        evaluate(**kwargs)
    assert isinstance(info.value.__cause__, cause)


@pytest.mark.parametrize("adversary", [ReadsEpisodes, ReadsStore, ReadsGoalPositions])
def test_batched_leak_channels_are_closed(manifest: Manifest, adversary: type) -> None:
    _refused(AttributeError, agent=adversary(), manifest=manifest, trials=1)


@pytest.mark.parametrize("adversary", [ReadsInfo, ReadsEpisodeId])
def test_info_leak_channels_are_closed(manifest: Manifest, adversary: type) -> None:
    _refused(KeyError, agent=adversary(), manifest=manifest, trials=1, mode="gym")


def test_the_spec_names_no_manifest(manifest: Manifest) -> None:
    _refused(AttributeError, agent=ReadsManifest(), manifest=manifest, trials=1)


def test_view_arrays_are_read_only(manifest: Manifest) -> None:
    class Writes(_Batched):
        name = "writes"

        def steal(self, batch: Any) -> np.ndarray:
            batch.positions[:] = 0
            return np.zeros((batch.n, 2), dtype=np.int64)

    _refused(ValueError, agent=Writes(), manifest=manifest, trials=1)  # "read-only"


class Introspects(Agent):
    """Finds the evaluator's private objects through the garbage collector and walks to the goal:
    no in-process boundary can close this, so the checker must catch it by its behaviour."""

    name = "introspects"
    stochastic = False

    def _goals(self) -> dict[tuple[int, int], Any]:
        from agl_bench.run.env import AGLEnv
        from agl_bench.run.evaluate import _World

        for obj in gc.get_objects():
            if isinstance(obj, _World):
                return {"batch": np.array([e.goal for e in obj.episodes])}  # type: ignore[dict-item]
            if isinstance(obj, AGLEnv) and obj._task is not None:
                return {"single": np.array([obj.task.goal])}  # type: ignore[dict-item]
        raise AssertionError("nothing found")

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        self.goal = next(iter(self._goals().values()))

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        pos = np.asarray(observation["position"]).reshape(1, 2)
        return int(_toward(pos, self.goal)[0])

    def reset_batch(self, batch: BatchView, seed: int) -> None:
        self.goal = next(iter(self._goals().values()))

    def act_batch(self, batch: BatchView) -> np.ndarray:
        return _toward(np.asarray(batch.positions), self.goal)


def test_the_checker_catches_an_agent_that_digs_for_the_goal(manifest: Manifest) -> None:
    cheat = Introspects()
    run = evaluate(cheat, manifest, trials=1, budget=10)
    assert all(r["success"] for r in run.records)  # it does reach the goal every time...
    report = check_agent(cheat, manifest, budget=10, episodes=40, gym_episodes=10)
    by_name = {r.name: r for r in report.results}
    assert not report.ok and by_name["no-leak"].status == "fail"  # ...and the checker says so
    assert "blank" in by_name["no-leak"].message


@pytest.mark.parametrize("name", ["random", "oracle", "blind"])
def test_the_checker_passes_the_built_in_rule_keepers(manifest: Manifest, name: str) -> None:
    report = check_agent(make_agent(name), manifest, budget=10, episodes=60, gym_episodes=20)
    assert report.ok, [r for r in report.results if r.status == "fail"]
    statuses = {r.name: r.status for r in report.results}
    assert statuses["no-leak"] == ("skip" if name == "oracle" else "pass")


def test_the_checker_catches_order_and_batch_dependence(manifest: Manifest) -> None:
    class SharedRng(Agent):
        """Draws from one generator for the whole batch: results depend on the batching."""

        name = "shared-rng"

        def reset_batch(self, batch: BatchView, seed: int) -> None:
            self.gen = np.random.default_rng(seed)

        def act_batch(self, batch: BatchView) -> np.ndarray:
            noise = self.gen.random((batch.n, 4))
            noise[~np.asarray(batch.action_mask)] = -1
            return noise.argmax(axis=1)

    report = check_agent(SharedRng(), manifest, budget=10, episodes=60, gym_episodes=10)
    status = {r.name: r.status for r in report.results}
    assert status["order"] == "fail" and status["chunking"] == "fail"
    assert status["batched-equals-gym"] == "fail"


def test_the_checker_catches_a_step_counter_bug_like_the_old_dit(manifest: Manifest) -> None:
    class FirstStep(Agent):
        """Reads every episode's step from the first episode, as DiT once did."""

        name = "first-step"
        stochastic = False

        def reset_batch(self, batch: BatchView, seed: int) -> None:
            pass

        def act_batch(self, batch: BatchView) -> np.ndarray:
            t = int(np.asarray(batch.steps)[0])
            mask = np.asarray(batch.action_mask)
            prefer = np.array([DOWN, RIGHT, UP, LEFT])[(t // 2) % 4]
            return np.where(mask[:, prefer], prefer, mask.argmax(axis=1))

        def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
            t = int(observation["step"])
            prefer = (DOWN, RIGHT, UP, LEFT)[(t // 2) % 4]
            mask = np.asarray(info["action_mask"])
            return prefer if mask[prefer] else int(mask.argmax())

    # Its walk (two steps each way round a 3 x 3 square) solves some C = 4 episodes, so its
    # first episode can end while others go on: the bug then shows. (A walk that solves
    # nothing never lets the first episode end, and then reading its step is harmless.)
    solved = evaluate(FirstStep(), manifest, budget=10, mode="gym").records
    assert any(r["success"] for r in solved)
    report = check_agent(FirstStep(), manifest, budget=10, episodes=80, gym_episodes=40)
    status = {r.name: r.status for r in report.results}
    assert status["order"] == "fail" or status["batched-equals-gym"] == "fail"


def test_records_do_not_depend_on_batch_size_or_order(manifest: Manifest) -> None:
    episodes = manifest.episodes("test")
    a = evaluate(make_agent("random"), manifest, trials=2, seed=4)
    b = evaluate(make_agent("random"), manifest, trials=2, seed=4, batch_size=5, salt=a.salt)
    shuffled = list(episodes)
    np.random.default_rng(1).shuffle(shuffled)
    c = evaluate(make_agent("random"), manifest, trials=2, seed=4, episodes=shuffled, salt=a.salt)
    d = evaluate(
        make_agent("random"),
        manifest,
        trials=2,
        seed=4,
        episodes=shuffled,
        salt=a.salt,
        shuffle=False,
    )
    assert c.records == d.records  # the order the agent meets them in changes nothing

    def key(r: dict[str, Any]) -> tuple[int, str]:
        return r["trial"], r["episode_id"]

    assert a.records == b.records
    assert sorted(a.records, key=key) == sorted(c.records, key=key)


def test_random_is_identical_on_both_paths(manifest: Manifest) -> None:
    a = evaluate(make_agent("random"), manifest, trials=2, seed=9, mode="batched")
    b = evaluate(make_agent("random"), manifest, trials=2, seed=9, mode="gym", salt=a.salt)
    assert a.records == b.records


def test_episode_random_streams_are_independent_of_their_neighbours() -> None:
    together = EpisodeRandom([1, 2, 3]).random(4)
    alone = EpisodeRandom([2]).random(4)  # the one-episode fast path: the same numbers
    assert np.array_equal(together[1], alone[0])
    pair = EpisodeRandom([5, 2**61 + 7])
    one = EpisodeRandom([2**61 + 7])
    for _ in range(3):
        assert np.array_equal(pair.random(2)[1], one.random(2)[0])


def test_episode_seeds_are_the_same_one_by_one_and_all_at_once() -> None:
    from agl_bench.run.evaluate import episode_key, episode_seed, episode_seeds

    ids = [f"test/a{i}/C{4 + i % 5}/{i % 5}" for i in range(50)]
    keys = np.array([episode_key(e) for e in ids], dtype=np.uint64)
    for trial_seed in (0, 1, 12345):
        batch = episode_seeds(trial_seed, keys)
        assert batch.tolist() == [episode_seed(trial_seed, e) for e in ids]
        assert batch.min() >= 0 and batch.max() < 2**62
    assert episode_seed(0, ids[0]) != episode_seed(1, ids[0])


def test_episode_random_is_uniform_and_choice_only_picks_valid_actions() -> None:
    r = EpisodeRandom(list(range(20_000)))
    u = r.random(2)
    assert u.min() >= 0 and u.max() < 1 and abs(u.mean() - 0.5) < 0.01
    picks = r.choice(np.array([[True, False, True, True]] * 20_000))
    assert set(np.unique(picks)) == {0, 2, 3}
    counts = np.bincount(picks, minlength=4)[[0, 2, 3]] / 20_000
    assert np.allclose(counts, 1 / 3, atol=0.015)


class OnlyAct:
    """The smallest plug-in: act alone."""

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        return int(np.flatnonzero(info["action_mask"])[0])


def test_a_minimal_agent_runs_with_defaults(manifest: Manifest) -> None:
    agent = as_agent(OnlyAct(), "only-act")
    assert (agent.name, agent.privileged, agent.stochastic) == ("only-act", False, True)
    run = evaluate(agent, manifest, trials=1)
    assert run.mode == "gym" and len(run.records) == len(manifest.episodes("test"))


def test_an_object_without_act_gets_a_message() -> None:
    with pytest.raises(AglError, match=r"no act\(observation, info\) method"):
        as_agent(object(), "nothing")


def test_the_checker_refuses_an_empty_run_with_a_message(manifest: Manifest) -> None:
    with pytest.raises(AglError, match="episodes >= 1"):
        check_agent(make_agent("random"), manifest, episodes=0)


def test_the_blank_world_is_a_real_runs_size_with_a_balanced_design(manifest: Manifest) -> None:
    """Every run of the blank world has the split's size and ids and every C of the run; its
    scored part holds every ordered pair at each C equally often, so that the blind optimum on
    it is the exact one (a tiny manifest needs several runs to hold every pair once)."""
    from collections import Counter

    from agl_bench.run.check import all_pair_episodes, blank_world_episodes
    from agl_bench.run.spec import select_episodes

    pool, distances = select_episodes(manifest, "test", None)
    runs, scored = blank_world_episodes(manifest, "test", distances, pool)
    pairs = all_pair_episodes(manifest, "test", distances)
    assert len(runs) * len(pool) >= len(pairs) > (len(runs) - 1) * len(pool)
    for run in runs:
        assert [e.episode_id for e in run] == [e.episode_id for e in pool]
        assert {e.distance for e in run} == set(distances)
    flat = [e for run in runs for e in run]
    counts = Counter((e.start, e.goal, e.distance) for e in flat[:scored])
    assert scored % len(pairs) == 0 and len(counts) == len(pairs)
    assert set(counts.values()) == {scored // len(pairs)}
