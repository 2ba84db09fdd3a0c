"""What a results file records about its agent, so that the run can be repeated and checked.

The ``agent`` block of a results file (written by :func:`agl_bench.run.runner.run_agent`)::

    {"name": "ppo", "privileged": false, "stochastic": true, "config": {...},
     "origin": "built-in",               # the registry's origin: "built-in", or the distribution
                                         # name of the plug-in; null: not a registered agent
     "package": {"name": "agl-bench", "version": "0.1.0"},   # what provides the agent
     "kwargs": {"checkpoint": "runs/ppo"},   # JSON constructor arguments (null: not JSON)
     "checkpoint_sha256": {"config.json": "...", "model.safetensors": "..."}}  # learned agents

``registry_name`` is added when the agent was built from a registry name other than its
``name``. ``checkpoint_sha256`` is present for agents that load a checkpoint folder (the learned
baselines and GOMAA-Geo: they record the folder they loaded as ``where``); it is null for an
in-memory model, which cannot be re-run.

``agl-bench reproduce`` (:mod:`agl_bench.run.reproduce`) rebuilds the agent from these fields.
"""

from __future__ import annotations

import json
import os
import re
from importlib import metadata
from pathlib import Path
from typing import Any

from agl_bench._version import __version__
from agl_bench.core.errors import AglError, CheckpointError
from agl_bench.data.io import canonical_json, sha256_file

BUILT_IN = "built-in"
DISTRIBUTION = "agl-bench"
#: The files of a checkpoint folder that decide what a learned agent does.
CHECKPOINT_FILES = ("config.json", "model.safetensors")
IN_MEMORY = "(in memory)"


def normalise_distribution(name: str) -> str:
    """A distribution name in its canonical form (PEP 503): ``My_Plugin`` -> ``my-plugin``."""
    return re.sub(r"[-_.]+", "-", name).lower()


def installed_version(distribution: str) -> str | None:
    """The installed version of ``distribution``, or None when it is not installed."""
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def package_of(origin: str | None) -> dict[str, Any] | None:
    """``{name, version}`` of what provides an agent of this registry origin, as installed here."""
    if origin is None:
        return None
    if origin == BUILT_IN:
        return {"name": DISTRIBUTION, "version": __version__}
    return {"name": origin, "version": installed_version(origin)}


def registry_origin(name: str) -> str | None:
    """The registry origin of the agent ``name`` here (built-in or a plug-in's distribution)."""
    from agl_bench.agent_api.registry import AGENTS, load_plugins

    load_plugins()
    return AGENTS.entry(name).origin if name in AGENTS else None


def registry_class(name: str) -> Any:
    """The registered class (or factory) of ``name``; raises :class:`AglError` if not loadable."""
    from agl_bench.agent_api.registry import AGENTS, load_plugins

    load_plugins()
    return AGENTS.get(name)


def checkpoint_sha256(folder: str | os.PathLike[str]) -> dict[str, str]:
    """sha256 of each of :data:`CHECKPOINT_FILES` in a checkpoint folder."""
    root = Path(folder).expanduser()
    out: dict[str, str] = {}
    for name in CHECKPOINT_FILES:
        path = root / name
        if not path.is_file():
            raise CheckpointError(
                f"{path} is missing, so checkpoint {root} cannot be hashed; pass the folder that "
                f"`agl-bench train --out DIR` wrote"
            )
        out[name] = sha256_file(path)
    return out


def loaded_checkpoint(agent: Any) -> tuple[bool, Path | None]:
    """``(loads a checkpoint, the folder it loaded)``; the folder is None for in-memory models.

    An agent loads a checkpoint when its ``loads_checkpoint`` is True; its ``checkpoint_folder``
    (a path, or None for an in-memory model) is what it loaded. That is what
    :class:`~agl_bench.agents.checkpoint.LearnedAgent` (and so every built-in learned agent)
    sets; a plug-in may set the two as well to have its checkpoint hashed into its results.
    """
    if getattr(agent, "loads_checkpoint", False) is not True:
        return False, None
    folder = getattr(agent, "checkpoint_folder", None)
    if folder is not None and not isinstance(folder, str | os.PathLike):
        raise CheckpointError(
            f"agent {getattr(agent, 'name', agent)!r}: checkpoint_folder must be a path or None, "
            f"got {type(folder).__name__}"
        )
    return True, (None if folder is None else Path(folder))


def json_kwargs(kwargs: dict[str, Any] | None) -> dict[str, Any] | None:
    """The constructor arguments as JSON (paths as strings); None when they are not JSON."""
    if not kwargs:
        return {}
    plain = {str(k): (os.fspath(v) if isinstance(v, os.PathLike) else v) for k, v in kwargs.items()}
    try:
        out: dict[str, Any] = json.loads(canonical_json(plain))
    except (TypeError, ValueError):
        return None
    return out


def agent_block(
    agent: Any,
    kwargs: dict[str, Any] | None = None,
    registry_name: str | None = None,
    config: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``agent`` block of a results file.

    Args:
        agent: The agent instance that ran.
        kwargs: The constructor arguments it was built with (``make_agent(name, **kwargs)``).
        registry_name: The registry name it was built from (default: its ``name``).
        config: Its settings (default: ``agent.config()`` when it has one).
    """
    if config is None:
        config = agent.config() if callable(getattr(agent, "config", None)) else {}
    name = str(agent.name)
    lookup = registry_name or name
    try:
        origin = registry_origin(lookup)
    except AglError:
        origin = None
    block: dict[str, Any] = {
        "name": name,
        "privileged": bool(agent.privileged),
        "stochastic": bool(agent.stochastic),
        "config": config,
        "origin": origin,
        "package": package_of(origin),
        "kwargs": json_kwargs(kwargs),
    }
    if registry_name is not None and registry_name != name:
        block["registry_name"] = registry_name
    learned, folder = loaded_checkpoint(agent)
    if learned:
        block["checkpoint_sha256"] = None if folder is None else checkpoint_sha256(folder)
    return block
