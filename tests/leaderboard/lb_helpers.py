"""Helpers shared by the leaderboard tests (a plain module: conftest.py is not importable)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

#: Version 3 keeps the tiny test manifest's id apart from the shipped synthetic-5x5-v2.
TINY: dict[str, Any] = {
    "grid": 5,
    "n_train": 1,
    "n_val": 1,
    "n_test": 4,
    "cell_px": 16,
    "version": 9,  # not a default version: the packaged board knows those
}


def write_json(path: Path, doc: Any) -> Path:
    """Write ``doc`` as JSON (NaN allowed, as a careless writer would)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def shortest_path(start: list[int], goal: list[int], cols: int) -> list[int]:
    """A shortest legal path from ``start`` to ``goal`` (rows first), as cell indices."""
    (r, c), (gr, gc) = start, goal
    cells = [r * cols + c]
    while r != gr:
        r += 1 if gr > r else -1
        cells.append(r * cols + c)
    while c != gc:
        c += 1 if gc > c else -1
        cells.append(r * cols + c)
    return cells


def forge_shortest_paths(doc: dict[str, Any]) -> dict[str, Any]:
    """Rewrite every record as a shortest path to its recorded goal, and rescore: every record
    stays a legal episode and every metric agrees, but the agent never produced them."""
    from agl_bench.score.results import rescore

    cols = doc["protocol"]["grid"]["cols"]
    for rec in doc["episodes"]:
        rec["path"] = shortest_path(rec["start"], rec["goal"], cols)
        rec["steps"], rec["success"], rec["final_distance"] = rec["distance"], True, 0
    doc["metrics"] = rescore(doc)
    return doc
