"""Paper-style tables of GOMAA-Geo and the baselines on the synthetic world (one command).

Writes, into ``--out`` (default ``docs/results``):

* ``paper_tables.md``: agents x C (5 x 5, B = 10, test split, 5 trials) with 95 % area-cluster
  bootstrap intervals, beside the exact random-walk and blind references, with the normalized
  score ``(SR - blind) / (1 - blind)`` and its interval; the ablations; text vs aerial goals; the
  budget sweep for C = 5 and 6; the 10 x 10 grid (B = 20, C in 12..16) with the 5 x 5 models;
  and which comparisons the intervals support;
* ``paper_tables.json``: the same numbers;
* ``paper_tables.png``: SR per C for every agent (5 x 5) and on 10 x 10.

Usage::

    python scripts/paper_tables.py                     # everything, shipped checkpoints
    python scripts/paper_tables.py --skip-10x10 --trials 5 --out /tmp/tables

An agent whose checkpoint is missing is reported as "n/a" and the rest still runs. These are
numbers on the synthetic world, not on the paper's datasets.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

MAIN = ["random", "blind", "ppo", "airloc", "dit", "gomaa", "oracle"]
ABLATIONS = [
    "gomaa",
    "mask-gomaa",
    "gomaa-goalblind",
    "llm-geo",
    "gomaa-sparse",
    "gomaa-nohistory",
]
SWEEP_AGENTS = ["random", "blind", "ppo", "dit", "gomaa"]
#: DiT's position embedding is fixed to the 5 x 5 training budget, so it has no 10 x 10 row.
GRID10_AGENTS = ["random", "blind", "gomaa"]
BASELINES = ["ppo", "airloc", "dit"]


def run(agent: str, manifest: Any, trials: int, **kw: Any) -> dict[str, Any] | None:
    """Scored metrics of ``agent`` on the test split, or None when it cannot be run."""
    from agl_bench.agents import make_agent
    from agl_bench.core.errors import AglError
    from agl_bench.run.evaluate import evaluate
    from agl_bench.score.reference import distinct_episodes, reference_section, score_blind
    from agl_bench.score.scoring import score

    try:
        built = make_agent(agent)
        t0 = time.perf_counter()
        # Deterministic agents run once: identical trials would narrow the interval falsely.
        n_trials = trials if built.stochastic else 1
        # The public salt: a table anyone can re-make record for record (tests check it).
        result = evaluate(built, manifest, split="test", trials=n_trials, salt="", **kw)
    except (AglError, OSError) as exc:
        print(f"  {agent}: n/a ({exc})", file=sys.stderr)
        return None
    except Exception as exc:  # an agent's own bug must not lose the other tables
        print(f"  {agent} {kw}: n/a, the agent failed: {exc!r}", file=sys.stderr)
        return None
    distances = kw.get("distances") or manifest.distances
    budget = kw.get("budget", 10)
    # As `agl-bench run` scores: against the larger of the exact blind optimum and the blind
    # optimum on the evaluated episodes (docs/protocol.md, "On the evaluated episodes").
    reference = reference_section(
        manifest.grid, budget, tuple(distances), distinct_episodes(result.records)
    )
    metrics = score(result.records, distances, **score_blind(reference))
    for key in ("blind_sr", "blind_sr_mean", "blind_sr_evaluated", "blind_sr_evaluated_mean"):
        metrics[key] = reference[key]
    metrics["seconds"] = round(time.perf_counter() - t0, 2)
    metrics["trials_run"] = result.trials
    print(f"  {agent} {kw}: SR {metrics['sr']:.4f} ({metrics['seconds']} s)", file=sys.stderr)
    return metrics


def cell(m: dict[str, Any] | None, c: int) -> str:
    if m is None:
        return "n/a"
    d = m["per_distance"][str(c)]
    return f"{d['sr']:.3f} [{d['ci_low']:.2f}, {d['ci_high']:.2f}]"


def overall(m: dict[str, Any] | None) -> str:
    if m is None:
        return "n/a"
    return f"{m['sr']:.3f} [{m['sr_ci_low']:.3f}, {m['sr_ci_high']:.3f}]"


def norm_cell(m: dict[str, Any] | None) -> str:
    if m is None or m.get("normalized") is None:
        return "-"

    from agl_bench.score.tables import interval

    return interval(m["normalized"], m["normalized_ci_low"], m["normalized_ci_high"])


def reference_rows(
    distances: list[int], budget: int, grid: Any, results: dict[str, Any] | None = None
) -> list[list[str]]:
    """The exact random walk, the exact blind optimum and (from ``results``, whose agents all
    ran the same episodes) the blind optimum on the evaluated episodes, as table rows."""
    from agl_bench.score.reference import blind_reference, random_walk_sr

    rw = random_walk_sr(grid, budget, tuple(distances))
    bl = blind_reference(grid, budget, tuple(distances))
    label = "blind optimum (exact)" if bl.exact else "blind (proven lower bound)"
    return [
        [
            "random walk (exact)",
            *(f"{rw[c]:.3f}" for c in distances),
            f"{sum(rw.values()) / len(rw):.3f}",
            "",
        ],
        [label, *(f"{bl.sr[c]:.3f}" for c in distances), f"{bl.mean:.3f}", ""],
        *_evaluated_row(distances, results),
    ]


def _evaluated_row(distances: list[int], results: dict[str, Any] | None) -> list[list[str]]:
    """The blind optimum on these test episodes, the row normalized scores are measured from."""
    m = next((m for m in (results or {}).values() if m and "blind_sr_evaluated" in m), None)
    if m is None:
        return []
    ev = m["blind_sr_evaluated"]
    return [
        [
            "blind optimum (these episodes)",
            *(f"{ev[str(c)]:.3f}" for c in distances),
            f"{m['blind_sr_evaluated_mean']:.3f}",
            "",
        ]
    ]


def agents_table(
    results: dict[str, Any], distances: list[int], label: str = "agent", refs: Any = None
) -> str:
    from agl_bench.score.tables import table

    headers = [label, *(f"C={c}" for c in distances), "SR (mean of C)", "normalized"]
    rows = [
        [a, *(cell(m, c) for c in distances), overall(m), norm_cell(m)] for a, m in results.items()
    ]
    return table(headers, [*(refs or []), *rows])


def claims(main: dict[str, Any], abl: dict[str, Any], modal: dict[str, Any]) -> list[str]:
    """What the intervals support, recomputed: each agent against the blind reference (the larger
    of the exact optimum and the optimum on these episodes), GOMAA-Geo
    against the best baseline and its ablations, text against aerial goals."""
    lines = []
    for a, m in main.items():
        if m is None or a in ("random", "blind", "oracle") or m.get("normalized") is None:
            continue
        lo, hi = m["normalized_ci_low"], m["normalized_ci_high"]
        verdict = (
            "above the blind reference"
            if lo > 0
            else "BELOW the blind reference"
            if hi < 0
            else "not separable from the blind reference"
        )
        lines.append(
            f"- {a}: normalized {m['normalized']:.3f} [{lo:.3f}, {m['normalized_ci_high']:.3f}]: "
            f"{verdict}"
        )
    g = main.get("gomaa")
    base = {a: main[a] for a in BASELINES if main.get(a)}
    if g and base:
        best = max(base, key=lambda a: base[a]["sr"])
        b = base[best]
        apart = g["sr_ci_low"] > b["sr_ci_high"]
        lines.append(
            f"- GOMAA-Geo mean SR {g['sr']:.3f} [{g['sr_ci_low']:.3f}, {g['sr_ci_high']:.3f}] vs "
            f"best baseline {best} {b['sr']:.3f} [{b['sr_ci_low']:.3f}, {b['sr_ci_high']:.3f}]: "
            f"{'intervals apart' if apart else 'intervals OVERLAP'}"
        )
    for other in ("mask-gomaa", "gomaa-goalblind", "llm-geo", "gomaa-sparse", "gomaa-nohistory"):
        o = abl.get(other)
        if g and o:
            apart = g["sr_ci_low"] > o["sr_ci_high"]
            lines.append(
                f"- GOMAA-Geo vs {other}: mean SR {g['sr']:.3f} vs {o['sr']:.3f}: "
                f"{'intervals apart' if apart else 'intervals OVERLAP'}"
            )
    t, a = modal.get("text"), modal.get("aerial")
    if t and a:
        ratio = t["sr"] / a["sr"] if a["sr"] else 0.0
        lines.append(f"- text-goal SR {t['sr']:.3f} vs aerial {a['sr']:.3f}: {ratio:.2f}x")
    return lines


def plot(path: Path, panels: list[tuple[str, dict[str, Any], list[int]]]) -> None:
    """A small line chart per panel (SR per C), drawn with Pillow."""
    from PIL import Image, ImageDraw

    colours = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
    ]
    w, h, pad = 420, 320, 50
    img = Image.new("RGB", (w * len(panels), h + 110), "white")
    draw = ImageDraw.Draw(img)
    for p, (title, results, distances) in enumerate(panels):
        x0 = p * w
        draw.text((x0 + pad, 10), title, fill="black")
        left, top, right, bottom = x0 + pad, 30, x0 + w - 20, h - 20
        draw.rectangle([left, top, right, bottom], outline="black")
        for k in range(6):
            y = bottom - (bottom - top) * k / 5
            draw.line([left - 4, y, left, y], fill="black")
            draw.text((left - 32, y - 6), f"{k / 5:.1f}", fill="black")

        def xy(i: int, v: float, box: tuple[float, ...] = (left, top, right, bottom)) -> Any:
            x = box[0] + (box[2] - box[0]) * (i + 0.5) / len(distances)  # noqa: B023
            return x, box[3] - (box[3] - box[1]) * v

        for i, c in enumerate(distances):
            draw.text((xy(i, 0)[0] - 12, bottom + 4), f"C={c}", fill="black")
        for j, (agent, m) in enumerate(results.items()):
            if m is None:
                continue
            colour = colours[j % len(colours)]
            pts = [xy(i, m["per_distance"][str(c)]["sr"]) for i, c in enumerate(distances)]
            draw.line(pts, fill=colour, width=2)
            for x, y in pts:
                draw.ellipse([x - 3, y - 3, x + 3, y + 3], fill=colour)
            draw.text((x0 + pad + (j % 3) * 120, h + 10 + (j // 3) * 16), agent, fill=colour)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)


def main(argv: list[str] | None = None) -> int:
    from agl_bench.core.protocol import Grid
    from agl_bench.data.datasets import resolve_manifest

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="docs/results", help="output folder")
    parser.add_argument("--trials", type=int, default=5, help="trials of stochastic agents")
    parser.add_argument("--skip-10x10", action="store_true", help="leave out the 10 x 10 table")
    parser.add_argument("--skip-sweep", action="store_true", help="leave out the budget sweep")
    parser.add_argument(
        "--main-only", action="store_true", help="only the agents x C table (what the tests check)"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    m5 = resolve_manifest(None, Grid.square(5))
    t0 = time.perf_counter()
    doc: dict[str, Any] = {"manifest": m5.id, "manifest_sha256": m5.sha256, "trials": args.trials}

    print("main table (5x5, B=10)", file=sys.stderr)
    main_r = {a: run(a, m5, args.trials) for a in MAIN}
    if args.main_only:
        args.skip_sweep = args.skip_10x10 = True
        abl: dict[str, Any] = {}
        modal: dict[str, Any] = {}
    else:
        print("ablations", file=sys.stderr)
        abl = {a: (main_r[a] if a in main_r else run(a, m5, args.trials)) for a in ABLATIONS}
        print("goal modalities", file=sys.stderr)
        text = run("gomaa", m5, args.trials, modality="text")
        modal = {"aerial": main_r["gomaa"], "text": text}
    sweep: dict[str, Any] = {}
    if not args.skip_sweep:
        print("budget sweep", file=sys.stderr)
        for c in (5, 6):
            for b in range(c, c + 9, 2):
                for a in SWEEP_AGENTS:
                    sweep[f"{a}|{c}|{b}"] = run(a, m5, args.trials, distances=[c], budget=b)
    grid10: dict[str, Any] = {}
    if not args.skip_10x10:
        print("10x10 (B=20) with the 5x5 models", file=sys.stderr)
        m10 = resolve_manifest(None, Grid.square(10))
        grid10 = {a: run(a, m10, args.trials, budget=20) for a in GRID10_AGENTS}
        d10 = list(m10.distances)
    doc.update(main=main_r, ablations=abl, modalities=modal, sweep=sweep, grid10=grid10)

    d5 = list(m5.distances)
    md = [
        "# GOMAA-Geo and baselines on the synthetic world",
        "",
        f"Manifest `{m5.id}` (sha256 `{m5.sha256[:12]}`), test split, {args.trials} trials for "
        "stochastic agents (seeds 0..T-1), 1 for deterministic ones. Cells: SR pooled over trials "
        f"with its 95 % area-cluster bootstrap interval ({len(m5.areas('test'))} test areas, "
        f"{m5.splits['test'].n_episodes:,} episodes from the manifest's {m5.design} design; "
        "trials kept inside their "
        "area; docs/protocol.md, Intervals). Beside them: the exact random walk and the exact "
        "blind optimum (the best agent that never looks) and the blind optimum on these very "
        "test episodes (the best open-loop paths for exactly these start-goal pairs, what a "
        "blind agent that learnt the public test list reaches). normalized = (mean SR - "
        "blind) / (1 - blind), the normalized mean, against the larger of the two. "
        "These are numbers on the synthetic world, **not** on the paper's datasets. Made by "
        "`python scripts/paper_tables.py`.",
        "",
        "## Agents x C (5 x 5, B = 10, aerial goals)",
        "",
        agents_table(main_r, d5, refs=reference_rows(d5, 10, m5.grid, main_r)),
        "",
    ]
    if abl:
        md += ["## Ablations", "", agents_table(abl, d5, "variant"), ""]
    if modal:
        md += [
            "## Goal modality (zero-shot: trained with aerial goals only)",
            "",
            agents_table(modal, d5, "goal"),
            "",
        ]
    if sweep:
        from agl_bench.score.tables import table

        md += ["## Budget sweep", ""]
        for c in (5, 6):
            budgets = list(range(c, c + 9, 2))
            from agl_bench.score.reference import blind_sr, random_walk_sr

            rows = [
                ["random walk (exact)"]
                + [f"{random_walk_sr(m5.grid, b, (c,))[c]:.3f}" for b in budgets],
                ["blind optimum (exact)"]
                + [f"{blind_sr(m5.grid, b, (c,))[c]:.3f}" for b in budgets],
            ]
            rows += [[a, *(cell(sweep[f"{a}|{c}|{b}"], c) for b in budgets)] for a in SWEEP_AGENTS]
            md += [
                f"C = {c} (every episode at this C: the blind optimum knows C, so it is high)",
                "",
                table(["agent", *(f"B={b}" for b in budgets)], rows),
                "",
            ]
    if grid10:
        md += [
            "## 10 x 10 grid (B = 20), models trained on 5 x 5",
            "",
            agents_table(grid10, d10, refs=reference_rows(d10, 20, m10.grid, grid10)),
            "",
        ]
    md += ["## What the intervals support", "", *claims(main_r, abl, modal), ""]
    md += [f"Total time: {time.perf_counter() - t0:.0f} s.", ""]
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper_tables.md").write_text("\n".join(md), encoding="utf-8")
    (out / "paper_tables.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    panels = [("5x5, B=10: agents", main_r, d5)]
    if abl:
        panels.append(("5x5: ablations", abl, d5))
    if grid10:
        panels.append(("10x10, B=20 (5x5 models)", grid10, list(range(12, 17))))
    plot(out / "paper_tables.png", panels)
    print("\n".join(md))
    print(f"wrote {out}/paper_tables.md, .json and .png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
