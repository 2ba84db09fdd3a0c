"""``agl-bench run --backend ray``: one evaluation sharded by area over Ray actors.

Each actor builds the agent once and evaluates the episodes of its areas with the ordinary
evaluator (:func:`agl_bench.run.evaluate.evaluate`); the driver merges the records into the
canonical
order (trial, then the split's episode order) and scores them exactly as
:func:`agl_bench.run.runner.run_agent` does. Every episode's random stream depends on ``(seed +
trial, episode id)`` alone, so the results file is the local one, field for field, except the
provenance's timing (``started``, ``duration_s``) and ``command``.

An actor whose process dies (killed, out of memory, lost node) is restarted by Ray, builds the
agent again and re-runs its shard from the start, so a lost worker changes no record.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from typing import TYPE_CHECKING, Any

from agl_bench.core.errors import AglError
from agl_bench.data.manifest import Manifest
from agl_bench.distributed.cluster import (
    DEFAULT_RETRIES,
    applied_env,
    check_backend,
    cluster_cpus,
    connect,
    wait_all,
    worker_env,
)
from agl_bench.distributed.embed import torch_threads

if TYPE_CHECKING:
    from typing import Unpack  # Python 3.11; annotations only

    from agl_bench.run.spec import RunSettings

#: An agent to run: a registry name, or a zero-argument factory (picklable) that builds one.
AgentSource = str | Callable[[], Any]


def shard_areas(area_ids: Sequence[str], shards: int) -> list[list[str]]:
    """``area_ids`` cut into ``shards`` contiguous groups of near-equal size (none empty)."""
    n = len(area_ids)
    shards = max(1, min(shards, n))
    base, extra = divmod(n, shards)
    out, start = [], 0
    for i in range(shards):
        size = base + (1 if i < extra else 0)
        out.append(list(area_ids[start : start + size]))
        start += size
    return out


def _build(agent: AgentSource, agent_kwargs: dict[str, Any] | None) -> Any:
    from agl_bench.agent_api.base import as_agent
    from agl_bench.agent_api.registry import make_agent

    if isinstance(agent, str):
        return make_agent(agent, **(agent_kwargs or {}))
    built = agent()
    return as_agent(built, str(getattr(built, "name", type(built).__name__)))


def check_agent_name(agent: AgentSource) -> None:
    """Fail on the driver, before any cluster work, for a name no registry knows."""
    if not isinstance(agent, str):
        return
    from agl_bench.agent_api.registry import AGENTS, load_plugins
    from agl_bench.core.errors import unknown

    load_plugins()
    if agent not in AGENTS:
        raise unknown("agent", agent, AGENTS.names())


class ShardRunner:
    """What one Ray actor does: build the agent once, then evaluate shards of areas."""

    def __init__(
        self,
        agent: AgentSource,
        agent_kwargs: dict[str, Any] | None,
        manifest_path: str,
        manifest_sha256: str,
        env: dict[str, str],
        threads: int | None = None,
    ) -> None:
        from agl_bench.distributed.cluster import load_checked_manifest
        from agl_bench.distributed.embed import set_torch_threads

        self.env = env
        set_torch_threads(threads)  # the driver's count: the local run's arithmetic
        with applied_env(env):
            self.manifest = load_checked_manifest(manifest_path, manifest_sha256)
            self.agent = _build(agent, agent_kwargs)
            self.registry_name = agent if isinstance(agent, str) else None
            self.agent_kwargs = agent_kwargs

    def run(self, area_ids: list[str], spec_json: dict[str, Any]) -> dict[str, Any]:
        """Records of the episodes of ``area_ids`` (in the split's order) under the driver's
        :class:`~agl_bench.run.spec.RunSpec` (as JSON), the spec as settled for this worker's
        agent, and the agent block."""
        from agl_bench.run.agent_record import agent_block
        from agl_bench.run.evaluate import run_spec
        from agl_bench.run.spec import RunSpec

        with applied_env(self.env):
            keep = set(area_ids)
            spec = RunSpec.from_json(spec_json)
            mine = [e for e in spec.episodes(self.manifest) if e.area_id in keep]
            run = run_spec(self.agent, self.manifest, spec, episodes=mine)
            block = agent_block(self.agent, self.agent_kwargs, self.registry_name)
        return {
            "records": run.records,
            "spec": run.settings.to_json(),
            "vectors": run.vectors,
            "agent": block,
        }


def run_agent(
    agent: AgentSource,
    manifest: Manifest,
    *,
    progress: bool = False,
    agent_kwargs: dict[str, Any] | None = None,
    registry_name: str | None = None,
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    retries: int = DEFAULT_RETRIES,
    isolate: str | bool | None = None,
    **settings: Unpack[RunSettings],
) -> dict[str, Any]:
    """:func:`agl_bench.run.runner.run_agent` on the ``local`` or the ``ray`` backend.

    Args:
        agent: A registry name (built with ``agent_kwargs``), or a picklable zero-argument
            factory; ``backend="local"`` also takes an agent instance.
        backend: ``local`` (this process, :func:`agl_bench.run.runner.run_agent`) or ``ray``.
        address: Ray cluster address (default: join the local cluster or start one).
        workers: Shards of areas (default: the cluster's CPUs), run by at most one actor per
            CPU of the cluster.
        retries: Restarts of an actor whose process died, and re-runs of its shard.

    ``registry_name`` is recorded as on the local backend; on ``ray`` the agent is built from its
    registry name, which the record then names.

    The other arguments are those of :func:`agl_bench.run.runner.run_agent`; with ``ray`` the
    results equal the local ones except ``provenance.started`` / ``duration_s`` / ``command``.
    """
    check_backend(backend)
    if isolate not in (None, False, "none") and backend != "local":
        raise AglError(
            "--isolate runs on the local backend only (each Ray actor would need its own "
            "sandbox); drop --backend ray, or run without --isolate"
        )
    if backend == "local":
        from agl_bench.agent_api.base import is_factory
        from agl_bench.run.runner import run_agent as local_run

        built = _build(agent, None) if is_factory(agent) else agent  # names: built by local_run
        return dict(
            local_run(
                built,
                manifest,
                progress=progress,
                agent_kwargs=agent_kwargs,
                registry_name=registry_name,
                isolate=isolate,
                **settings,
            )
        )
    from tqdm import tqdm

    from agl_bench.run.spec import RunSpec

    check_agent_name(agent)
    # Resolved once, here, before any worker starts: one secret salt for every shard, so that
    # records do not depend on the sharding; each worker settles trials and mode for its agent.
    spec = RunSpec.resolve(manifest, **settings)
    episodes = spec.episodes(manifest)
    if not episodes:
        raise AglError(f"no episodes to run in split {spec.split!r} of manifest {manifest.id}")
    areas = list(dict.fromkeys(e.area_id for e in episodes))
    ray = connect(address)
    n = workers if workers is not None else cluster_cpus(ray)
    if n < 1:
        raise AglError(f"workers must be >= 1, got workers={n}")
    shards = shard_areas(areas, n)
    # Actors hold their CPU while they live: more than the cluster has would never start.
    n_actors = min(len(shards), cluster_cpus(ray))
    actor_cls = ray.remote(num_cpus=1, max_restarts=retries, max_task_retries=retries)(ShardRunner)
    env = worker_env()
    threads = torch_threads()
    actors = [
        actor_cls.remote(agent, agent_kwargs, str(manifest.path), manifest.sha256, env, threads)
        for _ in range(n_actors)
    ]
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    t0 = time.perf_counter()
    refs = [actors[i % n_actors].run.remote(s, spec.to_json()) for i, s in enumerate(shards)]
    parts: list[dict[str, Any] | None] = [None] * len(refs)
    name = agent if isinstance(agent, str) else getattr(agent, "__name__", "agent")
    bar = tqdm(total=len(areas), unit="area", disable=not progress, desc=f"{name} (ray)")

    def done(i: int, value: dict[str, Any]) -> None:
        parts[i] = value
        bar.update(len(shards[i]))

    try:
        wait_all(ray, refs, done)
    finally:
        bar.close()
        for a in actors:
            ray.kill(a)
    duration = time.perf_counter() - t0
    results = [p for p in parts if p is not None]
    first = results[0]
    for p in results[1:]:
        if (p["agent"], p["spec"]) != (first["agent"], first["spec"]):
            raise AglError(
                "the Ray workers built different agents (another agent block, trials or "
                "evaluator); install the same agl-bench and checkpoints on every node"
            )
    settled = RunSpec.from_json(first["spec"])
    assert settled.trials is not None
    order = {e.episode_id: i for i, e in enumerate(episodes)}
    records = sorted(
        (r for p in results for r in p["records"]),
        key=lambda r: (r["trial"], order[r["episode_id"]]),
    )
    expected = len(episodes) * settled.trials
    if len(records) != expected:
        raise AglError(
            f"the Ray shards returned {len(records)} records, expected {expected}; re-run"
        )
    from agl_bench.run.runner import results_document

    return dict(
        results_document(
            manifest,
            settled,
            episodes,
            records,
            first["agent"],
            {"vectors": first["vectors"], "isolation": "none"},
            started,
            duration,
        )
    )
