"""The belief-search agents against GOMAA-Geo and the exact references, on both tracks.

Writes, into ``--out`` (default ``docs/results``):

* ``belief_tables.md``: per track (the search track, synthetic-search-8x8-v3, B = 14; the paper
  track, synthetic-5x5-v3, B = 10) a table of random, blind, GOMAA-Geo, ``belief`` and its three
  ablations, with SR per bin of C (search) or per C (paper), the overall SR and the normalized
  score ``(SR - blind) / (1 - blind)``, all with 95 % area-cluster bootstrap intervals; text goals
  against aerial ones (zero-shot: the likelihood is trained with aerial goals only); and the
  belief-search issue's checks, recomputed from these numbers;
* ``belief_tables.json``: the same numbers.

Every learned agent runs its shipped checkpoint (``agl_bench/agents/checkpoints/belief``,
``agl_bench/agents/checkpoints/search/belief``; ``bash scripts/train_belief.sh`` trains them).
GOMAA-Geo
runs 5 trials (it samples its actions); the belief agents are deterministic (1 trial). Usage::

    python scripts/belief_tables.py            # about 6 minutes on 2 CPU cores
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from agl_bench.score.tables import interval

AGENTS = [
    "random",
    "blind",
    "gomaa",
    "belief",
    "belief-noprior",
    "belief-nolikelihood",
    "belief-greedy",
]
TRACKS = {
    "search": ("synthetic-search-8x8-v3", 14),
    "paper": ("synthetic-5x5-v3", 10),
}


def other_goal_agent() -> Any:
    """The control: ``belief`` given another episode's goal (the next one of its chunk: mostly
    another cell of the same area). If its score held up, the gain would not come from the goal."""
    from agl_bench.agents.belief.agent import BeliefAgent

    class OtherGoal(BeliefAgent):
        def _begin(self, starts: Any, goals: Any) -> None:
            import numpy as np

            super()._begin(starts, None if goals is None else np.roll(goals, 1, axis=0))

    return OtherGoal()


def run(agent: Any, manifest: Any, budget: int, trials: int, **kw: Any) -> dict[str, Any]:
    from agl_bench.agents import make_agent
    from agl_bench.run.runner import run_agent

    built = make_agent(agent) if isinstance(agent, str) else agent
    n_trials = trials if built.stochastic else 1
    t0 = time.perf_counter()
    doc = run_agent(built, manifest, split="test", budget=budget, trials=n_trials, salt="", **kw)
    out = dict(doc["metrics"])
    out["reference"] = {k: v for k, v in doc["reference"].items() if k != "note"}
    out["seconds"] = round(time.perf_counter() - t0, 2)
    out["trials_run"] = doc["protocol"]["trials"]
    out["episodes_run"] = len(doc["episodes"])
    print(f"  {agent} {kw}: SR {out['sr']:.4f} ({out['seconds']} s)", file=sys.stderr)
    return out


def columns(m: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Headers and cells of the per-bin (search) or per-C (paper) part of a row."""
    part = m.get("per_bin") or m["per_distance"]
    names = list(part)
    cells = [interval(part[k]["sr"], part[k]["ci_low"], part[k]["ci_high"], 2) for k in names]
    return [f"C {k}" for k in names], cells


def track_table(results: dict[str, dict[str, Any]], pooled: bool) -> str:
    from agl_bench.score.tables import table

    first = next(iter(results.values()))
    heads, _ = columns(first)
    refs = first["reference"]
    rows: list[list[str]] = []
    if pooled:
        rw = [f"{refs['random_walk_sr_bins'][h[2:]]:.3f}" for h in heads]
        bl = [f"{refs['blind_sr_bins'][h[2:]]:.3f}" for h in heads]
        rows.append(["random walk (exact)", *rw, f"{refs['random_walk_sr_pooled']:.3f}", ""])
        rows.append(["blind optimum (exact)", *bl, f"{refs['blind_sr_pooled']:.4f}", ""])
        own = [f"{refs['blind_sr_bin_optimum'][h[2:]]:.3f}" for h in heads]
        rows.append(["blind, each bin's own optimum (upper bound per bin)", *own, "", ""])
        ev = [f"{refs['blind_sr_evaluated_bins'][h[2:]]:.3f}" for h in heads]
        pooled_ev = f"{refs['blind_sr_evaluated_pooled']:.4f}"
        rows.append(["blind optimum (these episodes; per bin: upper bound)", *ev, pooled_ev, ""])
    else:
        rw = [f"{refs['random_walk_sr'][h[2:]]:.3f}" for h in heads]
        bl = [f"{refs['blind_sr'][h[2:]]:.3f}" for h in heads]
        rw_mean = sum(refs["random_walk_sr"].values()) / len(refs["random_walk_sr"])
        rows.append(["random walk (exact)", *rw, f"{rw_mean:.3f}", ""])
        rows.append(["blind optimum (exact)", *bl, f"{refs['blind_sr_mean']:.4f}", ""])
        ev = [f"{refs['blind_sr_evaluated'][h[2:]]:.3f}" for h in heads]
        mean_ev = f"{refs['blind_sr_evaluated_mean']:.4f}"
        rows.append(["blind optimum (these episodes)", *ev, mean_ev, ""])
    for name, m in results.items():
        _, cells = columns(m)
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
    label = "SR (pooled)" if pooled else "SR (mean of C)"
    return table(["agent", *heads, label, "normalized"], rows)


def blind_value(m: dict[str, Any], pooled: bool) -> float:
    refs = m["reference"]
    return float(refs["blind_sr_pooled"] if pooled else refs["blind_sr_mean"])


def checks(tracks: dict[str, dict[str, Any]]) -> list[str]:
    """The belief-search issue's goals, from the numbers above."""
    lines = []
    for name, res in tracks.items():
        pooled = name == "search"
        nl = res["agents"]["belief-nolikelihood"]
        blind = blind_value(nl, pooled)
        inside = nl["sr_ci_low"] <= blind <= nl["sr_ci_high"]
        nl_sr = interval(nl["sr"], nl["sr_ci_low"], nl["sr_ci_high"])
        lines.append(
            f"- {name} track: belief-nolikelihood SR {nl_sr}"
            f" vs the exact blind optimum {blind:.4f}: **{'within' if inside else 'OUTSIDE'} its "
            f"interval**"
        )
        b, g = res["agents"]["belief"], res["agents"]["gomaa"]
        ratio = b["normalized"] / g["normalized"] if g["normalized"] > 0 else float("inf")
        apart = b["normalized_ci_low"] > g["normalized_ci_high"]
        if pooled:
            met = apart and (g["normalized"] <= 0 or ratio >= 1.2)
            b_n = interval(b["normalized"], b["normalized_ci_low"], b["normalized_ci_high"])
            g_n = interval(g["normalized"], g["normalized_ci_low"], g["normalized_ci_high"])
            lines.append(
                f"- search track: belief normalized {b_n} vs GOMAA-Geo {g_n}"
                f": {ratio:.1f}x, intervals {'apart' if apart else 'OVERLAP'} (goal >= 1.2x, "
                f"apart): **{'met' if met else 'missed'}**"
            )
        else:
            above = b["sr"] > g["sr"]
            lines.append(
                f"- paper track: belief SR {interval(b['sr'], b['sr_ci_low'], b['sr_ci_high'])} vs "
                f"GOMAA-Geo {interval(g['sr'], g['sr_ci_low'], g['sr_ci_high'])}: "
                f"**{'above' if above else 'NOT above'}** (intervals "
                f"{'apart' if b['sr_ci_low'] > g['sr_ci_high'] else 'overlap'})"
            )
        ctl = res.get("control_other_goal")
        if ctl is not None:
            gone = ctl["normalized_ci_low"] <= 0.0
            c_n = interval(ctl["normalized"], ctl["normalized_ci_low"], ctl["normalized_ci_high"])
            lines.append(
                f"- {name} track: control (another episode's goal): normalized {c_n}: the gain "
                f"**{'vanishes' if gone else 'REMAINS: it does not come from the goal'}**"
            )
        t = res.get("text")
        if t is not None:
            r_sr = t["sr"] / b["sr"]
            r_norm = t["normalized"] / b["normalized"] if b["normalized"] > 0 else float("nan")
            lines.append(
                f"- {name} track: text-goal SR {t['sr']:.3f} vs aerial {b['sr']:.3f}: {r_sr:.2f}x "
                f"(goal >= 0.8x): **{'met' if r_sr >= 0.8 else 'missed'}**; on the normalized "
                f"scale {t['normalized']:.3f} vs {b['normalized']:.3f}: {r_norm:.2f}x"
            )
    return lines


def main(argv: list[str] | None = None) -> int:
    from agl_bench.data.datasets import resolve_manifest

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="docs/results", help="output folder")
    parser.add_argument("--trials", type=int, default=5, help="trials of stochastic agents")
    parser.add_argument("--tracks", nargs="+", default=list(TRACKS), choices=list(TRACKS))
    args = parser.parse_args(argv)
    out = Path(args.out)
    t0 = time.perf_counter()
    tracks: dict[str, dict[str, Any]] = {}
    md = [
        "# Belief search against GOMAA-Geo",
        "",
        "Test splits; cells: SR with its 95 % area-cluster bootstrap interval (trials kept "
        "inside their area); normalized = (SR - blind) / (1 - blind) against the larger of the "
        "exact blind optimum and the blind optimum on these very test episodes (what a blind "
        "agent that learnt the public test list reaches; the overall value is the normalized "
        "mean or pooled SR). GOMAA-Geo: 5 trials; the belief agents and blind: deterministic, "
        "1 trial. "
        "Checkpoints: `agl_bench/agents/checkpoints/belief` (paper), "
        "`agl_bench/agents/checkpoints/search/belief` "
        "(search). Made by `python scripts/belief_tables.py`.",
        "",
    ]
    for name in args.tracks:
        mid, budget = TRACKS[name]
        manifest = resolve_manifest(mid)
        print(f"{name} track ({mid})", file=sys.stderr)
        agents = {a: run(a, manifest, budget, args.trials) for a in AGENTS}
        text = None
        if "text" in manifest.modalities:
            text = run("belief", manifest, budget, args.trials, modality="text")
        control = run(other_goal_agent(), manifest, budget, 1)
        tracks[name] = {
            "manifest": mid,
            "manifest_sha256": manifest.sha256,
            "budget": budget,
            "agents": agents,
            "text": text,
            "control_other_goal": control,
        }
        pooled = name == "search"
        md += [
            f"## The {name} track: `{mid}` (sha256 `{manifest.sha256[:12]}`), B = {budget}",
            "",
            track_table(agents, pooled),
            "",
        ]
        md += [
            "Control: `belief` given another episode's goal (the next episode of its chunk, "
            "mostly another cell of the same area). If the gain comes from the goal, it vanishes "
            "(see the checks below):",
            "",
            track_table({"belief": agents["belief"], "belief, another goal": control}, pooled),
            "",
        ]
        if text is not None:
            md += [
                "Goal modality (zero-shot: the likelihood was trained with aerial goals only):",
                "",
                track_table({"belief, aerial": agents["belief"], "belief, text": text}, pooled),
                "",
            ]
    md += ["## The belief-search goals", "", *checks(tracks), ""]
    md += [f"Total time: {time.perf_counter() - t0:.0f} s.", ""]
    out.mkdir(parents=True, exist_ok=True)
    (out / "belief_tables.md").write_text("\n".join(md), encoding="utf-8")
    doc = {"trials": args.trials, "tracks": tracks}
    (out / "belief_tables.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    print("\n".join(md))
    print(f"wrote {out}/belief_tables.md and .json", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
