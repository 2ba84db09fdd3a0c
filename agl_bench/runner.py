"""One call from an agent name to a scored, provenance-stamped results document."""

from __future__ import annotations

import time
from collections.abc import Sequence
from datetime import datetime, timezone
from typing import Any

from agl_bench.agent_record import agent_block
from agl_bench.agents import make_agent
from agl_bench.evaluate import evaluate, select_episodes
from agl_bench.manifest import Manifest
from agl_bench.reference import reference_section
from agl_bench.results import RESULTS_SCHEMA_VERSION, ResultsDoc, provenance
from agl_bench.scoring import score


def run_agent(
    agent: Any | str,
    manifest: Manifest,
    split: str = "test",
    budget: int | None = None,
    distances: Sequence[int] | None = None,
    modality: str = "aerial",
    trials: int | None = None,
    seed: int = 0,
    mode: str = "auto",
    progress: bool = False,
    agent_kwargs: dict[str, Any] | None = None,
    registry_name: str | None = None,
) -> ResultsDoc:
    """Evaluate an agent (an instance or a registered name) and return the results document.

    ``agent_kwargs`` are the constructor arguments: with a name, the agent is built with them;
    with an instance, pass the ones it was built with. Either way the results record them
    (``agent.kwargs``) so that ``agl-bench reproduce`` can build the same agent again.
    ``registry_name``: the registry name an instance was built from (when its ``name`` differs,
    e.g. ``sb3`` with ``name="my-ppo"``), recorded so that it can be rebuilt.

    The manifest's track (:attr:`~agl_bench.manifest.Manifest.track`) sets the default budget
    (the track's for the grid: 10 on the paper track's 5 x 5, 14 on the search track's 8 x 8),
    how SR aggregates and which references the results carry; the results record it as
    ``protocol.track``.
    """
    if isinstance(agent, str):
        registry_name = agent
        agent = make_agent(agent, **(agent_kwargs or {}))
    track = manifest.track
    if budget is None:
        budget = track.budget_for(manifest.grid)
    episodes, wanted = select_episodes(manifest, split, distances)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    t0 = time.perf_counter()
    run = evaluate(
        agent,
        manifest,
        split=split,
        budget=budget,
        modality=modality,
        trials=trials,
        seed=seed,
        mode=mode,
        episodes=episodes,
        distances=wanted,  # the run's distance set (a search split may lack some C)
        progress=progress,
    )
    duration = time.perf_counter() - t0
    return results_document(
        manifest,
        split,
        budget,
        wanted,
        modality,
        episodes,
        run.records,
        # name, privileged, stochastic, config, and what a re-run needs: origin, package, kwargs,
        # checkpoint_sha256 (see agl_bench.agent_record).
        agent_block(agent, agent_kwargs, registry_name),
        {"trials": run.trials, "seeds": run.seeds, "mode": run.mode},
        started,
        duration,
    )


def results_document(
    manifest: Manifest,
    split: str,
    budget: int,
    wanted: Sequence[int],
    modality: str,
    episodes: Sequence[Any],
    records: list[dict[str, Any]],
    agent: dict[str, Any],
    run: dict[str, Any],
    started: str,
    duration: float,
) -> ResultsDoc:
    """The results document of a run's records: references and metrics for the manifest's
    track, the protocol (``run``: ``trials``, ``seeds``, ``mode``) and provenance. The local and
    the Ray runners both build their documents here."""
    track = manifest.track
    grid = manifest.grid
    reference = reference_section(grid, budget, wanted, episodes, track=track)
    if track.pooled:
        metrics = score(
            records,
            wanted,
            blind=reference["blind_sr"],
            track=track,
            blind_pooled=reference["blind_sr_pooled"],
            blind_bins=reference["blind_sr_bins"],
        )
    else:
        metrics = score(records, wanted, blind=reference["blind_sr"])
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
            "trials": run["trials"],
            "seeds": run["seeds"],
            "evaluator": run["mode"],
        },
        "metrics": metrics,
        "reference": reference,
        "episodes": records,
        "provenance": provenance(started, duration, run["seeds"]),
    }
