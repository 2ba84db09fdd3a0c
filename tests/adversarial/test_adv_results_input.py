"""Hostile results files at `agl-bench submit`, `show` and `reproduce`: deep nesting, numbers out
of range, strings and files past the documented limits. Each is refused with one line naming the
file and the fix, exit 1, and the board stays byte-identical."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from adv_board_helpers import (
    Doc,
    World,
    cli,
    kept,
    make_world,
    refused,
    refused_submit,
    submit_cli,
    write_json,
)

DEEP = 100_000  # past any recursion limit: the JSON parser itself gives up


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    return make_world(tmp_path_factory.mktemp("adv-results"))


def _nested_text(doc: Doc, place: Callable[[Doc, str], None], depth: int, opener: str) -> str:
    """``doc`` as JSON with a value nested ``depth`` levels deep at ``place``."""
    place(doc, "__DEEP__")
    closer = {"[": "]", '{"a":': "}"}[opener]
    inner = opener * depth + "1" + closer * depth
    return json.dumps(doc).replace('"__DEEP__"', inner)


def _in_config(doc: Doc, marker: str) -> None:
    doc["agent"]["config"] = {"deep": marker}


def _in_record(doc: Doc, marker: str) -> None:
    doc["episodes"][3]["extra"] = marker


NESTED: dict[str, tuple[Callable[[Doc, str], None], int, str]] = {
    "arrays 100000 deep in agent.config": (_in_config, DEEP, "["),
    "objects 100000 deep in agent.config": (_in_config, DEEP, '{"a":'),
    "arrays 100000 deep in a record": (_in_record, DEEP, "["),
    "arrays 200 deep in agent.config (parses, past the depth limit)": (_in_config, 200, "["),
}


@pytest.mark.parametrize("case", sorted(NESTED))
def test_deeply_nested_results_are_refused_with_a_message(
    case: str, world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    place, depth, opener = NESTED[case]
    results = tmp_path / "deep.json"
    results.write_text(_nested_text(world.doc("random"), place, depth, opener), encoding="utf-8")
    board = world.board(tmp_path / "b")
    verdict = refused_submit(capsys, world, results, board, r"deep\.json.*nest")
    assert verdict == "clean", verdict


@pytest.mark.parametrize("command", ["show", "reproduce"])
def test_deeply_nested_results_in_other_commands(
    command: str, world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = tmp_path / "deep.json"
    results.write_text(_nested_text(world.doc("random"), _in_config, DEEP, "["), "utf-8")
    verdict = refused(cli(capsys, command, results), r"deep\.json.*nest")
    assert verdict == "clean", verdict


def _set_config(doc: Doc) -> None:
    doc["agent"]["config"] = {"lr": "__NUM__"}


def _set_record(doc: Doc) -> None:
    doc["episodes"][0]["reward"] = "__NUM__"


def _set_provenance(doc: Doc) -> None:
    doc["provenance"]["duration_s"] = "__NUM__"


OUT_OF_RANGE: dict[str, tuple[Callable[[Doc], None], str]] = {
    "1e999 in agent.config": (_set_config, "1e999"),
    "1e999 in an extra record key": (_set_record, "1e999"),
    "-1e999 in provenance": (_set_provenance, "-1e999"),
    "1e400 in agent.config": (_set_config, "1E400"),
}


@pytest.mark.parametrize("case", sorted(OUT_OF_RANGE))
def test_numbers_out_of_range_are_refused(
    case: str, world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    change, number = OUT_OF_RANGE[case]
    doc = world.doc("random")
    change(doc)
    results = tmp_path / "big.json"
    results.write_text(json.dumps(doc).replace('"__NUM__"', number), encoding="utf-8")
    board = world.board(tmp_path / "b")
    verdict = refused_submit(capsys, world, results, board, rf"big\.json.*{number[-3:]}.*finite")
    assert verdict == "clean", verdict


def test_the_results_hash_of_an_infinite_number_is_an_error_not_a_crash(world: World) -> None:
    from agl_bench.core.errors import ResultsError
    from agl_bench.score.results import results_hash

    doc = world.doc("random")
    doc["agent"]["config"] = {"lr": float("inf")}
    with pytest.raises(ResultsError, match=r"agent.*finite"):
        results_hash(doc)


MIB = 1 << 20


def _big(path: tuple[Any, ...], value: Any) -> Callable[[Doc], None]:
    def change(doc: Doc) -> None:
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return change


def _seeds(doc: Doc) -> None:
    doc["protocol"]["seeds"] = [10**30, 1]
    doc["provenance"]["seeds"] = [10**30, 1]


def _long_key(doc: Doc) -> None:
    doc["agent"]["config"] = {"k" * 10_000: 1}


OVERSIZED: dict[str, tuple[Callable[[Doc], None], str]] = {
    "a 5 MB provenance.command": (_big(("provenance", "command"), "x" * (5 * MIB)), "command"),
    "a 5 MB provenance.git_commit": (_big(("provenance", "git_commit"), "a" * (5 * MIB)), "git"),
    "a 1 MB string in agent.config": (_big(("agent", "config"), {"n": "y" * MIB}), "config"),
    "a 1 MB extra record key": (_big(("episodes", 0, "note"), "z" * MIB), "episodes"),
    "a 10000-character key": (_long_key, "key"),
    "a seed of 10**30": (_seeds, "seeds"),
    "a 300-character agent name": (_big(("agent", "name"), "a" * 300), "agent.name"),
    "a 10000-character split": (_big(("dataset", "split"), "s" * 10_000), "split"),
}


@pytest.mark.parametrize("case", sorted(OVERSIZED))
def test_strings_and_numbers_past_the_limits_are_refused(
    case: str, world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    change, where = OVERSIZED[case]
    doc = world.doc("random")
    change(doc)
    results = write_json(tmp_path / "huge.json", doc)
    board = world.board(tmp_path / "b")
    before = board.read_bytes()
    ran = submit_cli(capsys, world, results, board)
    verdict = kept(refused(ran, rf"huge\.json.*{where}.*(most|limit)"), board, before)
    assert verdict == "clean", verdict
    assert len(ran.err) < 2000, "the message must not echo the oversized value"


def test_a_results_file_past_the_size_limit_is_refused_before_it_is_parsed(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: Any
) -> None:
    """Valid JSON padded with white space to 2 MiB, under a limit lowered to 1 MiB (the real limit,
    :data:`agl_bench.score.results.RESULTS_MAX_BYTES`, is the same code path)."""
    import agl_bench.score.results

    monkeypatch.setattr(agl_bench.score.results, "RESULTS_MAX_BYTES", MIB, raising=False)
    results = tmp_path / "padded.json"
    results.write_text(json.dumps(world.doc("random")) + " " * (2 * MIB), encoding="utf-8")
    board = world.board(tmp_path / "b")
    verdict = refused_submit(capsys, world, results, board, r"padded\.json is larger than 1 MiB")
    assert verdict == "clean", verdict
