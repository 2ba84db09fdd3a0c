"""Hostile board files at `agl-bench leaderboard` and `agl-bench submit`: deep nesting, numbers out
of range, strings and files past the documented limits. Each is refused with one line naming the
board, exit 1, and the board is never rewritten."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from adv_board_helpers import (
    World,
    accepted,
    cli,
    kept,
    make_world,
    refused,
    submit_cli,
    write_json,
)

MIB = 1 << 20


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    return make_world(tmp_path_factory.mktemp("adv-board"))


@pytest.fixture()
def filled(world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    """A board with one verified entry."""
    board = world.board(tmp_path / "b")
    results = write_json(tmp_path / "r.json", world.doc("random"))
    ran = submit_cli(capsys, world, results, board)
    assert accepted(ran) == "clean", ran.err
    return board


def _edit_text(board: Path, edit: Callable[[dict[str, Any]], None], marker: str, text: str) -> None:
    doc = json.loads(board.read_text(encoding="utf-8"))
    edit(doc)
    board.write_text(json.dumps(doc, indent=2).replace(f'"{marker}"', text), encoding="utf-8")


def _in_entry(key: str) -> Callable[[dict[str, Any]], None]:
    def edit(doc: dict[str, Any]) -> None:
        doc["entries"][-1][key] = "__X__"

    return edit


def _title(doc: dict[str, Any]) -> None:
    doc["title"] = "__X__"


HOSTILE: dict[str, tuple[Callable[[dict[str, Any]], None], str, str]] = {
    "arrays 100000 deep in an entry": (
        _in_entry("provenance"),
        "[" * 100_000 + "]" * 100_000,
        r"nest",
    ),
    "objects 100000 deep in the title": (_title, '{"a":' * 100_000 + "1" + "}" * 100_000, "nest"),
    "arrays 100 deep in an entry (past the depth limit)": (
        _in_entry("provenance"),
        "[" * 100 + "]" * 100,
        "nest",
    ),
    "1e999 as an entry's normalized score": (_in_entry("normalized"), "1e999", "1e999.*finite"),
    "-1e999 as an entry's SR": (_in_entry("sr"), "-1e999", "1e999.*finite"),
    "a 5 MB title": (_title, json.dumps("t" * (5 * MIB)), r"title.*most"),
    "a 5 MB entry name": (_in_entry("name"), json.dumps("n" * (5 * MIB)), r"name.*most"),
}


@pytest.mark.parametrize("command", ["leaderboard", "submit"])
@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_boards_are_refused_and_kept(
    case: str,
    command: str,
    world: World,
    filled: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    edit, text, match = HOSTILE[case]
    _edit_text(filled, edit, "__X__", text)
    before = filled.read_bytes()
    if command == "leaderboard":
        ran = cli(capsys, "leaderboard", "--leaderboard", filled, "--format", "html")
    else:
        results = write_json(tmp_path / "o.json", world.doc("oracle"))
        ran = submit_cli(capsys, world, results, filled)
    verdict = kept(refused(ran, rf"leaderboard\.json.*{match}"), filled, before)
    assert verdict == "clean", verdict
    assert len(ran.err) < 2000, "the message must not echo the oversized value"


def test_a_board_past_the_size_limit_is_refused_before_it_is_parsed(
    filled: Path, capsys: pytest.CaptureFixture[str], monkeypatch: Any
) -> None:
    """Under a limit lowered to 1 MiB (the real :data:`BOARD_MAX_BYTES` takes the same path)."""
    import agl_bench.leaderboard.board

    monkeypatch.setattr(agl_bench.leaderboard.board, "BOARD_MAX_BYTES", MIB, raising=False)
    with open(filled, "a", encoding="utf-8") as handle:
        handle.write(" " * (2 * MIB))
    ran = cli(capsys, "leaderboard", "--leaderboard", filled)
    verdict = refused(ran, r"leaderboard\.json is larger than 1 MiB")
    assert verdict == "clean", verdict


def test_a_board_that_never_ends_is_refused_at_the_limit(
    capsys: pytest.CaptureFixture[str], monkeypatch: Any
) -> None:
    """``--leaderboard /dev/zero`` is not read until memory runs out: a device is refused before
    it is opened (as a FIFO is, which would block); a regular file is read up to the limit."""
    import agl_bench.leaderboard.board

    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero on this system")
    monkeypatch.setattr(agl_bench.leaderboard.board, "BOARD_MAX_BYTES", MIB, raising=False)
    ran = cli(capsys, "leaderboard", "--leaderboard", "/dev/zero")
    verdict = refused(ran, r"/dev/zero is not a regular file")
    assert verdict == "clean", verdict
