"""Plain-text tables for the terminal."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]], align: str | None = None) -> str:
    """An aligned text table; ``align`` is one of ``l``/``r`` per column (default: first left)."""
    cells = [[str(h) for h in headers]] + [["" if v is None else str(v) for v in r] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    align = align or ("l" + "r" * (len(headers) - 1))

    def fmt(row: list[str]) -> str:
        parts = [
            v.ljust(w) if a == "l" else v.rjust(w)
            for v, w, a in zip(row, widths, align, strict=True)
        ]
        return "  ".join(parts).rstrip()

    lines = [fmt(cells[0]), "  ".join("-" * w for w in widths)]
    lines += [fmt(r) for r in cells[1:]]
    return "\n".join(lines)


def f3(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def f4(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"


def results_table(doc: Mapping[str, Any]) -> str:
    """Per-C table of a results document, with the exact random-walk SR beside it."""
    metrics = doc["metrics"]
    ref = doc.get("reference", {}).get("random_walk_sr", {})
    ref_eps = doc.get("reference", {}).get("random_walk_sr_episodes", {})
    rows = []
    for c in doc["protocol"]["distances"]:
        m = metrics["per_distance"][str(c)]
        rows.append(
            [
                c,
                m["n"],
                f4(m["sr"]),
                f"[{f3(m['ci_low'])}, {f3(m['ci_high'])}]",
                f3(m["spl"]),
                f3(m["mean_steps_success"]),
                f3(m["mean_final_distance_failure"]),
                f4(ref.get(str(c))),
                f4(ref_eps.get(str(c))),
            ]
        )
    rows.append(["mean", metrics["n"], f4(metrics["sr"]), "", f3(metrics["spl"]), "", "", "", ""])
    if ref:
        rows[-1][-2] = f4(sum(ref.values()) / len(ref))
    if ref_eps:
        rows[-1][-1] = f4(sum(ref_eps.values()) / len(ref_eps))
    headers = [
        "C",
        "n",
        "SR",
        "95% CI (Wilson)",
        "SPL",
        "steps|success",
        "dist|failure",
        "random exact (all pairs)",
        "(these episodes)",
    ]
    return table(headers, rows)


def header_line(doc: Mapping[str, Any]) -> str:
    a, d, p = doc["agent"], doc["dataset"], doc["protocol"]
    grid = f"{p['grid']['rows']}x{p['grid']['cols']}"
    tags = " [privileged]" if a.get("privileged") else ""
    return (
        f"agent {a['name']}{tags} | {d['manifest_id']} ({d['manifest_sha256'][:12]}) split "
        f"{d['split']} | grid {grid}, B={p['budget']}, {p['modality']} goals, "
        f"{p['trials']} trial(s), seeds {p['seeds']}"
    )


def trials_line(doc: Mapping[str, Any]) -> str:
    m = doc["metrics"]
    per = ", ".join(f"{t['sr']:.4f}" for t in m["trials"])
    return f"SR per trial: {per}   mean {m['trial_sr_mean']:.4f} +- {m['trial_sr_std']:.4f} (std)"
