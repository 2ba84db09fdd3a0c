"""Wall time of a short PPO training run at different torch thread counts, side by side.

Each run is ``agl-bench train --agent ppo --steps STEPS --threads N`` in its own process (the
command sets the threads once; agents never do), alternating the thread counts ``--repeats``
times so that a change in the machine's load hits every count alike. The reported time is the
training call itself (``train_agent``: SB3's rollouts and updates plus one val evaluation), not
the process start. By default it trains on a small synthetic world built into a temporary
folder (nothing is written to the data home).

    python benchmarks/bench_train_threads.py                      # 2,048 steps at 1 and 2 threads
    python benchmarks/bench_train_threads.py --threads 1,2,4,8 --steps 8192
    python benchmarks/bench_train_threads.py --manifest synthetic-5x5-v3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, sys, time
from pathlib import Path
from agl_bench.agents.training import TrainJob, train_agent
from agl_bench.data.datasets import resolve_manifest
manifest = resolve_manifest(sys.argv[1], quiet=True)
job = TrainJob(agent="ppo", manifest=manifest, out=Path(sys.argv[2]), steps=int(sys.argv[3]),
               eval_every=int(sys.argv[3]), resume=False, progress=False,
               threads=int(sys.argv[4]))
t0 = time.perf_counter()
train_agent(job)
print(json.dumps({"seconds": time.perf_counter() - t0}))
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", default="1,2", help="thread counts (default 1,2)")
    parser.add_argument("--steps", type=int, default=2048, help="environment steps (2048)")
    parser.add_argument("--repeats", type=int, default=2, help="runs per thread count (2)")
    parser.add_argument("--manifest", help="manifest (default: a small world built here)")
    args = parser.parse_args()
    counts = [int(x) for x in args.threads.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "AGL_BENCH_HOME": os.environ.get("AGL_BENCH_HOME", tmp)}
        manifest = args.manifest
        if manifest is None:
            from agl_bench.dataset_builders.synthetic import SyntheticBuilder

            env["AGL_BENCH_HOME"] = tmp  # the small world's embeddings go to the temporary home
            builder = SyntheticBuilder(grid=5, n_train=20, n_val=5, n_test=5, version=99)
            path, _ = builder.build(Path(tmp) / "manifests", progress=False)
            manifest = str(path)
        times: dict[int, list[float]] = {n: [] for n in counts}
        # One unmeasured run first: it fills the embedding cache every measured run then reads.
        runs = [counts[0]] + [n for _ in range(args.repeats) for n in counts]
        for i, n in enumerate(runs):
            out = Path(tmp) / f"run{i}"
            cmd = [sys.executable, "-c", CHILD, manifest, str(out), str(args.steps), str(n)]
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            seconds = json.loads(done.stdout.strip().splitlines()[-1])["seconds"]
            if i > 0:
                times[n].append(seconds)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"PPO, {args.steps} steps, {cores} cores available, load average {load:.1f}")
    base = statistics.median(times[counts[0]])
    for n in counts:
        med = statistics.median(times[n])
        runs_s = ", ".join(f"{t:.1f}" for t in times[n])
        print(f"  --threads {n}: median {med:.1f} s ({runs_s})  {med / base:.2f}x of {counts[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
