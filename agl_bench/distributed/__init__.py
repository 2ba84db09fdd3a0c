"""Running agl-bench on a Ray cluster: embedding, evaluation, sweeps and matrices of runs.

Every function takes ``backend="local"`` (this process, the code the CLI runs by default) or
``backend="ray"`` (a Ray cluster: ``address`` names it; default: join the cluster started on this
machine, or start a local one), and gives the same files either way:

* :func:`run_agent`: one evaluation, sharded by area over Ray actors, each building the agent once;
  the results equal the local ones except the provenance's ``started``, ``duration_s`` and
  ``command``.
* :class:`RayEmbeddingCache`: the embedding cache, encoded by a Ray Data actor pool; the same
  cache files, byte for byte.
* :func:`run_matrix` / :func:`load_matrix` / :func:`sweep_cells`: agents x manifests x tracks x
  budgets x seeds as one Ray task per cell, one results file per cell and an ``index.json``;
  resumable (complete, valid cells are kept).

Ray is imported only when ``backend="ray"`` is used (``pip install "agl-bench[ray]"``).
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "BACKENDS",
    "RayEmbeddingCache",
    "load_matrix",
    "run_agent",
    "run_matrix",
    "sweep_cells",
]

BACKENDS = ("local", "ray")

_LAZY = {
    "RayEmbeddingCache": "agl_bench.distributed.embed",
    "run_agent": "agl_bench.distributed.run",
    "load_matrix": "agl_bench.distributed.matrix",
    "run_matrix": "agl_bench.distributed.matrix",
    "sweep_cells": "agl_bench.distributed.matrix",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agl_bench.distributed' has no attribute {name!r}")
