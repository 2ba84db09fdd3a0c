"""The evaluated tier: ``submit --evaluate`` evaluates the agent itself, isolated and checked, on
private episodes and a private world, and refuses a file whose SR the agent does not reach."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import forge_shortest_paths, write_json

from agl_bench.app.cli import main
from agl_bench.core.errors import LeaderboardError
from agl_bench.data.manifest import Manifest
from agl_bench.leaderboard.board import read_board
from agl_bench.leaderboard.evaluated import private_episodes, private_world
from agl_bench.leaderboard.schema import leaderboard_schema, validate
from agl_bench.leaderboard.submit import submit
from agl_bench.leaderboard.views import build_view, render
from agl_bench.run.isolation import works

Doc = dict[str, Any]

SANDBOX = next((s for s in ("bwrap", "unshare") if shutil.which(s) and works(s)), None)
needs_sandbox = pytest.mark.skipif(SANDBOX is None, reason="neither bwrap nor unshare works here")


def test_private_episodes_are_new_draws_over_the_same_areas(lb_manifest: Manifest) -> None:
    public = lb_manifest.episodes("test")
    a = private_episodes(lb_manifest, 12345).episodes("test")
    b = private_episodes(lb_manifest, 12345).episodes("test")
    c = private_episodes(lb_manifest, 54321).episodes("test")
    assert a == b and a != c  # the seed alone decides them
    assert len(a) == len(public)
    assert {e.area_id for e in a} == {e.area_id for e in public}
    assert sorted(e.distance for e in a) == sorted(e.distance for e in public)
    assert [(e.start, e.goal) for e in a] != [(e.start, e.goal) for e in public]
    assert lb_manifest.episodes("test") == public  # the manifest itself is untouched


def test_a_private_world_is_a_fresh_test_split_of_the_same_builder(
    lb_manifest: Manifest, tmp_path: Path
) -> None:
    world = private_world(lb_manifest, 777, 778, tmp_path)
    assert world is not None
    assert world.sha256 != lb_manifest.sha256 and world.grid == lb_manifest.grid
    assert len(world.areas("test")) == len(lb_manifest.areas("test"))
    assert world.track == lb_manifest.track and world.distances == lb_manifest.distances
    assert set(world.splits) >= {"test"}


@needs_sandbox
def test_an_honest_run_enters_the_evaluated_tier(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    path = write_json(tmp_path / "r.json", docs["random0"])
    outcome = submit(path, board, manifest=lb_manifest, evaluate=True)
    entry = outcome.entry
    assert entry["tier"] == "evaluated" and outcome.written
    ev = entry["evaluation"]
    assert ev["isolation"] == SANDBOX and len(ev["checks"]) == 7
    whats = [r["what"] for r in ev["runs"]]
    assert whats == ["private episodes over the test areas", "a private world (fresh test areas)"]
    for r in ev["runs"]:
        assert r["sr_ci_low"] <= r["sr"] <= r["sr_ci_high"] and r["trials"] == 2
    assert ev["runs"][1]["manifest_sha256"] != lb_manifest.sha256
    stored = read_board(board)
    validate(stored, leaderboard_schema(), "board")  # the schema knows the tier and its block
    assert json.dumps(stored).count(str(ev["secrets_sha256"])) == 1
    table = render(build_view(stored), "table")
    assert "evaluated SR" in table and "evaluated" in table


@needs_sandbox
def test_a_forged_file_is_refused_by_the_evaluation(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    """Legal shortest paths under the random agent's name (SR 1.0): the checks of the file pass
    and the self-reported tier takes it, but the keeper's evaluation of the random agent is far
    below, so the evaluated tier refuses it and the board is unchanged."""
    forged = write_json(tmp_path / "f.json", forge_shortest_paths(docs["random0"]))
    before = board.read_bytes()
    with pytest.raises(LeaderboardError, match="significantly above the keeper's evaluation"):
        submit(forged, board, manifest=lb_manifest, evaluate=True)
    assert board.read_bytes() == before
    assert submit(forged, board, manifest=lb_manifest).entry["tier"] == "self-reported"


def test_evaluate_refuses_what_it_cannot_evaluate(
    tmp_path: Path,
    board: Path,
    lb_manifest: Manifest,
    docs: dict[str, Doc],
    capsys: pytest.CaptureFixture[str],
) -> None:
    oracle = write_json(tmp_path / "o.json", docs["oracle"])
    with pytest.raises(LeaderboardError, match="privileged agent"):
        submit(oracle, board, manifest=lb_manifest, evaluate=True)
    path = write_json(tmp_path / "r.json", docs["random0"])
    assert main(["submit", str(path), "--isolate", "bwrap", "--leaderboard", str(board)]) == 1
    assert "add --evaluate" in capsys.readouterr().err


@needs_sandbox
def test_the_submit_line_shows_each_private_sr_beside_its_blind_reference(
    tmp_path: Path,
    board: Path,
    lb_manifest: Manifest,
    docs: dict[str, Doc],
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = write_json(tmp_path / "r.json", docs["random0"])
    args = ["submit", str(path), "--evaluate", "--dry-run", "--leaderboard", str(board)]
    assert main([*args, "--manifest", str(lb_manifest.path)]) == 0
    lines = [
        line.strip()
        for line in capsys.readouterr().out.splitlines()
        if line.strip().startswith(("private episodes", "a private world"))
    ]
    assert len(lines) == 2
    for line in lines:
        assert ", blind 0." in line and ", normalized " in line, line
