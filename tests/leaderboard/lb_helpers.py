"""Helpers shared by the leaderboard tests (a plain module: conftest.py is not importable)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

#: Version 3 keeps the tiny test manifest's id apart from the shipped synthetic-5x5-v1.
TINY: dict[str, Any] = {
    "grid": 5,
    "n_train": 1,
    "n_val": 1,
    "n_test": 4,
    "cell_px": 16,
    "version": 3,
}


def write_json(path: Path, doc: Any) -> Path:
    """Write ``doc`` as JSON (NaN allowed, as a careless writer would)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path
