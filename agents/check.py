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
  patch and goal is blank it scores no better than the exact blind reference (an agent that
  reaches the goal through anything but its observations fails here).

``agl-bench check-agent NAME`` runs it for a registered or plug-in agent.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agl_bench.agents.base import BatchView, PrivilegedBatchView, as_agent, supports_batch
from agl_bench.errors import AglError
from agl_bench.manifest import Manifest
from agl_bench.specs import Episode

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


def _canonical(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted(records, key=lambda r: (r["trial"], r["episode_id"]))


def _first_difference(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]]) -> str:
    if len(a) != len(b):
        return f"{len(a)} records vs {len(b)}"
    for x, y in zip(_canonical(a), _canonical(b), strict=True):
        if x != y:
            keys = [k for k in x if x.get(k) != y.get(k)]
            k = keys[0] if keys else "?"
            return f"episode {x['episode_id']} trial {x['trial']}: {k} {x.get(k)!r} vs {y.get(k)!r}"
    return "identical"


def _subset(episodes: Sequence[Episode], n: int) -> list[Episode]:
    """A spread-out, deterministic subset of at most ``n`` episodes (every k-th)."""
    if len(episodes) <= n:
        return list(episodes)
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
        budget: Step budget (default: the protocol's for the grid).
        modality: Goal modality.
        trials: Trials of the record checks (stochastic agents).
        episodes: Episodes of the record checks.
        gym_episodes: Episodes of the (slower) batched-equals-gym check.
        leak_trials: Trials of the blank-world check (over every ordered pair).
        name: The agent's name for messages (default: its ``name``).
    """
    from agl_bench.evaluate import evaluate, new_salt, select_episodes
    from agl_bench.protocol import default_budget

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
    filled = [
        a for a in ("name", "privileged", "stochastic", "setup", "reset") if not hasattr(agent, a)
    ]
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
    budget = budget if budget is not None else default_budget(manifest.grid)
    pool, distances = select_episodes(manifest, split, None)
    chosen = _subset(pool, episodes)
    kw: dict[str, Any] = {"budget": budget, "modality": modality, "split": split}
    n_trials = trials if full.stochastic else 1

    def attempt(check: str, body: Callable[[], tuple[str, str]]) -> None:
        try:
            status, message = body()
        except Exception as exc:  # a check reports what the agent raised, never crashes
            status, message = "fail", f"the agent raised {type(exc).__name__}: {exc}"
        add(CheckResult(check, status, message))

    base: dict[str, Any] = {}
    # One secret salt for every run of the check: records are compared across runs.
    kw["salt"] = new_salt()

    def run(**extra: Any) -> list[dict[str, Any]]:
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

    def gym_equal() -> tuple[str, str]:
        if not supports_batch(full):
            return "skip", "no batched path (the gym loop is the only one)"
        few = _subset(chosen, gym_episodes)
        a = evaluate(full, manifest, **kw, episodes=few, trials=n_trials, seed=3, mode="batched")
        b = evaluate(full, manifest, **kw, episodes=few, trials=n_trials, seed=3, mode="gym")
        diff = _first_difference(a.records, b.records)
        if diff == "identical":
            return "pass", f"{len(a.records)} records identical"
        return "fail", f"batched and gym loop differ: {diff}"

    attempt("batched-equals-gym", gym_equal)

    def order() -> tuple[str, str]:
        shuffled = list(chosen)
        np.random.default_rng(0).shuffle(shuffled)
        # Put the episode the agent solved fastest first, as a reviewer would: agents that read
        # one episode's state for the whole batch go wrong as soon as that episode ends.
        solved = [r for r in base["records"] if r["success"]]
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
        if not supports_batch(full):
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
        evaluate(spy, manifest, **kw, episodes=_subset(chosen, 20), trials=1, mode="gym")
        if supports_batch(full):
            evaluate(spy, manifest, **kw, episodes=_subset(chosen, 20), trials=1)
        if spy.problems:
            return "fail", "; ".join(sorted(set(spy.problems)))
        from agl_bench.reference import blind_reference

        pairs = all_pair_episodes(manifest, split, distances)
        t = leak_trials if full.stochastic else 1
        blank = evaluate(full, manifest, **kw, episodes=pairs, trials=t, blank_observations=True)
        track = getattr(manifest, "track", None)
        pooled = bool(getattr(track, "pooled", False))
        if pooled:  # every ordered pair once is the search track's distribution itself
            mean = float(np.mean([r["success"] for r in blank.records]))
        else:  # the paper track: the mean over C of SR(C)
            sr = {}
            for c in distances:
                wins = [r["success"] for r in blank.records if r["distance"] == c]
                sr[c] = float(np.mean(wins))
            mean = float(np.mean(list(sr.values())))
        ref = blind_reference(
            manifest.grid, budget, tuple(distances), objective="pooled" if pooled else None
        )
        bound = ref.upper_mean if not ref.exact and ref.upper_mean is not None else ref.mean
        n = len(blank.records)
        margin = 0.0 if not full.stochastic else 3 * math.sqrt(0.25 / max(n, 1))
        if mean > bound + margin + 1e-9:
            return (
                "fail",
                f"on a world with blank patches and goals it scores mean SR {mean:.4f}, above the "
                f"exact blind reference {bound:.4f} (+{margin:.4f}): it reaches the goal through "
                f"something other than its observations",
            )
        return (
            "pass",
            f"inputs hold nothing of the episode; blank world: mean SR {mean:.4f} <= blind "
            f"reference {bound:.4f}",
        )

    attempt("no-leak", no_leak)
    return report
