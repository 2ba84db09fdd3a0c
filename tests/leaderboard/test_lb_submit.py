"""Submitting: what an accepted entry holds, duplicates, privileged agents, manifests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from lb_helpers import TINY
from lb_helpers import write_json as _write

from agl_bench.core.errors import LeaderboardError
from agl_bench.data.datasets import manifests_dir
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.leaderboard.board import packaged_board, read_board
from agl_bench.leaderboard.submit import register_manifest, submit
from agl_bench.score.results import results_hash


def test_accepted_entry_is_verified_and_recomputed(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> None:
    doc = docs["random0"]
    results = _write(tmp_path / "r.json", doc)
    outcome = submit(results, board, name="my random", manifest=lb_manifest)
    assert outcome.written and outcome.rank == 1 and outcome.of == 1
    entries = [e for e in read_board(board)["entries"] if e["kind"] == "verified"]
    assert len(entries) == 1
    entry = entries[0]
    assert entry["name"] == "my random"
    assert entry["agent"] == {
        "name": "random",
        "privileged": False,
        "stochastic": True,
        "privilege_from": "registry",
        "origin": "built-in",
    }
    assert entry["tier"] == "self-reported"
    assert entry["results_sha256"] == results_hash(doc)
    assert entry["id"] == "v-" + results_hash(doc)[:16]
    assert entry["track"]["manifest_sha256"] == lb_manifest.sha256
    assert entry["track"]["manifest_id"] == lb_manifest.id
    assert entry["sr"] == doc["metrics"]["sr"]
    assert entry["trials"] == 2 and entry["n"] == doc["metrics"]["n"]
    for c, m in doc["metrics"]["per_distance"].items():
        for key in ("sr", "n", "ci_low", "ci_high", "spl"):
            assert entry["per_distance"][c][key] == m[key]
    # The reported rows of the packaged board are still there, untouched.
    reported = [e for e in read_board(board)["entries"] if e["kind"] == "reported"]
    assert reported == [e for e in packaged_board()["entries"] if e["kind"] == "reported"]


def test_default_name_is_the_agent_name(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> None:
    outcome = submit(_write(tmp_path / "r.json", docs["random0"]), board, manifest=lb_manifest)
    assert outcome.entry["name"] == "random"


def test_duplicate_is_rejected_and_board_unchanged(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> None:
    results = _write(tmp_path / "r.json", docs["random0"])
    submit(results, board, manifest=lb_manifest)
    before = board.read_bytes()
    # Same claims, another provenance (a re-run at another time): still the same result.
    again = dict(docs["random0"], provenance={"started": "later"})
    with pytest.raises(LeaderboardError, match="already on the leaderboard as 'random'"):
        submit(_write(tmp_path / "again.json", again), board, name="other", manifest=lb_manifest)
    assert board.read_bytes() == before


def test_privileged_agents_are_accepted_apart_and_unranked(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> None:
    submit(_write(tmp_path / "r.json", docs["random0"]), board, manifest=lb_manifest)
    outcome = submit(_write(tmp_path / "o.json", docs["oracle"]), board, manifest=lb_manifest)
    assert outcome.entry["agent"]["privileged"] is True
    assert outcome.rank is None and outcome.of == 1
    assert outcome.entry["sr"] == 1.0


def test_dry_run_checks_everything_and_writes_nothing(
    tmp_path: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> None:
    path = tmp_path / "board.json"
    register_manifest(lb_manifest, path)
    before = path.read_bytes()
    outcome = submit(
        _write(tmp_path / "r.json", docs["random0"]), path, manifest=lb_manifest, dry_run=True
    )
    assert not outcome.written and outcome.rank == 1
    assert path.read_bytes() == before


def test_first_submit_creates_the_default_board_from_the_packaged_one(
    tmp_path: Path, _private_home: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> None:
    default = _private_home / "leaderboard.json"
    _, where, added = register_manifest(lb_manifest)
    assert added and where == default
    outcome = submit(_write(tmp_path / "r.json", docs["random0"]), manifest=lb_manifest)
    assert outcome.board == default
    board = read_board(default)
    assert len(board["entries"]) == len(packaged_board()["entries"]) + 1


def test_the_manifest_is_resolved_by_its_id_in_the_data_home(
    tmp_path: Path, board: Path, lb_manifest_path: Path, docs: dict[str, dict[str, Any]]
) -> None:
    import shutil

    shutil.copytree(lb_manifest_path, manifests_dir() / lb_manifest_path.name)
    outcome = submit(_write(tmp_path / "r.json", docs["random0"]), board)  # no manifest given
    assert outcome.written


def test_a_manifest_with_another_hash_is_refused(
    tmp_path: Path, board: Path, docs: dict[str, dict[str, Any]]
) -> None:
    other, _ = SyntheticBuilder(**{**TINY, "protocol_seed": 1}).build(
        tmp_path / "other", progress=False
    )
    before = board.read_bytes()
    with pytest.raises(LeaderboardError, match=r"was made on manifest .* pass --manifest"):
        submit(_write(tmp_path / "r.json", docs["random0"]), board, manifest=str(other))
    assert board.read_bytes() == before


def test_an_unresolvable_manifest_is_refused_with_the_fix(
    tmp_path: Path, board: Path, docs: dict[str, dict[str, Any]]
) -> None:
    with pytest.raises(LeaderboardError, match=r"cannot load its manifest .*--manifest PATH"):
        submit(_write(tmp_path / "r.json", docs["random0"]), board)


def test_register_manifest_is_idempotent_and_refuses_a_second_content_for_one_id(
    tmp_path: Path, board: Path, lb_manifest: Manifest
) -> None:
    before = board.read_bytes()
    _, _, added = register_manifest(lb_manifest, board)
    assert not added and board.read_bytes() == before
    other, _ = SyntheticBuilder(**{**TINY, "protocol_seed": 1}).build(
        tmp_path / "other", progress=False
    )
    with pytest.raises(LeaderboardError, match="versions are immutable"):
        register_manifest(load_manifest(other), board)
    assert board.read_bytes() == before


def test_register_manifest_refuses_a_modified_manifest(
    tmp_path: Path, lb_manifest_path: Path
) -> None:
    import shutil

    copy = tmp_path / "copy" / lb_manifest_path.name
    shutil.copytree(lb_manifest_path, copy)
    image = next((copy / "images").rglob("*.png"))
    image.write_bytes(image.read_bytes() + b"x")
    board = tmp_path / "board.json"
    with pytest.raises(LeaderboardError, match="fails verification"):
        register_manifest(str(copy), board)
    assert not board.exists()
