"""Cross-dataset tables on built real manifests: every agent, shipped or trained, on each
manifest and goal modality, beside the exact random and blind references, with intervals.

The paper's cross-domain table trains on Masa and tests on xBD and MM-GAG with each goal
modality; this script measures that grid for any built manifests, on either track:

* rows: each agent of ``--agents`` with its shipped checkpoint (trained on the synthetic world
  of the manifest's track) and, for each ``--trained NAME=DIR``, with the checkpoint
  ``DIR/<agent>`` (trained by ``agl-bench train`` on a real manifest, e.g. Masa's train split)
  wherever its grid and track fit;
* columns: each manifest of ``--manifests`` and each goal modality it holds;
* cells: the track's SR (paper: mean over C; search: pooled) with its 95 % area-bootstrap
  interval and the normalized score ``(SR - blind) / (1 - blind)``; "n/a" with the reason when
  an agent cannot run there (an aerial-only encoder asked for text goals, a grid its checkpoint
  was not trained on).

Writes into ``--out``: ``real_tables.md`` (the summary matrix, then one full comparison table
per manifest and modality, per C or bin of C, with the references as rows), ``real_tables.json``
(every number) and one results file per cell under ``results/`` (``agl-bench show`` /
``submit`` read them). Deterministic agents run one trial (identical trials would narrow the
intervals), stochastic ones ``--trials``.

Usage::

    python scripts/real_tables.py --manifests masa-5x5-v3,xbd_disaster-5x5-v2,mmgag-5x5-v2
    python scripts/real_tables.py \\
        --manifests masa-search-8x8-v3,xbd_disaster-search-8x8-v2,mmgag-search-8x8-v2 \\
        --trained masa=runs/masa/checkpoints --out runs/tables
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

DEFAULT_AGENTS = "random,blind,ppo,airloc,dit,gomaa,belief"


def cell_label(manifest_id: str, modality: str) -> str:
    return f"{manifest_id} ({modality})"


def run_cell(
    agent: str, checkpoint: str | None, manifest: Any, modality: str, trials: int, out: Path
) -> tuple[dict[str, Any] | None, str]:
    """One agent on one manifest and modality: ``(results document, "")`` or ``(None, why)``."""
    from agl_bench.agents import make_agent
    from agl_bench.app.api import evaluate
    from agl_bench.core.errors import AglError

    args = {"checkpoint": checkpoint} if checkpoint else None
    try:
        stochastic = bool(make_agent(agent, **(args or {})).stochastic)
        results = evaluate(
            agent,
            manifest,
            split="test",
            modality=modality,
            trials=trials if stochastic else 1,
            agent_args=args,
            out=out,
        )
    except (AglError, OSError, ValueError) as exc:
        return None, str(exc).splitlines()[0][:300]
    return dict(results), ""


def summary_table(rows: list[str], columns: list[str], cells: dict[str, Any]) -> str:
    from agl_bench.score.tables import interval, table

    body = []
    for row in rows:
        line = [row]
        for col in columns:
            doc = cells.get(row, {}).get(col)
            if doc is None:
                line.append("-")
            elif isinstance(doc, str):
                line.append("n/a")
            else:
                m = doc["metrics"]
                sr = interval(m["sr"], m["sr_ci_low"], m["sr_ci_high"])
                norm = m.get("normalized")
                line.append(sr + ("" if norm is None else f", norm. {norm:+.3f}"))
        body.append(line)
    return table(["agent (checkpoint)", *columns], body)


def reference_rows(columns: list[str], refs: dict[str, dict[str, Any]]) -> str:
    from agl_bench.score.tables import table

    def value(ref: dict[str, Any], kind: str) -> str:
        pooled = ref.get(f"{kind}_pooled")
        if pooled is not None:
            return f"{pooled:.4f}"
        per_c = [v for v in (ref.get(kind) or {}).values()]
        return f"{sum(per_c) / len(per_c):.4f}" if per_c else "-"

    rows = [
        ["random walk (exact)", *(value(refs.get(c, {}), "random_walk_sr") for c in columns)],
        ["blind optimum (exact)", *(value(refs.get(c, {}), "blind_sr") for c in columns)],
    ]
    return table(["reference", *columns], rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--manifests", required=True, help="comma-separated built manifests (ids or folders)"
    )
    ap.add_argument("--agents", default=DEFAULT_AGENTS, help=f"agents (default {DEFAULT_AGENTS})")
    ap.add_argument(
        "--trained",
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="checkpoints trained on a real manifest: DIR/<agent> for each agent (repeatable)",
    )
    ap.add_argument("--no-shipped", action="store_true", help="leave out the shipped checkpoints")
    ap.add_argument("--trials", type=int, default=3, help="trials of stochastic agents (default 3)")
    ap.add_argument("--out", default="runs/real_tables", help="output folder")
    args = ap.parse_args(argv)

    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.score.compare import group_runs
    from agl_bench.score.tables import comparison_table

    out = Path(args.out).expanduser()
    (out / "results").mkdir(parents=True, exist_ok=True)
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    sources: list[tuple[str, str | None]] = [] if args.no_shipped else [("shipped", None)]
    for item in args.trained:
        name, _, folder = item.partition("=")
        if not name or not folder or not Path(folder).expanduser().is_dir():
            ap.error(f"--trained {item!r}: give NAME=DIR with an existing checkpoint folder")
        sources.append((name, str(Path(folder).expanduser())))
    manifests = [resolve_manifest(m.strip()) for m in args.manifests.split(",") if m.strip()]
    t0 = time.perf_counter()
    cells: dict[str, dict[str, Any]] = {}
    refs: dict[str, dict[str, Any]] = {}
    columns: list[str] = []
    rows: list[str] = []
    docs_by_column: dict[str, list[tuple[str, dict[str, Any]]]] = {}
    for manifest in manifests:
        for modality in manifest.modalities:
            col = cell_label(manifest.id, modality)
            columns.append(col)
            for agent in agents:
                for source, root in sources:
                    learned = agent not in ("random", "blind", "oracle")
                    if source != "shipped" and not learned:
                        continue  # nothing trained: one row for it
                    row = agent if not learned else f"{agent} ({source})"
                    if row not in rows:
                        rows.append(row)
                    ckpt = None if root is None else str(Path(root) / agent)
                    if ckpt is not None and not Path(ckpt).is_dir():
                        cells.setdefault(row, {})[col] = f"no checkpoint {ckpt}"
                        continue
                    stem = f"{manifest.id}.{modality}.{agent}.{source}".replace("/", "_")
                    target = out / "results" / f"{stem}.json"
                    target.unlink(missing_ok=True)
                    doc, why = run_cell(agent, ckpt, manifest, modality, args.trials, target)
                    cells.setdefault(row, {})[col] = doc if doc is not None else why
                    shown = f"SR {doc['metrics']['sr']:.4f}" if doc else f"n/a ({why})"
                    print(f"  {col} {row}: {shown}", file=sys.stderr, flush=True)
                    if doc is not None:
                        refs.setdefault(col, doc["reference"])
                        docs_by_column.setdefault(col, []).append((row, doc))
    lines = [
        "# Agents on real manifests",
        "",
        f"`python scripts/real_tables.py {' '.join(argv if argv is not None else sys.argv[1:])}`"
        f" ({time.perf_counter() - t0:.0f} s). Test split; SR [95 % area-bootstrap interval], "
        "norm. = (SR - blind) / (1 - blind) against the larger of the exact blind optimum and "
        "the blind optimum on the evaluated episodes. Paper track: SR is the mean over C; "
        "search track: pooled over episodes.",
        "",
        summary_table(rows, columns, cells),
        "",
        reference_rows(columns, refs),
        "",
    ]
    reasons = [
        f"- {row} on {col}: {why}"
        for row, by in cells.items()
        for col, why in by.items()
        if isinstance(why, str)
    ]
    if reasons:
        lines += ["Not run:", "", *reasons, ""]
    for col in columns:
        pairs = docs_by_column.get(col, [])
        if not pairs:
            continue
        lines += [f"## {col}", ""]
        for group in group_runs([d for _, d in pairs]):
            members = [pairs[i] for i in group.members]
            lines += [comparison_table([d for _, d in members], [n for n, _ in members]), ""]
    (out / "real_tables.md").write_text("\n".join(lines))
    summary = {
        "command": f"python scripts/real_tables.py {' '.join(argv or sys.argv[1:])}",
        "columns": columns,
        "rows": rows,
        "cells": {
            row: {
                col: (
                    {"n/a": doc}
                    if isinstance(doc, str)
                    else {k: v for k, v in doc["metrics"].items() if k != "trials"}
                )
                for col, doc in by.items()
            }
            for row, by in cells.items()
        },
        "references": {col: {k: v for k, v in r.items() if k != "note"} for col, r in refs.items()},
    }
    (out / "real_tables.json").write_text(json.dumps(summary, indent=1) + "\n")
    print((out / "real_tables.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
