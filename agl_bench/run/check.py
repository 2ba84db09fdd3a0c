"""The agent checker: small named checks that an agent keeps the benchmark's rules.

Built like gymnasium's ``check_env``: each check runs the agent through the real evaluator on a
few episodes and either passes or says what went wrong and how to fix it.

* ``interface``: the object is an agent (at least ``act``); defaults filled in are reported;
* ``valid-actions``: every action is in 0..3 and among the action mask;
* ``same-seed``: the same seed gives the same records;
* ``batched-equals-gym``: the batched path gives the same records as the gym loop;
* ``order``: records do not depend on episode order (the episodes are shuffled);
* ``chunking``: records do not depend on how episodes are split into batches;
* ``no-leak``: a non-privileged agent's inputs name nothing of the episode (no episode id,
  area, distance or goal position in ``info``, the view or the spec), and on a world whose every
  patch and goal is blank it scores no better than the blind optimum (the larger of the exact
  one and the one on the evaluated episodes; a stochastic agent: the low end of the 95%
  interval of its own randomness on these episodes): an agent that reaches the goal through
  anything but its observations fails here. The blank world has the split's size, ids and
  salted seeds (a real run's), with the pairs of a balanced design
  (:func:`blank_world_episodes`).

``agl-bench check-agent NAME`` runs it for a registered or plug-in agent, isolated by default:
the agent is built and run in a sandboxed child (:mod:`agl_bench.run.isolation`), so it cannot read
the evaluator's frames to learn that it is being checked, nor the data home to cheat.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agl_bench.agent_api.base import BatchView, PrivilegedBatchView, as_agent, supports_batch
from agl_bench.core.errors import AglError
from agl_bench.core.specs import Episode
from agl_bench.data.manifest import Manifest
from agl_bench.score.results import EpisodeRecord

#: Keys of ``info`` that only a privileged agent may see.
PRIVILEGED_INFO = ("episode_id", "area_id", "goal_position", "distance", "goal", "window")
#: Attributes of a view or spec that would identify the episode or the manifest.
FORBIDDEN_ATTRIBUTES = (
    "episodes",
    "_store",
    "store",
    "goal_positions",
    "distances_to_goal",
    "manifest",
    "manifest_id",
    "manifest_sha256",
    "episode_ids",
    "area_ids",
)


@dataclass(frozen=True)
class CheckResult:
    """One check's outcome: ``status`` is ``pass``, ``fail`` or ``skip``."""

    name: str
    status: str
    message: str


@dataclass
class CheckReport:
    """All checks of one agent."""

    agent: str
    results: list[CheckResult] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(r.status != "fail" for r in self.results)

    def failures(self) -> list[CheckResult]:
        return [r for r in self.results if r.status == "fail"]


def _canonical(records: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return sorted(records, key=lambda r: (r["trial"], r["episode_id"]))


def _first_difference(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> str:
    if len(a) != len(b):
        return f"{len(a)} records vs {len(b)}"
    for x, y in zip(_canonical(a), _canonical(b), strict=True):
        if x != y:
            keys = [k for k in x if x.get(k) != y.get(k)]
            k = keys[0] if keys else "?"
            return f"episode {x['episode_id']} trial {x['trial']}: {k} {x.get(k)!r} vs {y.get(k)!r}"
    return "identical"


def _own_noise(
    records: Sequence[Mapping[str, Any]], distances: Sequence[int], pooled: bool
) -> float:
    """The standard error of a stochastic agent's SR from its own randomness alone, on fixed
    episodes (each record a Bernoulli draw of variance at most 1/4): the SR pooled over the
    records, or the mean over C of SR(C). Not the area bootstrap of results, which measures
    how the episodes were sampled; the blank-world bound is on these very episodes."""
    if pooled:
        return math.sqrt(0.25 / max(len(records), 1))
    counts = [sum(1 for r in records if r["distance"] == c) for c in distances]
    return math.sqrt(sum(0.25 / max(n, 1) for n in counts)) / max(len(counts), 1)


def _subset(episodes: Sequence[Episode], n: int) -> list[Episode]:
    """A spread-out, deterministic subset of at most ``n`` episodes (every k-th)."""
    if len(episodes) <= n:
        return list(episodes)
    if n <= 0:  # e.g. a run whose size divides the pairs exactly: nothing left to fill
        return []
    step = len(episodes) / n
    return [episodes[int(i * step)] for i in range(n)]


def all_pair_episodes(manifest: Manifest, split: str, distances: Sequence[int]) -> list[Episode]:
    """Every ordered pair at each distance, once, spread over the split's areas: the protocol's
    episode distribution itself (each C then weighs the same in the mean SR)."""
    areas = list(manifest.areas(split))
    out = []
    for c in distances:
        for i, (sr, sc, gr, gc) in enumerate(manifest.grid.pairs_at(c).tolist()):
            area = areas[(i * 7 + c) % len(areas)]
            out.append(Episode(f"check/C{c}/{i}", area, (sr, sc), (gr, gc), c))
    return out


def blank_world_episodes(
    manifest: Manifest, split: str, distances: Sequence[int], pool: Sequence[Episode]
) -> tuple[list[list[Episode]], int]:
    """The blank world's runs, and how many of their episodes are scored.

    Each run has as many episodes as ``pool`` (a real run of the split), under its ids, areas
    and windows, with starts and goals from a balanced design: every ordered pair at each
    distance (:func:`all_pair_episodes`) repeated whole as often as fits in as few runs as hold
    every pair at least once, in a fixed shuffled order (so that every run holds every C); those
    are the first ``scored`` episodes (run after run). The rest
    fill the last run to a real run's size and are run but not scored. A blind agent's best on
    the scored episodes is then exactly the blind optimum of the protocol's distribution, and
    each run's size, ids and salted seeds are a real run's."""
    pairs = all_pair_episodes(manifest, split, distances)
    n = len(pool)
    runs = max(1, -(-len(pairs) // n))
    whole, rest = divmod(n * runs, len(pairs))
    mix = np.random.default_rng(0).permutation(len(pairs) * whole)  # every run holds every C
    design = [pairs[i % len(pairs)] for i in mix.tolist()] + _subset(pairs, rest)
    return [
        [
            Episode(
                e.episode_id, e.area_id, d.start, d.goal, d.distance, e.window, e.ground, e.text
            )
            for e, d in zip(pool, design[r * n : (r + 1) * n], strict=True)
        ]
        for r in range(runs)
    ], whole * len(pairs)


class _Spy:
    """Wraps an agent and records every input it receives, to look for leaks."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self.name, self.privileged = agent.name, agent.privileged
        self.stochastic = agent.stochastic
        self.modalities = getattr(agent, "modalities", None)
        self.problems: list[str] = []
        if supports_batch(agent):
            self.reset_batch = self._reset_batch
            self.act_batch = self._act_batch

    def _look(self, obj: Any, what: str) -> None:
        for name in FORBIDDEN_ATTRIBUTES:
            if hasattr(obj, name):
                self.problems.append(f"{what} has the attribute {name!r}")
        if isinstance(obj, PrivilegedBatchView):
            self.problems.append(f"{what} is a privileged view")

    def _info(self, info: dict[str, Any], observation: dict[str, Any]) -> None:
        leaked = [k for k in PRIVILEGED_INFO if k in info]
        if leaked:
            self.problems.append(f"info holds {leaked}")
        extra = set(observation) - {"patch", "goal", "position", "step"}
        if extra:
            self.problems.append(f"the observation holds {sorted(extra)}")

    def setup(self, spec: Any) -> None:
        self._look(spec, "the task spec")
        self.agent.setup(spec)

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        self._info(info, observation)
        self.agent.reset(observation, info, seed)

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        self._info(info, observation)
        return int(self.agent.act(observation, info))

    def _reset_batch(self, batch: BatchView, seed: int) -> None:
        self._look(batch, "the batch view")
        self.agent.reset_batch(batch, seed)

    def _act_batch(self, batch: BatchView) -> np.ndarray:
        return np.asarray(self.agent.act_batch(batch))


def check_agent(
    agent: Any,
    manifest: Manifest,
    split: str = "test",
    budget: int | None = None,
    modality: str = "aerial",
    trials: int = 2,
    episodes: int = 120,
    gym_episodes: int = 40,
    leak_trials: int = 3,
    name: str | None = None,
) -> CheckReport:
    """Run every check on ``agent`` over a few of ``manifest``'s episodes.

    Args:
        agent: An agent object (built, e.g. by :func:`~agl_bench.agents.make_agent`).
        manifest: A manifest to run on (the tiny ones the tests build are enough).
        split: Split whose episodes (and areas) are used.
        budget: Step budget (default: the manifest's track's for its grid).
        modality: Goal modality.
        trials: Trials of the record checks (stochastic agents).
        episodes: Episodes of the record checks.
        gym_episodes: Episodes of the (slower) batched-equals-gym check.
        leak_trials: Trials of a stochastic agent on the blank world (the split's episodes).
        name: The agent's name for messages (default: its ``name``).
    """
    from agl_bench.run.evaluate import evaluate
    from agl_bench.run.spec import RunSpec, select_episodes

    label = name or str(getattr(agent, "name", type(agent).__name__))
    for what, value in (("episodes", episodes), ("gym_episodes", gym_episodes)):
        if value < 1:
            raise AglError(f"check_agent needs {what} >= 1, got {what}={value} (try --episodes 60)")
    if trials < 1 or leak_trials < 1:
        raise AglError(f"check_agent needs trials >= 1, got trials={trials}, leak={leak_trials}")
    report = CheckReport(label)
    add = report.results.append
    try:
        full = as_agent(agent, label)
    except AglError as exc:
        add(CheckResult("interface", "fail", str(exc)))
        return report
    filled = getattr(agent, "defaults", None)  # an isolated agent: what its child filled in
    if not isinstance(filled, list):
        inner = getattr(agent, "inner", agent)  # make_agent wraps a minimal plug-in
        protocol = ("name", "privileged", "stochastic", "setup", "reset")
        filled = [a for a in protocol if not hasattr(inner, a)]
    add(
        CheckResult(
            "interface",
            "pass",
            "full agent API"
            if not filled
            else f"minimal plug-in; defaults used for {', '.join(filled)} (not privileged, "
            f"stochastic)",
        )
    )
    # The run's settings with their defaults (the budget: the track's for the grid), resolved
    # where every run resolves them; one secret salt for every run of the check, since records
    # are compared across runs.
    settings = RunSpec.resolve(manifest, split=split, budget=budget, modality=modality)
    budget = settings.budget
    pool, distances = select_episodes(manifest, split, None)
    chosen = _subset(pool, episodes)
    kw: dict[str, Any] = {
        "budget": budget,
        "modality": modality,
        "split": split,
        "salt": settings.salt,
    }
    n_trials = trials if full.stochastic else 1

    def attempt(check: str, body: Callable[[], tuple[str, str]]) -> None:
        try:
            status, message = body()
        except Exception as exc:  # a check reports what the agent raised, never crashes
            status, message = "fail", f"the agent raised {type(exc).__name__}: {exc}"
        add(CheckResult(check, status, message))

    base: dict[str, Any] = {}

    def run(**extra: Any) -> list[EpisodeRecord]:
        args = {**kw, "episodes": chosen, "trials": n_trials, "seed": 3, **extra}
        return evaluate(full, manifest, **args).records

    def valid_actions() -> tuple[str, str]:
        base["records"] = run()
        grid = manifest.grid
        for r in base["records"]:
            path = r["path"]
            for i in range(1, len(path)):
                if path[i] == path[i - 1]:
                    return (
                        "fail",
                        f"episode {r['episode_id']} trial {r['trial']}: step {i} is an invalid "
                        f"action at cell {grid.coords(path[i])} (act only among "
                        f"info['action_mask'] / batch.action_mask)",
                    )
        return "pass", f"{len(base['records'])} episodes, every action valid"

    attempt("valid-actions", valid_actions)
    if "records" not in base:
        return report

    def same_seed() -> tuple[str, str]:
        again = run()
        diff = _first_difference(base["records"], again)
        return ("pass", "identical records") if diff == "identical" else ("fail", diff)

    attempt("same-seed", same_seed)

    isolated = hasattr(full, "gym_path")  # an IsolatedAgent: the agent runs in its child
    batched = bool(getattr(full, "batched", True)) if isolated else supports_batch(full)

    def gym_equal() -> tuple[str, str]:
        if not batched:
            return "skip", "no batched path (the gym loop is the only one)"
        few = _subset(chosen, gym_episodes)
        a = evaluate(full, manifest, **kw, episodes=few, trials=n_trials, seed=3, mode="batched")
        if isolated:  # the child drives the agent's reset/act, one episode per batch
            full.gym_path = True
            try:
                b = evaluate(
                    full, manifest, **kw, episodes=few, trials=n_trials, seed=3, batch_size=1
                )
            finally:
                full.gym_path = False
        else:
            b = evaluate(full, manifest, **kw, episodes=few, trials=n_trials, seed=3, mode="gym")
        diff = _first_difference(a.records, b.records)
        if diff == "identical":
            return "pass", f"{len(a.records)} records identical"
        return "fail", f"batched and gym loop differ: {diff}"

    attempt("batched-equals-gym", gym_equal)

    def order() -> tuple[str, str]:
        shuffled = list(chosen)
        np.random.default_rng(0).shuffle(shuffled)
        # Put first an episode that ends at another step than the first one did, the fastest
        # solved if it can, as a reviewer would: agents that read one episode's state for the
        # whole batch go wrong as soon as that episode ends, so a first episode that ends when
        # the old first one did (a tie in steps) would hide it.
        first_steps = {
            r["steps"] for r in base["records"] if r["episode_id"] == chosen[0].episode_id
        }
        other = [r for r in base["records"] if r["steps"] not in first_steps]
        solved = [r for r in other if r["success"]] or other
        if solved:
            fastest = min(solved, key=lambda r: (r["steps"], r["episode_id"]))["episode_id"]
            shuffled.sort(key=lambda e: e.episode_id != fastest)
        again = run(episodes=shuffled, shuffle=False)
        diff = _first_difference(base["records"], again)
        if diff == "identical":
            return "pass", "shuffled episodes give identical records"
        return "fail", f"records depend on episode order: {diff} (use batch.rng / self.rng, and "
        "per-episode state only)"

    attempt("order", order)

    def chunking() -> tuple[str, str]:
        if not batched:
            return "skip", "no batched path"
        again = run(batch_size=7)
        diff = _first_difference(base["records"], again)
        if diff == "identical":
            return "pass", "batches of 7 give identical records"
        return "fail", f"records depend on the batch size: {diff} (draw randomness from batch.rng)"

    attempt("chunking", chunking)

    def no_leak() -> tuple[str, str]:
        if full.privileged:
            return "skip", "privileged agent (an upper bound, marked so in results)"
        spy = _Spy(full)
        if not isolated:  # an isolated agent's gym path is its child's (batched on the pipe)
            evaluate(spy, manifest, **kw, episodes=_subset(chosen, 20), trials=1, mode="gym")
        if batched:
            evaluate(spy, manifest, **kw, episodes=_subset(chosen, 20), trials=1)
        if spy.problems:
            return "fail", "; ".join(sorted(set(spy.problems)))
        from agl_bench.score.reference import blind_reference, evaluated_blind
        from agl_bench.score.scoring import Z95

        # The blank world has a real run's size, ids and salted seeds (the agent cannot tell it
        # from a run by them), every patch and goal blank, and a balanced design of pairs.
        t = leak_trials if full.stochastic else 1
        runs, scored = blank_world_episodes(manifest, split, distances, pool)
        n = len(pool)
        world = [e for run in runs for e in run][:scored]
        records = []
        for r, run in enumerate(runs):
            got = evaluate(  # the run's distance set, as a real run's spec states it
                full,
                manifest,
                **kw,
                episodes=run,
                distances=distances,
                trials=t,
                blank_observations=True,
            )
            records += [x for j, x in enumerate(got.records) if r * n + j % n < scored]
        track = manifest.track
        pooled = track.pooled
        wins = [bool(r["success"]) for r in records]
        mean = track.aggregate_sr(wins, [int(r["distance"]) for r in records], distances)
        ref = blind_reference(manifest.grid, budget, tuple(distances), track=track)
        exact = ref.upper_mean if not ref.exact and ref.upper_mean is not None else ref.mean
        grid = manifest.grid
        here = evaluated_blind(
            grid,
            budget,
            np.array([grid.index(*e.start) for e in world], dtype=np.int64),
            np.array([grid.index(*e.goal) for e in world], dtype=np.int64),
            np.array([e.distance for e in world], dtype=np.int64),
            pooled,
        )
        on_these = here.upper if here.upper is not None else here.overall
        bound = max(float(exact), float(on_these))
        what = (
            f"the blind optimum {bound:.4f} (exact {exact:.4f}, on these episodes {on_these:.4f})"
        )
        if full.stochastic:  # its slack is bounded by its interval: the low end must not clear it
            low = mean - Z95 * _own_noise(records, distances, pooled)
            above = low > bound + 1e-9
            seen = f"mean SR {mean:.4f} (95% interval low {low:.4f}, {t} trials)"
        else:  # a deterministic agent on blank inputs is a blind policy: never above the optimum
            above = mean > bound + 1e-9
            seen = f"mean SR {mean:.4f}"
        if above:
            return (
                "fail",
                f"on a world with blank patches and goals it scores {seen}, above {what}: it "
                f"reaches the goal through something other than its observations",
            )
        return (
            "pass",
            f"inputs hold nothing of the episode; blank world ({len(runs)} x {n} episodes, "
            f"{scored} scored): {seen} "
            f"<= {what}",
        )

    attempt("no-leak", no_leak)
    return report


def agent_for_check(
    name: str, kwargs: dict[str, Any], isolate: str, manifest: Any
) -> tuple[Any, str, str]:
    """The agent to check, where it runs, and a note (or ""): in a sandboxed child unless
    ``isolate`` is ``none`` (``auto``: the strongest sandbox that works, else a plain child
    process, said in the note); a privileged agent in-process (it reads the goal by design, so
    isolation keeps nothing from it). Close the agent (``close()``) when it is isolated."""
    from agl_bench.agent_api.registry import AGENTS, load_plugins, make_agent
    from agl_bench.run.isolation import (
        IN_PROCESS,
        IsolatedAgent,
        IsolationError,
        PrivilegedAgentError,
        choose,
    )

    if isolate == IN_PROCESS:
        return make_agent(name, **kwargs), "in-process", ""
    load_plugins()
    AGENTS.entry(name)  # an unknown name fails here, before any child starts
    note = ""
    try:
        mode = choose(isolate)
    except IsolationError as exc:
        if isolate != "auto":
            raise
        note = f"{str(exc).split(':')[0]}; checking in a plain child process"
        mode = "process"
    try:
        return IsolatedAgent(name, kwargs, mode, manifest), f"isolated ({mode})", note
    except PrivilegedAgentError:
        return make_agent(name, **kwargs), "in-process (privileged)", note
