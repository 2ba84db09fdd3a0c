"""The board file: packaged content, schemas, reported rows, locking and concurrent submits."""

from __future__ import annotations

import multiprocessing
import time
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import write_json

from agl_bench.core.errors import LeaderboardError
from agl_bench.data.manifest import Manifest
from agl_bench.leaderboard import reported
from agl_bench.leaderboard.board import (
    PACKAGED_BOARD,
    board_for_reading,
    board_for_writing,
    board_lock,
    check_board,
    packaged_board,
    read_board,
    serialise,
)
from agl_bench.leaderboard.defaults import DEFAULT_MANIFESTS, EARLIER_MANIFESTS, default_board
from agl_bench.leaderboard.schema import leaderboard_schema, submission_schema
from agl_bench.leaderboard.submit import submit


def test_schemas_are_valid_draft_2020_12() -> None:
    from jsonschema import Draft202012Validator

    for schema in (leaderboard_schema(), submission_schema()):
        assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        Draft202012Validator.check_schema(schema)


def test_packaged_board_is_valid_and_holds_only_reported_rows() -> None:
    board = packaged_board()
    assert board["schema_version"] == 1
    assert {e["kind"] for e in board["entries"]} == {"reported"}
    known = {v["id"] for v in board["known_manifests"].values()}
    assert known == set(DEFAULT_MANIFESTS) | set(EARLIER_MANIFESTS)  # v3, and v2 still known


def test_packaged_board_is_what_the_generator_writes() -> None:
    board = packaged_board()
    assert board["entries"] == reported.reported_entries()
    assert PACKAGED_BOARD.read_bytes() == serialise(board)


def test_reported_rows_cover_the_papers_tables() -> None:
    entries = reported.reported_entries()
    assert len(entries) == 10 + 2 + 10 + 6
    assert len({e["id"] for e in entries}) == len(entries)
    by = {
        (e["track"]["dataset"], e["track"]["modality"], e["track"]["grid"]["rows"], e["name"]): e
        for e in entries
    }
    datasets = {d for d, _, _, _ in by}
    assert datasets == {"Masa", "MM-GAG", "xBD-pre", "xBD-disaster"}
    methods = {m for _, _, g, m in by if g == 5}
    assert methods == {"Random", "PPO", "DiT", "AiRLoc", "GOMAA-Geo"}
    # A few cells, digit for digit from the paper.
    gomaa = by[("Masa", "aerial", 5, "GOMAA-Geo")]
    assert [gomaa["per_distance"][str(c)]["sr"] for c in range(4, 9)] == [
        0.4090,
        0.5056,
        0.7168,
        0.8034,
        0.7854,
    ]
    assert by[("MM-GAG", "text", 5, "GOMAA-Geo")]["per_distance"]["7"]["sr"] == 0.7702
    assert by[("MM-GAG", "ground", 5, "GOMAA-Geo")]["per_distance"]["4"]["sr"] == 0.4383
    assert by[("xBD-disaster", "aerial", 5, "AiRLoc")]["per_distance"]["8"]["sr"] == 0.1989
    assert by[("xBD-pre", "aerial", 5, "PPO")]["per_distance"]["5"]["sr"] == 0.1262
    assert by[("Masa", "aerial", 10, "GOMAA-Geo")]["per_distance"]["15"]["sr"] == 0.2685
    assert by[("Masa", "aerial", 5, "Random")]["sr"] == pytest.approx(0.06238)
    # Table 2's aerial row is Table 1's MM-GAG GOMAA-Geo row: one entry, both sources.
    assert (
        dict(reported.TABLE_2)["aerial"]
        == dict(((d, m), v) for d, m, v in reported.TABLE_1)[("MM-GAG", "GOMAA-Geo")]
    )
    assert by[("MM-GAG", "aerial", 5, "GOMAA-Geo")]["citation"]["source"] == "Tables 1 and 2"
    for e in entries:
        assert e["kind"] == "reported"
        assert e["citation"]["key"] == "sarkar2024gomaa"
        assert "GOMAA-Geo: GOal Modality Agnostic Active Geo-localization" in e["citation"]["text"]
        assert all("ci_low" not in m for m in e["per_distance"].values())


def test_default_board_lists_the_given_manifests(lb_manifest: Manifest) -> None:
    board = default_board([lb_manifest])
    record = board["known_manifests"][lb_manifest.sha256]
    assert record["id"] == lb_manifest.id and record["distances"] == [4, 5, 6, 7, 8]
    assert record["splits"] == {"val": 25, "test": 100}


def test_the_packaged_board_is_read_only() -> None:
    with pytest.raises(LeaderboardError, match="packaged reference board and is read-only"):
        board_for_writing(PACKAGED_BOARD)


def test_reading_falls_back_to_the_packaged_board(tmp_path: Path, _private_home: Path) -> None:
    _, where = board_for_reading(None)
    assert where == PACKAGED_BOARD
    with pytest.raises(LeaderboardError, match="no leaderboard at"):
        board_for_reading(tmp_path / "nope.json")


def test_board_schema_violations_name_the_field() -> None:
    board = packaged_board()
    board["entries"][0]["sr"] = 2.0
    with pytest.raises(LeaderboardError, match=r"at entries\[0\]"):
        check_board(board, "board")
    with pytest.raises(LeaderboardError, match="must hold a JSON object"):
        check_board([], "board")


# -- concurrency ----------------------------------------------------------------------------------
def _submit_in_child(results: str, board: str, manifest: str, name: str) -> None:
    try:
        submit(results, board, name=name, manifest=manifest)
    except BaseException as exc:  # report in the exit status; the parent checks it
        print(f"child {name}: {exc}")
        raise SystemExit(1) from None


def _context() -> Any:
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


def test_concurrent_submits_all_land(
    tmp_path: Path,
    board: Path,
    lb_manifest_path: Path,
    docs: dict[str, dict[str, Any]],
) -> None:
    files = {
        name: write_json(tmp_path / f"{name}.json", docs[name])
        for name in ("random0", "random10", "random20")
    }
    before = board.read_bytes()
    ctx = _context()
    # Hold the board's lock so that every child checks its file and then waits at the lock;
    # releasing it lets them race for it all at once.
    with board_lock(board):
        procs = [
            ctx.Process(
                target=_submit_in_child, args=(str(f), str(board), str(lb_manifest_path), name)
            )
            for name, f in files.items()
        ]
        for p in procs:
            p.start()
        time.sleep(1.0)
        assert board.read_bytes() == before, "a submit wrote while another held the lock"
        assert all(p.is_alive() for p in procs), "a child finished without waiting for the lock"
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    names = {e["name"] for e in read_board(board)["entries"] if e["kind"] == "verified"}
    assert names == set(files)


def test_no_temporary_files_are_left_behind(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> None:
    submit(write_json(tmp_path / "r.json", docs["random0"]), board, manifest=lb_manifest)
    assert sorted(p.name for p in board.parent.iterdir()) == [
        "leaderboard.json",
        "leaderboard.json.lock",
    ]
