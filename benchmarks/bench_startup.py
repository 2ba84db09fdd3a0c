"""Where a learned-agent run spends its time before the first step, and the evaluation itself.

Starts a fresh Python process per round that does what ``agl-bench run --agent AGENT`` does
(import the command line, build the agent, resolve the manifest, evaluate, score, write the
results file) and stamps the wall clock at each phase; the first ``act_batch`` call is the
"first step". The overhead before the first step is the time from launching the process to that
call; the evaluation is the time from the first step to the end of ``evaluate``. The median over
rounds is reported, all on the same machine in one run. Usage::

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
import agl_bench.cli  # noqa: F401
stamps["cli_imported"] = time.time()
from agl_bench.agents import make_agent
agent = make_agent(sys.argv[1])
stamps["agent_built"] = time.time()
from agl_bench.datasets import resolve_manifest
manifest = resolve_manifest(None, quiet=True)
stamps["manifest_resolved"] = time.time()
inner = agent.act_batch
def act_batch(batch):
    stamps.setdefault("first_step", time.time())
    return inner(batch)
agent.act_batch = act_batch
import agl_bench.evaluate as ev
real = ev.evaluate
def timed(*a, **k):
    stamps["evaluate_called"] = time.time()
    out = real(*a, **k)
    stamps["evaluate_done"] = time.time()
    return out
import agl_bench.runner as runner
runner.evaluate = timed
from agl_bench.results import write_results
doc = runner.run_agent(agent, manifest, split="test", trials=int(sys.argv[3]))
stamps["scored"] = time.time()
write_results(sys.argv[2], doc)
stamps["written"] = time.time()
stamps["records"] = len(doc["episodes"])
print(json.dumps(stamps))
"""


def one_round(agent: str, trials: int) -> dict[str, float]:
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
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    return {
        "python start": s["python_started"] - launched,
        "import agl_bench.cli": s["cli_imported"] - s["python_started"],
        "build the agent (imports, weights)": s["agent_built"] - s["cli_imported"],
        "resolve the manifest": s["manifest_resolved"] - s["agent_built"],
        "run_agent until evaluate": s["evaluate_called"] - s["manifest_resolved"],
        "evaluate until the first step": s["first_step"] - s["evaluate_called"],
        "OVERHEAD before the first step": s["first_step"] - launched,
        "EVALUATION (first step to end)": s["evaluate_done"] - s["first_step"],
        "score and references": s["scored"] - s["evaluate_done"],
        "write the results file": s["written"] - s["scored"],
        "exit": ended - s["written"],
        "total": ended - launched,
        "records": float(s["records"]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", default="gomaa")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--trials", type=int, default=5, help="trials (default 5, as `run`)")
    parser.add_argument("--json", help="also write the medians here")
    args = parser.parse_args(argv)
    rounds = [one_round(args.agent, args.trials) for _ in range(args.rounds)]
    median = {k: statistics.median(r[k] for r in rounds) for k in rounds[0]}
    n = int(median.pop("records"))
    print(f"agent {args.agent}, default manifest, test split, {n} records, {args.rounds} rounds")
    print("| phase | median s |\n|---|---|")
    for key, value in median.items():
        print(f"| {key} | {value:.3f} |")
    ratio = median["OVERHEAD before the first step"] / median["EVALUATION (first step to end)"]
    print(f"overhead / evaluation: {ratio:.2f}x")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({"agent": args.agent, "records": n, "median_s": median}, handle, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
