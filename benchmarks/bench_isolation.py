"""What isolated evaluation costs: in-process against ``--isolate``, side by side.

For each agent of ``--agents`` (default random, gomaa, belief: their shipped checkpoints) on the
test split of a default world (``--track paper``: synthetic-5x5-v3, 1,200 episodes, B = 10;
``--track search``: synthetic-search-8x8-v3, 4,032 episodes, B = 14), one trial per round, the
same salt for every run, interleaved round by round so that each setting sees the same load:

* ``in-process``: ``evaluate(agent)`` on the agent built here;
* each sandbox of ``--modes`` (default: those that work here, and ``process``): the agent built
  and run in the child, observations and actions over the pipe (:mod:`agl_bench.run.isolation`).

Each setting's agent is built once: the child's start (a fresh Python, its imports, the agent's
checkpoint; ``agl-bench run --isolate`` pays it once per run) is reported on its own, and the
runs are timed with the agent warm, so that the ratio is what the pipe and the sandbox cost per
evaluated episode.

Every isolated run's records must equal the in-process ones (the script stops otherwise). A
warm-up run of each setting fills the embedding cache and the page cache. Reported: the median
run time per setting, its ratio to in-process, and the start. Usage::

    python benchmarks/bench_isolation.py                      # 3 rounds, paper track
    python benchmarks/bench_isolation.py --track search --rounds 5 --json out.json
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import time
from typing import Any


def build(agent: str, mode: str, manifest: Any) -> tuple[Any, float]:
    """The agent (in-process, or its isolated proxy with the child started) and the seconds it
    took to get there: a child's start is its Python, imports and the agent's checkpoint."""
    from agl_bench.agents import make_agent
    from agl_bench.run.isolation import IsolatedAgent

    t0 = time.perf_counter()
    built = make_agent(agent) if mode == "in-process" else IsolatedAgent(agent, {}, mode, manifest)
    return built, time.perf_counter() - t0


def one(built: Any, manifest: Any, budget: int) -> tuple[float, list[Any]]:
    from agl_bench.run.evaluate import evaluate

    t0 = time.perf_counter()
    run = evaluate(built, manifest, budget=budget, trials=1, salt="b1")
    return time.perf_counter() - t0, run.records


def main(argv: list[str] | None = None) -> int:
    from agl_bench.core.tracks import get_track
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.run.isolation import works
    from agl_bench.score.tables import table

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", nargs="+", default=["random", "gomaa", "belief"])
    parser.add_argument("--modes", nargs="+", default=None, help="bwrap unshare process")
    parser.add_argument("--track", default="paper", choices=["paper", "search"])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", default=None, help="also write the numbers here")
    args = parser.parse_args(argv)
    modes = args.modes or [
        *(s for s in ("bwrap", "unshare") if shutil.which(s) and works(s)),
        "process",
    ]
    track = get_track(args.track)
    manifest = resolve_manifest(None, track=track)
    budget = track.budget_for(manifest.grid)
    settings = ["in-process", *modes]
    times: dict[tuple[str, str], list[float]] = {}
    starts: dict[tuple[str, str], float] = {}
    for agent in args.agents:
        built = {}
        for mode in settings:
            built[mode], starts[(agent, mode)] = build(agent, mode, manifest)
        base: list[Any] | None = None
        for mode in settings:  # warm-up (caches), and the records check
            _, records = one(built[mode], manifest, budget)
            if base is None:
                base = records
            elif records != base:
                raise SystemExit(f"{agent}: {mode} records differ from in-process ones")
        for r in range(args.rounds):
            for mode in settings:
                seconds, _ = one(built[mode], manifest, budget)
                times.setdefault((agent, mode), []).append(seconds)
                print(f"  round {r + 1}: {agent} {mode} {seconds:.2f} s", flush=True)
        for mode in settings:
            close = getattr(built[mode], "close", None)
            if close is not None:
                close()
    rows, out = [], []
    for agent in args.agents:
        ref = statistics.median(times[(agent, "in-process")])
        for mode in settings:
            med = statistics.median(times[(agent, mode)])
            start = starts[(agent, mode)]
            ratio = med / ref
            rows.append([agent, mode, f"{start:.2f}", f"{med:.3f}", f"{ratio:.2f}x"])
            out.append(
                {"agent": agent, "mode": mode, "start_s": start, "run_s": med, "ratio": ratio}
            )
    print(f"\n{manifest.id}, test split, 1 trial, median of {args.rounds} rounds")
    print(table(["agent", "setting", "start s", "run s", "run vs in-process"], rows))
    if args.json:
        doc = {"machine": platform.platform(), "manifest": manifest.id, "results": out}
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
