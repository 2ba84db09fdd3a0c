"""How long ``agl-bench`` takes to exit after its work is done: the quick exit against the
interpreter's full teardown, side by side.

Each round runs ``agl-bench run --agent AGENT --quiet --force`` twice in fresh processes, once with
the quick exit (the default: ``atexit`` handlers, a flush, then the process ends) and once with
``AGL_BENCH_FULL_EXIT=1`` (the ordinary exit, which unloads every module), in an order that
alternates between rounds. Measured per run: the wall time from launch to exit, and the
**teardown**, from the moment the results file was written (its mtime) to the exit. Prints the
median of each over the rounds and the ratio full / quick. The data home must hold the agent's
world and embeddings already (run the same command once first), so that only the exit differs.

Usage::

    python benchmarks/bench_exit.py                      # gomaa, 5 rounds
    python benchmarks/bench_exit.py --agent belief --rounds 3 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one_run(agent: str, out: Path, full: bool) -> tuple[float, float]:
    """``(launch to exit, results written to exit)`` in seconds."""
    cli = shutil.which("agl-bench") or str(Path(sys.executable).with_name("agl-bench"))
    env = dict(os.environ)
    env.pop("AGL_BENCH_FULL_EXIT", None)
    if full:
        env["AGL_BENCH_FULL_EXIT"] = "1"
    start = time.time()
    done = subprocess.run(
        [cli, "run", "--agent", agent, "--quiet", "--force", "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    end = time.time()
    if done.returncode != 0:
        raise SystemExit(f"agl-bench run failed: {done.stderr[-2000:]}")
    return end - start, end - out.stat().st_mtime


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", default="gomaa")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args(argv)
    times: dict[str, list[tuple[float, float]]] = {"quick": [], "full": []}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "results.json"
        one_run(args.agent, out, False)  # warm-up: page cache, embeddings
        for r in range(args.rounds):
            order = ["quick", "full"] if r % 2 == 0 else ["full", "quick"]
            for name in order:
                times[name].append(one_run(args.agent, out, name == "full"))
                print(f"round {r + 1} {name}: {times[name][-1][0]:.2f} s", file=sys.stderr)
    summary = {}
    for name, runs in times.items():
        summary[name] = {
            "wall_s": statistics.median(w for w, _ in runs),
            "teardown_s": statistics.median(t for _, t in runs),
        }
    q, f = summary["quick"], summary["full"]
    print(f"agl-bench run --agent {args.agent}: median of {args.rounds} rounds")
    print("exit   launch to exit   results written to exit")
    for name in ("full", "quick"):
        wall, down = summary[name]["wall_s"], summary[name]["teardown_s"]
        print(f"{name:<6} {wall:>12.2f} s   {down:>20.2f} s")
    print(f"full / quick: {f['wall_s'] / q['wall_s']:.2f}x wall, teardown "
          f"{f['teardown_s'] - q['teardown_s']:.2f} s shorter")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps({"agent": args.agent, **summary}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
