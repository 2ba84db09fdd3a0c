"""agl-bench: a benchmark toolkit for active geo-localization (AGL).

Importing the package registers the gymnasium environment ``agl_bench/AGL-v0``. The Python API
(:mod:`agl_bench.app.api`: ``evaluate``, ``load_results``, ``submit``, ``register_manifest``,
``reference``, ``plot``, ``Results``) and ``SB3Agent`` are exported here and loaded on first use,
so ``import agl_bench`` stays light.

The package is layered; each folder imports only the ones before it (``tests/test_layout.py``
walks the imports)::

    core/        errors, protocol kernel and step, tracks, specs, bounds, entry-point registry
    data/        files, manifests, areas, episodes, embedding cache, manifest ids
    score/       scoring, exact references, results files, comparisons, tables, pictures
    worlds/      the synthetic world generator
    encoders/    patch and goal encoders
    agent_api/   the plug-in API (task spec, sealed view, agent protocols) and the agent registry
    run/         environment, evaluator, isolation, runner, agent checker, reproduce
    agents/      the built-in agents and their training
    dataset_builders/  real and synthetic builders
    leaderboard/ the board, submissions, the evaluated tier
    distributed/ Ray runs, matrices and embedding
    app/         the Python API facade and the command line

Modules that moved keep their old import paths working for a release (:mod:`agl_bench._moved`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from agl_bench._moved import install as _install_moved
from agl_bench._version import __version__
from agl_bench.run.env import ENV_ID, register

register()
_install_moved()

if TYPE_CHECKING:
    from agl_bench.agents.sb3 import SB3Agent
    from agl_bench.app.api import (
        Results,
        evaluate,
        load_results,
        plot,
        reference,
        register_manifest,
        submit,
    )

#: Public names loaded on first use: name -> module.
_LAZY = {
    "Results": "agl_bench.app.api",
    "evaluate": "agl_bench.app.api",
    "load_results": "agl_bench.app.api",
    "plot": "agl_bench.app.api",
    "reference": "agl_bench.app.api",
    "register_manifest": "agl_bench.app.api",
    "submit": "agl_bench.app.api",
    "SB3Agent": "agl_bench.agents.sb3",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'agl_bench' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "ENV_ID",
    "Results",
    "SB3Agent",
    "__version__",
    "evaluate",
    "load_results",
    "plot",
    "reference",
    "register_manifest",
    "submit",
]
