"""The built-in agents (GOMAA-Geo, the paper's baselines, the belief agents, references) and the
names a plug-in author imports from here.

The registry lives in :mod:`agl_bench.agent_api.registry` and the plug-in API in
:mod:`agl_bench.agent_api.base`; both are re-exported here so ``from agl_bench.agents import
make_agent`` keeps working.
"""

from __future__ import annotations

from typing import Any

from agl_bench.agent_api.registry import (
    AGENTS,
    ENTRY_POINT_GROUP,
    check_kwargs,
    describe,
    load_plugins,
    make_agent,
)

__all__ = [
    "AGENTS",
    "ENTRY_POINT_GROUP",
    "check_agent",
    "check_kwargs",
    "describe",
    "load_plugins",
    "make_agent",
]


def check_agent(agent: Any, **kwargs: Any) -> Any:
    """Run the agent checker (:func:`agl_bench.run.check.check_agent`)."""
    from agl_bench.run.check import check_agent as run_checks

    return run_checks(agent, **kwargs)
