"""``agl-bench submit --json``: one JSON object with documented keys, for scripts."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import write_json

from agl_bench.app.cli import main


def test_submit_json(
    tmp_path: Path,
    lb_manifest_path: Path,
    docs: dict[str, dict[str, Any]],
    capsys: pytest.CaptureFixture[str],
) -> None:
    board = tmp_path / "b.json"
    results = write_json(tmp_path / "r.json", docs["random0"])
    common = ["--leaderboard", str(board)]
    assert main(["submit", "--register-manifest", str(lb_manifest_path), *common, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["action"] == "registered" and doc["written"] is True
    assert len(doc["manifest_sha256"]) == 64 and doc["leaderboard"] == str(board)

    args = ["submit", str(results), *common, "--manifest", str(lb_manifest_path), "--json"]
    before = board.read_bytes()
    assert main([*args, "--dry-run"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"action", "written", "rank", "of", "tier", "entry", "leaderboard", "notes"}
    assert doc["action"] == "checked" and doc["written"] is False
    assert doc["tier"] == "self-reported" and board.read_bytes() == before

    assert main([*args, "--name", "json run"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["action"] == "accepted" and doc["written"] is True
    assert doc["entry"]["name"] == "json run" and doc["rank"] >= 1 and doc["of"] >= doc["rank"]
    assert board.read_bytes() != before
