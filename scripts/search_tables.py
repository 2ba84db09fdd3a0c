"""Tables of every agent on the search track (synthetic-search-8x8-v3, world v2, B = 14).

Writes, into ``--out`` (default ``docs/results``):

* ``search_tables.md``: agents x bins of C with the pooled SR, 95 % area-bootstrap intervals,
  the exact random-walk and blind references and the normalized score ``(SR - blind) / (1 -
  blind)`` with its interval; the GOMAA-Geo ablations; text vs aerial goals; and the checks of
  the search-track issue (every baseline above the blind optimum, GOMAA-Geo's normalized score
  against the best baseline's and its masked-goal ablation's, text against aerial);
* ``search_tables.json``: the same numbers;
* ``search_tables.png``: SR per bin of C for every agent, the references dashed.

Every learned agent runs its checkpoint shipped for the search track
(``agl_bench/agents/checkpoints/search/``; ``bash scripts/train_search_track.sh`` trains them).
Usage::

    python scripts/search_tables.py
    python scripts/search_tables.py --trials 5 --out /tmp/tables
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from agl_bench.score.tables import interval

MAIN = ["random", "blind", "ppo", "airloc", "dit", "gomaa", "oracle"]
ABLATIONS = ["gomaa", "mask-gomaa", "gomaa-goalblind", "llm-geo", "gomaa-sparse", "gomaa-nohistory"]
BASELINES = ["ppo", "airloc", "dit"]
MANIFEST = "synthetic-search-8x8-v3"


def run(agent: str, manifest: Any, trials: int, **kw: Any) -> dict[str, Any] | None:
    """The metrics and references of ``agent`` on the test split, or None when it cannot run."""
    from agl_bench.agents import make_agent
    from agl_bench.core.errors import AglError
    from agl_bench.run.runner import run_agent

    try:
        built = make_agent(agent)
        t0 = time.perf_counter()
        n_trials = trials if built.stochastic else 1  # identical trials would narrow intervals
        doc = run_agent(built, manifest, split="test", budget=14, trials=n_trials, salt="", **kw)
    except (AglError, OSError) as exc:
        print(f"  {agent}: n/a ({exc})", file=sys.stderr)
        return None
    out = dict(doc["metrics"])
    out["reference"] = {k: v for k, v in doc["reference"].items() if k != "note"}
    out["seconds"] = round(time.perf_counter() - t0, 2)
    out["trials_run"] = doc["protocol"]["trials"]
    print(f"  {agent} {kw}: SR {out['sr']:.4f} ({out['seconds']} s)", file=sys.stderr)
    return out


def agents_table(results: dict[str, Any], bins: list[str], label: str, refs: Any) -> str:
    from agl_bench.score.tables import table

    rows: list[list[str]] = []
    if refs is not None:
        rows.append(
            ["random walk (exact)"]
            + [f"{refs['random_walk_sr_bins'][b]:.3f}" for b in bins]
            + [f"{refs['random_walk_sr_pooled']:.3f}", ""]
        )
        kind = "exact" if refs.get("blind_exact") else "lower bound"
        rows.append(
            [f"blind optimum ({kind})"]
            + [f"{refs['blind_sr_bins'][b]:.3f}" for b in bins]
            + [f"{refs['blind_sr_pooled']:.3f}", ""]
        )
        rows.append(
            ["blind, each bin's own optimum (upper bound per bin)"]
            + [f"{refs['blind_sr_bin_optimum'][b]:.3f}" for b in bins]
            + ["", ""]
        )
        rows.append(
            ["blind optimum (these episodes; per bin: upper bound)"]
            + [f"{refs['blind_sr_evaluated_bins'][b]:.3f}" for b in bins]
            + [f"{refs['blind_sr_evaluated_pooled']:.3f}", ""]
        )
    for name, m in results.items():
        if m is None:
            rows.append([name, *(["n/a"] * (len(bins) + 2))])
            continue
        per = m["per_bin"]
        cells = [interval(per[b]["sr"], per[b]["ci_low"], per[b]["ci_high"], 2) for b in bins]
        rows.append(
            [
                name,
                *cells,
                interval(m["sr"], m["sr_ci_low"], m["sr_ci_high"]),
                interval(
                    m.get("normalized"), m.get("normalized_ci_low"), m.get("normalized_ci_high")
                ),
            ]
        )
    headers = [label, *(f"C {b}" for b in bins), "SR (pooled)", "normalized"]
    return table(headers, rows)


def checks(main: dict[str, Any], abl: dict[str, Any], modal: dict[str, Any]) -> list[str]:
    """The search-track issue's goals, recomputed from the numbers."""
    lines = []
    for a in [*BASELINES, "gomaa"]:
        m = main.get(a)
        if m is None:
            lines.append(f"- {a}: n/a")
            continue
        lo = m["normalized_ci_low"]
        verdict = "above the blind optimum (intervals apart)" if lo > 0 else "NOT above it"
        lines.append(
            f"- {a}: normalized {interval(m['normalized'], lo, m['normalized_ci_high'])}: {verdict}"
        )
    g = main.get("gomaa")
    base = {a: main[a] for a in BASELINES if main.get(a)}
    if g and base:
        best = max(base, key=lambda a: base[a]["normalized"])
        b = base[best]["normalized"]
        if b > 0:
            ratio = g["normalized"] / b
            times = f"{ratio:.2f}x"
            goal = "met" if ratio >= 1.5 else "missed"
        else:  # no ratio of scores at or below the blind reference means anything
            times, goal = "no ratio (the baseline is not above blind)", "missed"
        lines.append(
            f"- GOMAA-Geo's normalized score {g['normalized']:.3f} vs the best baseline's "
            f"({best}) {b:.3f}: {times} (goal >= 1.5x): **{goal}**"
        )
    masked = abl.get("mask-gomaa")
    if g and masked:
        apart = g["normalized_ci_low"] > masked["normalized_ci_high"]
        lines.append(
            f"- GOMAA-Geo vs mask-gomaa (goal hidden at test time): normalized "
            f"{g['normalized']:.3f} vs {masked['normalized']:.3f}: "
            f"**{'intervals apart' if apart else 'OVERLAP'}**"
        )
    t, a = modal.get("text"), modal.get("aerial")
    if t and a:
        ratio = t["sr"] / a["sr"] if a["sr"] else 0.0
        goal = "met" if ratio >= 0.8 else "missed"
        lines.append(
            f"- text-goal SR {t['sr']:.3f} vs aerial {a['sr']:.3f}: {ratio:.2f}x (goal >= 0.8x): "
            f"**{goal}**"
        )
    return lines


def plot(path: Path, results: dict[str, Any], bins: list[str], refs: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=150)
    x = list(range(len(bins)))
    ax.plot(x, [refs["blind_sr_bins"][b] for b in bins], "k--", label="blind optimum (exact)")
    ax.plot(x, [refs["random_walk_sr_bins"][b] for b in bins], "k:", label="random walk (exact)")
    for name, m in results.items():
        if m is None or name in ("blind", "random"):
            continue
        ys = [m["per_bin"][b]["sr"] for b in bins]
        lo = [m["per_bin"][b]["sr"] - m["per_bin"][b]["ci_low"] for b in bins]
        hi = [m["per_bin"][b]["ci_high"] - m["per_bin"][b]["sr"] for b in bins]
        style = "--" if name == "oracle" else "-"
        ax.errorbar(
            x, ys, yerr=[lo, hi], fmt="o" + style, capsize=3, label=f"{name} ({m['sr']:.3f})"
        )
    ax.set_xticks(x, [f"C {b}" for b in bins])
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("success ratio (95 % CI)")
    ax.set_title("search track: synthetic-search-8x8-v3 test, B = 14")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from agl_bench.data.datasets import resolve_manifest

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="docs/results", help="output folder")
    parser.add_argument("--trials", type=int, default=5, help="trials of stochastic agents")
    parser.add_argument("--manifest", default=MANIFEST, help="a search-track manifest")
    args = parser.parse_args(argv)
    out = Path(args.out)
    manifest = resolve_manifest(args.manifest)
    t0 = time.perf_counter()
    print("main table", file=sys.stderr)
    main_r = {a: run(a, manifest, args.trials) for a in MAIN}
    print("ablations", file=sys.stderr)
    abl = {a: (main_r[a] if a in main_r else run(a, manifest, args.trials)) for a in ABLATIONS}
    print("goal modalities", file=sys.stderr)
    modal = {
        "aerial": main_r["gomaa"],
        "text": run("gomaa", manifest, args.trials, modality="text"),
    }
    refs = next(m["reference"] for m in main_r.values() if m is not None)
    bins = list(refs["bins"])
    md = [
        "# The search track: every agent on synthetic-search-8x8-v3",
        "",
        f"Manifest `{manifest.id}` (sha256 `{manifest.sha256[:12]}`, world v2), test split "
        f"({len(manifest.areas('test'))} areas, {manifest.splits['test'].n_episodes:,} episodes, "
        f"goals uniform over the area, {manifest.design} design), B = 14, {args.trials} trials for "
        "stochastic agents, 1 for deterministic ones. Cells: SR pooled within each bin of C with "
        "its 95 % area-cluster bootstrap interval; SR (pooled) over every episode; normalized = "
        "(SR - blind) / (1 - blind) against the larger of the exact blind optimum (14 / 63) and "
        "the blind optimum on these very test episodes (what a blind agent that learnt the "
        "public test list reaches); per bin against the larger of the bin's own two optima, each "
        "an upper bound per bin. Checkpoints: "
        "`agl_bench/agents/checkpoints/search/`. Made by `python scripts/search_tables.py`.",
        "",
        "## Agents",
        "",
        agents_table(main_r, bins, "agent", refs),
        "",
        "## GOMAA-Geo ablations",
        "",
        agents_table(abl, bins, "variant", None),
        "",
        "## Goal modality (zero-shot: trained with aerial goals only)",
        "",
        agents_table(modal, bins, "goal", None),
        "",
        "## The search-track goals",
        "",
        *checks(main_r, abl, modal),
        "",
        f"Total time: {time.perf_counter() - t0:.0f} s.",
        "",
    ]
    out.mkdir(parents=True, exist_ok=True)
    (out / "search_tables.md").write_text("\n".join(md), encoding="utf-8")
    doc = {
        "manifest": manifest.id,
        "manifest_sha256": manifest.sha256,
        "trials": args.trials,
        "main": main_r,
        "ablations": abl,
        "modalities": modal,
    }
    (out / "search_tables.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    plot(out / "search_tables.png", main_r, bins, refs)
    print("\n".join(md))
    print(f"wrote {out}/search_tables.md, .json and .png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
