"""The agent registry: built-in agents as lazy targets, plug-ins from the entry-point group
``agl_bench.agents``, and :func:`make_agent`, which builds one by name and adapts a minimal agent.

Built-ins are named by ``"module:attribute"`` strings, so this module imports none of them; outside
packages add agents through the entry-point group::

    [project.entry-points."agl_bench.agents"]
    my-agent = "my_package.agent:MyAgent"
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

from agl_bench.core.errors import AglError
from agl_bench.core.registry import Registry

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
    ``reset``) runs with the defaults of :func:`~agl_bench.agent_api.base.as_agent`: its
    entry-point name, not privileged, stochastic.
    """
    from agl_bench.agent_api.base import as_agent, is_factory

    load_plugins()
    target = AGENTS.get(name)
    if is_factory(target):
        check_kwargs(name, target, kwargs)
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


def _accepts(value: Any, hint: Any) -> bool:
    """Whether a JSON value fits a constructor annotation (``Any``, unions, ``None``, bool, int,
    float, str, paths, lists and dicts; anything else is the agent's to check)."""
    import os
    import types
    import typing

    if hint is Any or hint is object:
        return True
    origin = typing.get_origin(hint)
    if origin is typing.Union or isinstance(hint, types.UnionType):
        return any(_accepts(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin is os.PathLike or (isinstance(hint, type) and issubclass(hint, os.PathLike)):
        return isinstance(value, str | os.PathLike)
    if origin in (list, tuple) or hint in (list, tuple):
        return isinstance(value, list | tuple)
    if origin is dict or hint is dict:
        return isinstance(value, dict)
    return True


def check_kwargs(name: str, factory: Any, kwargs: dict[str, Any]) -> None:
    """Refuse constructor arguments of the wrong kind before the agent is built, naming the
    argument, its value and the kind its constructor declares (``"deterministic": "no"`` for a
    bool, a number for a checkpoint path); unknown names are left to the constructor's own
    message. Annotations that cannot be resolved are not checked."""
    import inspect
    import typing

    init = factory.__init__ if inspect.isclass(factory) else factory
    try:
        hints = typing.get_type_hints(init)
        params = inspect.signature(factory).parameters
    except Exception:  # a plug-in's annotations are its own business
        return
    for key, value in kwargs.items():
        if key not in params or key not in hints:
            continue
        if not _accepts(value, hints[key]):
            shown = repr(value)
            shown = shown if len(shown) <= 60 else shown[:57] + "..."
            kind = getattr(hints[key], "__name__", None) or str(hints[key]).replace("typing.", "")
            raise AglError(
                f"agent {name!r}: argument {key}={shown} must be {kind}; fix it in --agent-args"
            )
