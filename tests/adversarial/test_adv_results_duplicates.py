"""The duplicate check sees through cosmetic changes: the same per-episode records with new seeds, a
renamed agent, an extra key, a cell written ``10.0``, reordered records or edited agent settings
are the same result, listed once. A genuinely different run is still accepted."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from adv_board_helpers import (
    Doc,
    World,
    accepted,
    kept,
    make_world,
    refused,
    submit_cli,
    write_json,
)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    return make_world(tmp_path_factory.mktemp("adv-dup"))


def _new_seeds(doc: Doc) -> None:
    doc["protocol"]["seeds"] = [1000, 1001]
    doc["provenance"]["seeds"] = [1000, 1001]


def _renamed(doc: Doc) -> None:
    doc["agent"]["name"] = "my-walker"


def _extra_key(doc: Doc) -> None:
    for rec in doc["episodes"]:
        rec["note"] = "run on my laptop"


def _float_cell(doc: Doc) -> None:
    rec = doc["episodes"][0]
    rec["path"] = [float(c) for c in rec["path"]]
    rec["steps"] = float(rec["steps"])


def _reordered(doc: Doc) -> None:
    doc["episodes"].reverse()


def _config(doc: Doc) -> None:
    doc["agent"]["config"] = {"temperature": 1.0}


def _all_at_once(doc: Doc) -> None:
    for change in (_new_seeds, _renamed, _extra_key, _float_cell, _reordered, _config):
        change(doc)


SAME_RESULT: dict[str, Callable[[Doc], None]] = {
    "same records, new seeds": _new_seeds,
    "same records, renamed agent": _renamed,
    "same records, an extra key in every record": _extra_key,
    "same records, cells written 10.0": _float_cell,
    "same records, reordered": _reordered,
    "same records, other agent.config": _config,
    "same records, all of the above": _all_at_once,
}


@pytest.mark.parametrize("case", sorted(SAME_RESULT))
def test_the_same_records_are_a_duplicate(
    case: str, world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    board = world.board(tmp_path / "b")
    first = write_json(tmp_path / "first.json", world.doc("random"))
    ran = submit_cli(capsys, world, first, board)
    assert accepted(ran) == "clean"
    before = board.read_bytes()
    doc = world.doc("random")
    SAME_RESULT[case](doc)
    again = write_json(tmp_path / "again.json", doc)
    ran = submit_cli(capsys, world, again, board, "--name", "second try")
    match = r"again\.json is already on the leaderboard as 'random'"
    verdict = kept(refused(ran, match), board, before)
    assert verdict == "clean", verdict


def test_a_different_run_is_not_a_duplicate(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    board = world.board(tmp_path / "b")
    for name in ("random", "oracle"):
        path = write_json(tmp_path / f"{name}.json", world.doc(name))
        ran = submit_cli(capsys, world, path, board)
        assert accepted(ran) == "clean", ran.err


def test_canonical_records_ignore_what_does_not_change_the_result(world: World) -> None:
    from agl_bench.score.results import records_hash

    doc = world.doc("random")
    base = records_hash(doc)
    _all_at_once(doc)
    assert records_hash(doc) == base
    doc["episodes"][0]["path"][1] = doc["episodes"][0]["path"][0]  # one cell: another result
    assert records_hash(doc) != base
