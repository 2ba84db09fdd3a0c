"""Agents: the plug-in API, the built-in agents and their registry.

Installed as ``agl_bench.agents`` (the repository folder ``agents/``). Built-ins are listed here
as lazy targets; outside packages add agents through the entry-point group ``agl_bench.agents``::

    [project.entry-points."agl_bench.agents"]
    my-agent = "my_package.agent:MyAgent"
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

from agl_bench.errors import AglError
from agl_bench.registry import Registry

ENTRY_POINT_GROUP = "agl_bench.agents"

AGENTS: Registry[Any] = Registry("agent")
AGENTS.add("random", "agl_bench.agents.random_agent:RandomAgent", "uniform over valid actions")
AGENTS.add(
    "blind",
    "agl_bench.agents.blind:BlindAgent",
    "exact blind optimum: a fixed path per start; never looks",
)
AGENTS.add(
    "oracle",
    "agl_bench.agents.oracle:OracleAgent",
    "shortest path to the goal (privileged: reads the goal position)",
)

AGENTS.add(
    "ppo",
    "agl_bench.agents.ppo:PPOAgent",
    "PPO baseline (MaskablePPO) on the current observation only; trained checkpoint",
)
AGENTS.add(
    "airloc",
    "agl_bench.agents.airloc:AirLocAgent",
    "AiRLoc baseline (Pirinen et al. 2022): LSTM over the history, aerial goals only",
)
AGENTS.add(
    "dit",
    "agl_bench.agents.dit:DecisionTransformerAgent",
    "Decision Transformer baseline (Chen et al. 2021) on offline shortest paths",
)

AGENTS.add(
    "sb3",
    "agl_bench.agents.sb3:SB3Agent",
    'your stable-baselines3 / sb3-contrib model: --agent-args \'{"path": "model.zip"}\'',
)

AGENTS.add(
    "gomaa",
    "agl_bench.agents.gomaa.agent:GomaaAgent",
    "GOMAA-Geo (Sarkar et al. 2024): GASP transformer over the history + PPO planner",
)
AGENTS.add(
    "mask-gomaa",
    "agl_bench.agents.gomaa.agent:MaskGomaaAgent",
    "ablation (the paper's Mask-GOMAA): trained GOMAA-Geo, goal token masked at test time",
)
AGENTS.add(
    "gomaa-goalblind",
    "agl_bench.agents.gomaa.agent:GoalBlindGomaaAgent",
    "ablation: GOMAA-Geo retrained with the goal token masked (goal-blind)",
)
AGENTS.add(
    "llm-geo",
    "agl_bench.agents.gomaa.agent:LlmGeoAgent",
    "ablation: GOMAA-Geo's GASP head alone, no planner",
)
AGENTS.add(
    "gomaa-sparse",
    "agl_bench.agents.gomaa.agent:SparseGomaaAgent",
    "ablation: GOMAA-Geo planner trained with the sparse reward",
)
AGENTS.add(
    "gomaa-nohistory",
    "agl_bench.agents.gomaa.agent:NoHistoryGomaaAgent",
    "ablation: GOMAA-Geo with the context masked to the goal and the current cell",
)

AGENTS.add(
    "belief",
    "agl_bench.agents.belief.agent:BeliefAgent",
    "belief search: track prior x learned likelihood, plans P(reach) over the steps left",
)
AGENTS.add(
    "belief-noprior",
    "agl_bench.agents.belief.agent:NoPriorBeliefAgent",
    "ablation: belief search with a uniform prior instead of the track's",
)
AGENTS.add(
    "belief-nolikelihood",
    "agl_bench.agents.belief.agent:NoLikelihoodBeliefAgent",
    "ablation: belief search on the track prior alone (should equal the blind optimum)",
)
AGENTS.add(
    "belief-greedy",
    "agl_bench.agents.belief.agent:GreedyBeliefAgent",
    "ablation: belief search walking to the posterior's mode (no planner)",
)

_plugins_loaded = False


def load_plugins() -> list[str]:
    """Add agents that installed packages declare under ``agl_bench.agents``; returns problems."""
    global _plugins_loaded
    problems: list[str] = []
    if _plugins_loaded:
        return problems
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = ep.dist.name if ep.dist is not None else "unknown distribution"
        try:
            AGENTS.add(ep.name, ep.value, "", origin=dist)
        except AglError as exc:
            problems.append(str(exc))
    _plugins_loaded = True
    return problems


def make_agent(name: str, /, **kwargs: Any) -> Any:
    """Build the agent registered as ``name`` (built-in or plug-in).

    A plug-in may be a class or a ready object; one that defines only ``act`` (and maybe
    ``reset``) runs with the defaults of :func:`~agl_bench.agents.base.as_agent`: its
    entry-point name, not privileged, stochastic.
    """
    from agl_bench.agents.base import as_agent, is_factory

    load_plugins()
    target = AGENTS.get(name)
    if is_factory(target):
        try:
            obj = target(**kwargs)
        except TypeError as exc:
            raise AglError(f"agent {name!r} cannot be built with {sorted(kwargs)}: {exc}") from None
    else:
        if kwargs:
            raise AglError(
                f"agent {name!r} is an object, not a class: it takes no {sorted(kwargs)}"
            )
        obj = target
    return as_agent(obj, name)


def check_agent(agent: Any, **kwargs: Any) -> Any:
    """Run the agent checker (:func:`agl_bench.agents.check.check_agent`)."""
    from agl_bench.agents.check import check_agent as run_checks

    return run_checks(agent, **kwargs)


def describe(name: str) -> str:
    """One line about an agent: its summary, or the first docstring line of its class."""
    entry = AGENTS.entry(name)
    if entry.summary:
        return entry.summary
    try:
        cls = AGENTS.get(name)
    except AglError as exc:
        return f"(cannot load: {exc})"
    text = getattr(cls, "summary", "") or (cls.__doc__ or "").strip().splitlines()[0:1]
    return text if isinstance(text, str) else (text[0] if text else "")
