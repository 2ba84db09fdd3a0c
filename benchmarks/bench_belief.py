"""Belief-search evaluation throughput on the search track, beside GOMAA-Geo and blind.

Runs, on the test split of ``synthetic-search-8x8-v3`` (4,032 episodes, B = 14), one trial per
round and agent, interleaved so that every agent sees the same machine load:

* ``belief`` (its shipped search-track checkpoint: the likelihood network, the posterior and the
  beam-8 planner), through the batched evaluator with cached embeddings;
* ``gomaa`` (shipped search-track checkpoint), the same way;
* ``blind`` (a table lookup per step): the evaluator's own cost, a floor.

A warm-up trial of each fills the embedding cache. Episodes per second are medians over rounds
(wall clock and the process's CPU time). A profile of one ``belief`` trial then splits its time
per step between the likelihood network, the posterior and the planner. Usage::

    python benchmarks/bench_belief.py                 # 3 rounds, 2 torch threads
    python benchmarks/bench_belief.py --rounds 5 --threads 1 --json out.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from typing import Any

AGENTS = ("belief", "gomaa", "blind")


def trial(agent: Any, manifest: Any) -> tuple[float, float, int]:
    from agl_bench.run.evaluate import evaluate

    w0, c0 = time.perf_counter(), time.process_time()
    run = evaluate(agent, manifest, split="test", budget=14, trials=1)
    return time.perf_counter() - w0, time.process_time() - c0, len(run.records)


def profile(manifest: Any) -> dict[str, float]:
    """Seconds of one belief trial in the network, the posterior update and the planner."""
    from agl_bench.agents import make_agent
    from agl_bench.agents.belief import agent as mod
    from agl_bench.agents.belief.model import Posterior
    from agl_bench.agents.belief.planner import PathPlanner

    spent = {"likelihood network": 0.0, "posterior": 0.0, "planner": 0.0}

    def timed(key: str, fn: Any) -> Any:
        def inner(*args: Any, **kw: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                spent[key] += time.perf_counter() - t0

        return inner

    saved = (mod.likelihoods, Posterior.update, Posterior.mass, PathPlanner.plan)
    mod.likelihoods = timed("likelihood network", saved[0])
    Posterior.update = timed("posterior", saved[1])  # type: ignore[method-assign]
    Posterior.mass = timed("posterior", saved[2])  # type: ignore[method-assign]
    PathPlanner.plan = timed("planner", saved[3])  # type: ignore[method-assign]
    try:
        wall, _, n = trial(make_agent("belief"), manifest)
    finally:
        mod.likelihoods, Posterior.update, Posterior.mass, PathPlanner.plan = saved  # type: ignore[method-assign]
    spent["everything else (evaluator, cache lookups)"] = wall - sum(spent.values())
    spent["total"] = wall
    spent["episodes"] = n
    return spent


def main(argv: list[str] | None = None) -> int:
    import torch

    from agl_bench.agents import make_agent
    from agl_bench.data.datasets import resolve_manifest

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3, help="timed rounds (default 3)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--manifest", default="synthetic-search-8x8-v3")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    manifest = resolve_manifest(args.manifest, quiet=True)
    agents = {name: make_agent(name) for name in AGENTS}
    for agent in agents.values():
        trial(agent, manifest)  # warm-up: the cache, the page cache, the checkpoints
    times: dict[str, list[tuple[float, float, int]]] = {name: [] for name in AGENTS}
    for _ in range(args.rounds):
        for name, agent in agents.items():
            times[name].append(trial(agent, manifest))
    rows = {}
    for name, ts in times.items():
        n = ts[0][2]
        wall = statistics.median(t[0] for t in ts)
        cpu = statistics.median(t[1] for t in ts)
        rows[name] = {"episodes": n, "wall_s": wall, "cpu_s": cpu, "eps_per_s": n / wall}
    prof = profile(manifest)
    load = ""
    try:
        import os

        load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        pass
    print(
        f"{manifest.id} test split, B = 14, {args.rounds} rounds, torch threads {args.threads}, "
        f"load average {load}, {platform.processor() or platform.machine()}"
    )
    print(f"{'agent':<8} {'episodes':>8} {'wall s':>8} {'CPU s':>8} {'episodes/s':>11}")
    for name, r in rows.items():
        print(
            f"{name:<8} {r['episodes']:>8} {r['wall_s']:>8.2f} {r['cpu_s']:>8.2f} "
            f"{r['eps_per_s']:>11.0f}"
        )
    ratio = rows["belief"]["eps_per_s"] / rows["gomaa"]["eps_per_s"]
    print(f"belief / gomaa throughput: {ratio:.2f}x")
    print("one belief trial, where the time goes:")
    total = prof["total"]
    for key, value in prof.items():
        if key not in ("total", "episodes"):
            print(f"  {key:<45} {value:6.2f} s  {100 * value / total:5.1f} %")
    if args.json:
        doc = {"rows": rows, "profile": prof, "threads": args.threads, "load": load}
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
