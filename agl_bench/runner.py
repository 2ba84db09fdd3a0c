"""One call from an agent name to a scored, provenance-stamped results document."""

from __future__ import annotations

import time
from collections.abc import Sequence
from datetime import datetime, timezone
from typing import Any

import numpy as np

from agl_bench.agents import make_agent
from agl_bench.evaluate import evaluate, select_episodes
from agl_bench.manifest import Manifest
from agl_bench.reference import random_walk_episode_sr, random_walk_sr
from agl_bench.results import RESULTS_SCHEMA_VERSION, ResultsDoc, provenance
from agl_bench.scoring import score


def run_agent(
    agent: Any | str,
    manifest: Manifest,
    split: str = "test",
    budget: int = 10,
    distances: Sequence[int] | None = None,
    modality: str = "aerial",
    trials: int | None = None,
    seed: int = 0,
    mode: str = "auto",
    progress: bool = False,
    agent_kwargs: dict[str, Any] | None = None,
) -> ResultsDoc:
    """Evaluate an agent (an instance or a registered name) and return the results document."""
    if isinstance(agent, str):
        agent = make_agent(agent, **(agent_kwargs or {}))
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
        progress=progress,
    )
    duration = time.perf_counter() - t0
    config = agent.config() if callable(getattr(agent, "config", None)) else {}
    grid = manifest.grid
    return {
        "schema_version": RESULTS_SCHEMA_VERSION,
        "agent": {
            "name": agent.name,
            "privileged": bool(agent.privileged),
            "stochastic": bool(agent.stochastic),
            "config": config,
        },
        "dataset": {
            "name": manifest.dataset,
            "version": manifest.version,
            "manifest_id": manifest.id,
            "manifest_sha256": manifest.sha256,
            "split": split,
        },
        "protocol": {
            "protocol_version": 1,
            "grid": {"rows": grid.rows, "cols": grid.cols},
            "budget": budget,
            "distances": list(wanted),
            "modality": modality,
            "trials": run.trials,
            "seeds": run.seeds,
            "evaluator": run.mode,
        },
        "metrics": score(run.records, wanted),
        "reference": {
            "random_walk_sr": {
                str(k): round(v, 6) for k, v in random_walk_sr(grid, budget, wanted).items()
            },
            "random_walk_sr_episodes": {
                str(c): round(
                    random_walk_episode_sr(
                        grid,
                        budget,
                        np.array([e.start[0] * grid.cols + e.start[1] for e in eps]),
                        np.array([e.goal[0] * grid.cols + e.goal[1] for e in eps]),
                    ),
                    6,
                )
                for c in wanted
                if (eps := [e for e in episodes if e.distance == c])
            },
            "note": (
                "exact SR of the uniform-valid-action random walk: random_walk_sr averages all "
                "ordered pairs at each C (the protocol's reference); random_walk_sr_episodes "
                "averages the evaluated episodes (the expected SR of random on them)"
            ),
        },
        "episodes": run.records,
        "provenance": provenance(started, duration, run.seeds),
    }
