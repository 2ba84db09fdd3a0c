"""The baselines' results table: SR per C with Wilson 95 % intervals, beside Random and Oracle.

Runs every agent on the test split of a manifest (default: the synthetic world), 5 trials (seeds
0..4) for stochastic agents and 1 for deterministic ones (their trials would be identical), and
writes a Markdown table, one results file per agent, and optionally a PNG::

    python scripts/baseline_table.py --out docs/baselines-table.md --results-dir results/baselines

Each learned agent uses its shipped checkpoint unless ``--checkpoint AGENT=DIR`` is given. The
last column says whether the agent's interval lies above Random's at every C (non-overlapping).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

AGENTS = ("random", "oracle", "ppo", "airloc", "dit")


def _cell(m: dict[str, Any]) -> str:
    return f"{m['sr']:.3f} [{m['ci_low']:.3f}, {m['ci_high']:.3f}]"


def markdown(docs: dict[str, dict[str, Any]]) -> str:
    distances = [str(d) for d in next(iter(docs.values()))["protocol"]["distances"]]
    random = docs.get("random")
    head = ["agent", "trials", *(f"C={c}" for c in distances), "SR (mean of C)", "above Random"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, doc in docs.items():
        per = doc["metrics"]["per_distance"]
        above = "-"
        if random is not None and name != "random":
            rp = random["metrics"]["per_distance"]
            ok = [per[c]["ci_low"] > rp[c]["ci_high"] for c in distances]
            above = (
                "yes, every C"
                if all(ok)
                else "no: C="
                + ",".join(c for c, good in zip(distances, ok, strict=True) if not good)
            )
        label = name + (" (privileged)" if doc["agent"]["privileged"] else "")
        trials = doc["metrics"].get("trials") or []
        srs = [t["sr"] for t in trials]
        spread = ""
        if len(srs) > 1:
            mean = sum(srs) / len(srs)
            std = (sum((s - mean) ** 2 for s in srs) / (len(srs) - 1)) ** 0.5
            spread = f" (trials {mean:.3f} ± {std:.3f})"
        row = [
            label,
            str(doc["protocol"]["trials"]),
            *(_cell(per[c]) for c in distances),
            f"{doc['metrics']['sr']:.3f}{spread}",
            above,
        ]
        lines.append("| " + " | ".join(row) + " |")
    first = next(iter(docs.values()))
    n = first["metrics"]["per_distance"][distances[0]]["n"] // max(1, first["protocol"]["trials"])
    note = (
        f"\n{first['dataset']['manifest_id']} {first['dataset']['split']} split, "
        f"{n} episodes per C and trial, budget B={first['protocol']['budget']}, aerial goals. "
        "SR pooled over trials with Wilson 95 % intervals; SR (mean of C) with the mean ± sd over "
        "trials."
    )
    return "\n".join(lines) + "\n" + note + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manifest", default=None, help="manifest (default: synthetic 5x5)")
    parser.add_argument("--split", default="test", help="split (default test)")
    parser.add_argument("--agents", default=",".join(AGENTS), help="comma-separated agents")
    parser.add_argument("--trials", type=int, default=5, help="trials of stochastic agents (5)")
    parser.add_argument("--checkpoint", action="append", default=[], help="AGENT=DIR")
    parser.add_argument("--out", default=None, help="Markdown file to write")
    parser.add_argument("--results-dir", default=None, help="folder for one results JSON each")
    parser.add_argument("--png", default=None, help="SR-per-C plot to write")
    args = parser.parse_args(argv)

    from agl_bench.agents import make_agent
    from agl_bench.datasets import resolve_manifest
    from agl_bench.results import write_results
    from agl_bench.runner import run_agent

    manifest = resolve_manifest(args.manifest)
    checkpoints = dict(item.split("=", 1) for item in args.checkpoint)
    docs: dict[str, dict[str, Any]] = {}
    for name in args.agents.split(","):
        kwargs = {"checkpoint": checkpoints[name]} if name in checkpoints else {}
        agent = make_agent(name, **kwargs)
        trials = args.trials if agent.stochastic else 1
        print(f"running {name} ({trials} trial(s))...", file=sys.stderr)
        docs[name] = run_agent(agent, manifest, split=args.split, trials=trials, seed=0)
        if args.results_dir:
            Path(args.results_dir).mkdir(parents=True, exist_ok=True)
            write_results(Path(args.results_dir) / f"{name}.json", docs[name])
    text = markdown(docs)
    print(text)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    if args.png:
        from agl_bench.render import plot_sr

        ref = docs[next(iter(docs))]["reference"]["random_walk_sr"]
        plot_sr(args.png, list(docs.values()), ref)
    return 0


if __name__ == "__main__":
    sys.exit(main())
