"""One call from an agent name to a scored, provenance-stamped results document."""

from __future__ import annotations

import time
from collections.abc import Sequence
from datetime import datetime, timezone
from typing import TYPE_CHECKING, Any

from agl_bench.agent_api.registry import make_agent
from agl_bench.core.errors import AglError
from agl_bench.data.manifest import Manifest
from agl_bench.run.agent_record import agent_block
from agl_bench.run.evaluate import run_spec
from agl_bench.run.spec import RunSettings, RunSpec
from agl_bench.score.reference import reference_section, score_blind
from agl_bench.score.results import (
    RESULTS_SCHEMA_VERSION,
    EpisodeRecord,
    ResultsDoc,
    provenance,
)
from agl_bench.score.scoring import score

if TYPE_CHECKING:
    from typing import Unpack  # Python 3.11; annotations only (the package runs on 3.10)


def run_agent(
    agent: Any | str,
    manifest: Manifest,
    *,
    progress: bool = False,
    agent_kwargs: dict[str, Any] | None = None,
    registry_name: str | None = None,
    isolate: str | bool | None = None,
    **settings: Unpack[RunSettings],
) -> ResultsDoc:
    """Evaluate an agent (an instance or a registered name) and return the results document.

    ``settings`` (split, budget, distances, modality, trials, seed, mode, salt: see
    :class:`~agl_bench.run.spec.RunSettings`) go, unread, to
    :meth:`RunSpec.resolve <agl_bench.run.spec.RunSpec.resolve>`.

    ``agent_kwargs`` are the constructor arguments: with a name, the agent is built with them;
    with an instance, pass the ones it was built with. Either way the results record them
    (``agent.kwargs``) so that ``agl-bench reproduce`` can build the same agent again.
    ``registry_name``: the registry name an instance was built from (when its ``name`` differs,
    e.g. ``sb3`` with ``name="my-ppo"``), recorded so that it can be rebuilt.
    ``salt``: the run's secret salt (default: a fresh one; results record it as
    ``protocol.salt`` once the run is over, and ``reproduce`` passes it back).
    ``isolate``: run the agent in a sandboxed child process (:mod:`agl_bench.run.isolation`:
    ``True`` / ``"auto"``, ``"bwrap"``, ``"unshare"`` or the unsandboxed ``"process"``); the
    agent must then be a registry name, built inside the sandbox. Results record the mode as
    ``protocol.isolation`` (``"none"`` in-process).

    The manifest's track (:attr:`~agl_bench.data.manifest.Manifest.track`) sets the default budget
    (the track's for the grid: 10 on the paper track's 5 x 5, 14 on the search track's 8 x 8),
    how SR aggregates and which references the results carry; the results record it as
    ``protocol.track``.
    """
    from agl_bench.run.isolation import IN_PROCESS, IsolatedAgent, IsolationError, choose

    isolation = choose(isolate)
    proxy: IsolatedAgent | None = None
    if isolation != IN_PROCESS:
        if not isinstance(agent, str):
            raise IsolationError(
                "an isolated run builds the agent inside its sandbox, so it needs the agent's "
                f"registry name (and agent_kwargs), not an object ({type(agent).__name__}): the "
                "object's code has already run in this process"
            )
        registry_name = agent
        proxy = IsolatedAgent(agent, agent_kwargs, isolation, manifest=manifest)
        agent = proxy
    elif isinstance(agent, str):
        registry_name = agent
        agent = make_agent(agent, **(agent_kwargs or {}))
    try:
        # The run's settings, resolved once here and passed down whole.
        spec = RunSpec.resolve(manifest, **settings)
        return _run(agent, manifest, spec, progress, agent_kwargs, registry_name, isolation)
    finally:
        if proxy is not None:
            proxy.close()


def _run(
    agent: Any,
    manifest: Manifest,
    spec: RunSpec,
    progress: bool,
    agent_kwargs: dict[str, Any] | None,
    registry_name: str | None,
    isolation: str,
) -> ResultsDoc:
    from agl_bench.agent_api.base import as_agent

    # A minimal plug-in (only ``act``) runs with the documented defaults, here as in evaluate():
    # the results' agent block reads the same name, privilege and stochasticity.
    agent = as_agent(agent, str(getattr(agent, "name", type(agent).__name__)))
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    t0 = time.perf_counter()
    run = run_spec(agent, manifest, spec, progress=progress)
    duration = time.perf_counter() - t0
    return results_document(
        manifest,
        run.settings,
        run.episodes,
        run.records,
        # name, privileged, stochastic, config, and what a re-run needs: origin, package, kwargs,
        # checkpoint_sha256 (see agl_bench.run.agent_record).
        agent_block(agent, agent_kwargs, registry_name),
        {"vectors": run.vectors, "isolation": isolation},
        started,
        duration,
    )


def results_document(
    manifest: Manifest,
    spec: RunSpec,
    episodes: Sequence[Any],
    records: list[EpisodeRecord],
    agent: dict[str, Any],
    run: dict[str, Any],
    started: str,
    duration: float,
) -> ResultsDoc:
    """The results document of a run's records: references and metrics for the manifest's
    track, the protocol (the settled ``spec``; ``run``: ``vectors``, ``isolation``) and
    provenance. The local and the Ray runners both build their documents here."""
    if spec.trials is None or spec.mode == "auto":
        raise AglError("results_document needs a spec settled for the agent (RunSpec.for_agent)")
    split, budget, wanted, modality = spec.split, spec.budget, spec.distances, spec.modality
    track = manifest.track
    grid = manifest.grid
    reference = reference_section(grid, budget, wanted, episodes, track=track)
    # Normalized against the larger of the exact blind reference and the blind optimum on these
    # episodes (reference.normalized_against).
    metrics = score(records, wanted, track=track, **score_blind(reference))
    return {
        "schema_version": RESULTS_SCHEMA_VERSION,
        "agent": agent,
        "dataset": {
            "name": manifest.dataset,
            "version": manifest.version,
            "manifest_id": manifest.id,
            "manifest_sha256": manifest.sha256,
            "split": split,
        },
        "protocol": {
            "protocol_version": 1,
            "track": track.ref(),
            "grid": {"rows": grid.rows, "cols": grid.cols},
            "budget": budget,
            "distances": list(wanted),
            "modality": modality,
            "trials": spec.trials,
            "seeds": spec.seeds,
            # Secret during the run (seeds and episode order depend on it); public from now on.
            "salt": spec.salt,
            "evaluator": spec.mode,
            # How the batched view's vectors were computed, per encoder id: "cache" (the
            # evaluator's own encoder and cache) or "observed" (the agent's encoder on its own
            # observations only).
            "vectors": dict(run.get("vectors") or {}),
            # Where the agent ran: "none" (this process), "bwrap" / "unshare" (a sandboxed child
            # process that saw only its observations) or "process" (a child, unsandboxed).
            "isolation": run.get("isolation", "none"),
        },
        "metrics": metrics,
        "reference": reference,
        "episodes": records,
        "provenance": provenance(started, duration, spec.seeds),
    }
