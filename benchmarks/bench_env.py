"""Environment and evaluator throughput, measured side by side in one run.

Measures, on one synthetic manifest and the ``random`` agent:

* ``env (single)``: one ``gymnasium.make("agl_bench/AGL-v0")`` env, ``agent.act`` + ``env.step``;
* ``env (vector, sync x8)``: ``gymnasium.make_vec`` with 8 sync copies, random valid actions;
* ``gym loop evaluator``: ``evaluate(mode="gym")``, the plain per-episode gymnasium loop;
* ``batched evaluator``: ``evaluate(mode="batched")``, records included;
* ``batched core``: the vectorised stepping alone (no per-episode records).

Each measurement is repeated in interleaved rounds and the median is reported, so the ratios
come from the same minutes of the same machine. Usage::

    python benchmarks/bench_env.py                 # prints a Markdown table
    python benchmarks/bench_env.py --rounds 5 --json benchmarks/results/env.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

import agl_bench
from agl_bench.agent_api.base import TaskSpec
from agl_bench.agents import make_agent
from agl_bench.core.specs import Episode
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.run.evaluate import evaluate, run_batched_arrays


def bench_single_env(manifest: Manifest, steps: int) -> float:
    env = gym.make(agl_bench.ENV_ID, manifest=manifest.path)
    agent = make_agent("random")
    obs, info = env.reset(seed=0)
    agent.reset(obs, info, 0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        if terminated or truncated:
            obs, info = env.reset()
    return steps / (time.perf_counter() - t0)


def bench_vector_env(manifest: Manifest, steps: int, n_envs: int = 8) -> float:
    envs = gym.make_vec(
        agl_bench.ENV_ID, num_envs=n_envs, vectorization_mode="sync", manifest=manifest.path
    )
    rng = np.random.default_rng(0)
    _, info = envs.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps // n_envs):
        noise = rng.random((n_envs, 4))
        noise[~info["action_mask"]] = -1
        _, _, _, _, info = envs.step(noise.argmax(axis=1))
    elapsed = time.perf_counter() - t0
    envs.close()
    return (steps // n_envs) * n_envs / elapsed


def bench_evaluator(manifest: Manifest, episodes: list[Episode], mode: str) -> tuple[float, float]:
    t0 = time.perf_counter()
    run = evaluate(make_agent("random"), manifest, episodes=episodes, trials=1, mode=mode)
    elapsed = time.perf_counter() - t0
    steps = sum(r["steps"] for r in run.records)
    return steps / elapsed, len(run.records) / elapsed


def bench_core(manifest: Manifest, n: int) -> float:
    grid = manifest.grid
    pairs = grid.pairs_at(6)
    rows = pairs[np.random.default_rng(0).integers(len(pairs), size=n)]
    starts, goals = rows[:, :2].copy(), rows[:, 2:].copy()
    agent = make_agent("random")

    spec = TaskSpec(grid, 10, "aerial", (32, 32, 3), (6,))
    seeds = list(range(n))
    t0 = time.perf_counter()
    _, steps, _ = run_batched_arrays(agent, spec, starts, goals, None, seeds)
    return float(steps.sum()) / (time.perf_counter() - t0)


def median_of(rounds: int, fn: Callable[[], float]) -> list[float]:
    return [fn() for _ in range(rounds)]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=200_000, help="batched evaluator episodes")
    parser.add_argument("--gym-episodes", type=int, default=2_000, help="gym loop episodes")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        path, _ = SyntheticBuilder(n_train=0, n_val=0, n_test=50).build(tmp, progress=False)
        manifest = load_manifest(path)
        base = manifest.episodes("test")
        big = [base[i % len(base)] for i in range(args.episodes)]
        small = [base[i % len(base)] for i in range(args.gym_episodes)]
        evaluate(make_agent("random"), manifest, episodes=base, trials=1)  # warm caches

        samples: dict[str, list[float]] = {
            k: [] for k in ("single", "vector", "gym", "batched", "core")
        }
        episodes_per_s: dict[str, list[float]] = {"gym": [], "batched": []}
        for _ in range(args.rounds):  # interleaved rounds: the ratios share the same minutes
            samples["single"].append(bench_single_env(manifest, 20_000))
            samples["vector"].append(bench_vector_env(manifest, 20_000))
            steps, eps = bench_evaluator(manifest, small, "gym")
            samples["gym"].append(steps)
            episodes_per_s["gym"].append(eps)
            steps, eps = bench_evaluator(manifest, big, "batched")
            samples["batched"].append(steps)
            episodes_per_s["batched"].append(eps)
            samples["core"].append(bench_core(manifest, args.episodes))

    med = {k: statistics.median(v) for k, v in samples.items()}
    eps_med = {k: statistics.median(v) for k, v in episodes_per_s.items()}
    gym_loop = med["gym"]
    rows = [
        ("env (single), random agent", med["single"], None, med["single"] / gym_loop),
        ("env (vector, sync x8)", med["vector"], None, med["vector"] / gym_loop),
        ("gym loop evaluator", med["gym"], eps_med["gym"], 1.0),
        (
            "batched evaluator (with records)",
            med["batched"],
            eps_med["batched"],
            med["batched"] / gym_loop,
        ),
        ("batched core (stepping only)", med["core"], None, med["core"] / gym_loop),
    ]
    print(
        f"agl-bench {agl_bench.__version__}, python {platform.python_version()}, "
        f"median of {args.rounds} interleaved rounds"
    )
    print("| what | agent steps/s | episodes/s | x gym loop |")
    print("|---|---:|---:|---:|")
    for name, sps, eps, ratio in rows:
        print(f"| {name} | {sps:,.0f} | {'' if eps is None else f'{eps:,.0f}'} | {ratio:.1f}x |")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(
            json.dumps({"median": med, "episodes_per_s": eps_med, "samples": samples}, indent=1)
        )


if __name__ == "__main__":
    main()
