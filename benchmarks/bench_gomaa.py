"""GOMAA-Geo evaluation throughput: episodes per second, batched evaluator, cached embeddings.

Runs the shipped ``gomaa`` checkpoint (and, with ``--agents``, any of its ablations) on the test
split of the default synthetic world, one trial at a time. A warm-up trial fills the embedding
cache and the page cache; the timed rounds then measure the agent (GASP forward with a key/value
cache, two tokens per step, plus the planner MLP) and the batched evaluator together. The median
over rounds is reported. For scale: the paper reports 890 episodes in 24.6 s on a V100; the public
code's model is a Falcon-config variant of width 1152 and 12 layers, about 237M parameters (not a
7B model). Usage::

    python benchmarks/bench_gomaa.py
    python benchmarks/bench_gomaa.py --rounds 5 --agents gomaa llm-geo --json out.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from typing import Any


def bench(agent_name: str, manifest: Any, rounds: int, device: str) -> dict[str, Any]:
    from agl_bench.agents import make_agent
    from agl_bench.evaluate import evaluate

    agent = make_agent(agent_name, device=device)
    evaluate(agent, manifest, split="test", trials=1, seed=0)  # warm-up: caches
    times = []
    n = 0
    for r in range(rounds):
        t0 = time.perf_counter()
        run = evaluate(agent, manifest, split="test", trials=1, seed=r)
        times.append(time.perf_counter() - t0)
        n = len(run.records)
    median = statistics.median(times)
    return {
        "agent": agent_name,
        "episodes": n,
        "median_s": round(median, 3),
        "episodes_per_s": round(n / median, 1),
        "ms_per_episode": round(1000 * median / n, 3),
    }


def main(argv: list[str] | None = None) -> int:
    import torch

    from agl_bench.datasets import resolve_manifest

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--agents", nargs="+", default=["gomaa"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    manifest = resolve_manifest(None)
    rows = [bench(a, manifest, args.rounds, args.device) for a in args.agents]
    print(
        f"{manifest.id} test split, batched evaluator, {args.device}, "
        f"torch threads {torch.get_num_threads()}, {platform.processor() or platform.machine()}"
    )
    print("| agent | episodes | median s | episodes/s | ms/episode |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['agent']} | {r['episodes']} | {r['median_s']} | {r['episodes_per_s']} | "
            f"{r['ms_per_episode']} |"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({"manifest": manifest.id, "device": args.device, "rows": rows}, handle)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
