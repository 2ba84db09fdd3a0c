"""Where a learned-agent run spends its time before the first step, and the evaluation itself.

Starts a fresh Python process per round that does what ``agl-bench run --agent AGENT`` does
(import the command line, build the agent, resolve the manifest, evaluate, score, write the
results file) and stamps the wall clock and the process's CPU time (all its threads) at each
phase; the first ``act_batch`` call is the "first step". The overhead before the first step is
the time from launching the process to that call; the evaluation is the time from the first
step to the end of ``evaluate``. The median over rounds is reported, all on the same machine in
one run; on a shared machine the CPU time is the steadier of the two. Usage::

    python benchmarks/bench_startup.py                       # gomaa, test split, 5 trials
    python benchmarks/bench_startup.py --agent ppo --rounds 5 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, sys, time
stamps = {"python_started": time.time()}
cpu = {"python_started": time.process_time()}
def stamp(name):
    stamps[name] = time.time()
    cpu[name] = time.process_time()
import agl_bench.app.cli  # noqa: F401
stamp("cli_imported")
from agl_bench.agents import make_agent
agent = make_agent(sys.argv[1])
stamp("agent_built")
from agl_bench.data.datasets import resolve_manifest
manifest = resolve_manifest(None, quiet=True)
stamp("manifest_resolved")
inner = agent.act_batch
def act_batch(batch):
    if "first_step" not in stamps:
        stamp("first_step")
    return inner(batch)
agent.act_batch = act_batch
import agl_bench.run.evaluate as ev
real = ev.evaluate
def timed(*a, **k):
    stamp("evaluate_called")
    out = real(*a, **k)
    stamp("evaluate_done")
    return out
import agl_bench.run.runner as runner
runner.evaluate = timed
from agl_bench.score.results import write_results
doc = runner.run_agent(agent, manifest, split="test", trials=int(sys.argv[3]))
stamp("scored")
write_results(sys.argv[2], doc)
stamp("written")
stamps["records"] = len(doc["episodes"])
print(json.dumps({"wall": stamps, "cpu": cpu}))
"""


PHASES = (
    ("python start", None, "python_started"),
    ("import agl_bench.app.cli", "python_started", "cli_imported"),
    ("build the agent (imports, weights)", "cli_imported", "agent_built"),
    ("resolve the manifest", "agent_built", "manifest_resolved"),
    ("run_agent until evaluate", "manifest_resolved", "evaluate_called"),
    ("evaluate until the first step", "evaluate_called", "first_step"),
    ("OVERHEAD before the first step", None, "first_step"),
    ("EVALUATION (first step to end)", "first_step", "evaluate_done"),
    ("score and references", "evaluate_done", "scored"),
    ("write the results file", "scored", "written"),
)


def one_round(agent: str, trials: int) -> dict[str, tuple[float, float]]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "results.json"
        launched = time.time()
        proc = subprocess.run(
            [sys.executable, "-c", CHILD, agent, str(out), str(trials)],
            capture_output=True,
            text=True,
            check=True,
            env=os.environ.copy(),
        )
        ended = time.time()
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    wall, cpu = doc["wall"], doc["cpu"]
    out = {}
    for name, start, end in PHASES:
        w0 = launched if start is None else wall[start]
        c0 = 0.0 if start is None else cpu[start]
        out[name] = (wall[end] - w0, cpu[end] - c0)
    out["total"] = (ended - launched, float("nan"))
    out["records"] = (float(wall["records"]), 0.0)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", default="gomaa")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--trials", type=int, default=5, help="trials (default 5, as `run`)")
    parser.add_argument("--json", help="also write the medians here")
    args = parser.parse_args(argv)
    rounds = [one_round(args.agent, args.trials) for _ in range(args.rounds)]
    wall = {k: statistics.median(r[k][0] for r in rounds) for k in rounds[0]}
    cpu = {k: statistics.median(r[k][1] for r in rounds) for k in rounds[0]}
    n = int(wall.pop("records"))
    cpu.pop("records")
    print(f"agent {args.agent}, default manifest, test split, {n} records, {args.rounds} rounds")
    print("| phase | median wall s | median CPU s |\n|---|---|---|")
    for key in wall:
        print(f"| {key} | {wall[key]:.3f} | {cpu[key]:.3f} |")
    over, ev = "OVERHEAD before the first step", "EVALUATION (first step to end)"
    print(
        f"overhead / evaluation: {wall[over] / wall[ev]:.2f}x wall, {cpu[over] / cpu[ev]:.2f}x CPU"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            doc = {"agent": args.agent, "records": n, "median_wall_s": wall, "median_cpu_s": cpu}
            json.dump(doc, handle, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
