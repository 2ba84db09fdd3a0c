"""Every kind of bad submission is refused with a message that says what and where, and a refused
submission leaves the board byte-identical."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import write_json

from agl_bench.core.errors import LeaderboardError
from agl_bench.data.manifest import Manifest
from agl_bench.leaderboard.submit import submit
from agl_bench.score.results import rescore

Doc = dict[str, Any]


def _refused(
    results: Path, board: Path, manifest: Manifest, match: str, name: str | None = None
) -> None:
    before = board.read_bytes()
    with pytest.raises(LeaderboardError, match=match):
        submit(results, board, name=name, manifest=manifest)
    assert board.read_bytes() == before


def _rescore(doc: Doc) -> None:
    doc["metrics"] = rescore(doc)


# -- raw files ------------------------------------------------------------------------------------
def test_malformed_json(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    text = json.dumps(docs["random0"])
    results = tmp_path / "r.json"
    results.write_text(text[: len(text) // 2], encoding="utf-8")
    _refused(results, board, lb_manifest, r"r\.json is not valid JSON")


def test_not_an_object(tmp_path: Path, board: Path, lb_manifest: Manifest) -> None:
    results = write_json(tmp_path / "r.json", [1, 2, 3])
    _refused(results, board, lb_manifest, "must hold a JSON object")


def test_nan_sr(tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]) -> None:
    doc = docs["random0"]
    doc["metrics"]["per_distance"]["4"]["sr"] = float("nan")
    _refused(write_json(tmp_path / "r.json", doc), board, lb_manifest, "NaN is not allowed")


def test_infinite_sr(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    doc["metrics"]["sr"] = float("inf")
    _refused(write_json(tmp_path / "r.json", doc), board, lb_manifest, "Infinity is not allowed")


# -- 1. schema ------------------------------------------------------------------------------------
def _set(path: tuple[Any, ...], value: Any) -> Callable[[Doc], None]:
    def change(doc: Doc) -> None:
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return change


def _delete(key: str) -> Callable[[Doc], None]:
    def change(doc: Doc) -> None:
        del doc[key]

    return change


SCHEMA_CASES = {
    "wrong schema version": (_set(("schema_version",), 2), r"schema_version=2; the leaderboard"),
    "no schema version": (_delete("schema_version"), r"schema_version=None"),
    "SR above 1": (
        _set(("metrics", "per_distance", "4", "sr"), 1.5),
        r'at metrics\.per_distance\["4"\]\.sr: 1\.5 is greater than the maximum of 1',
    ),
    "negative SR": (_set(("metrics", "sr"), -0.1), r"at metrics\.sr: -0\.1 is less than"),
    "interval above 1": (
        _set(("metrics", "per_distance", "5", "ci_high"), 1.01),
        r'per_distance\["5"\]\.ci_high',
    ),
    "SR as text": (_set(("metrics", "sr"), "0.5"), r"at metrics\.sr: '0\.5' is not of type"),
    "no episodes key": (_delete("episodes"), r"'episodes' is a required property"),
    "bad sha": (_set(("dataset", "manifest_sha256"), "abc"), r"at dataset\.manifest_sha256"),
    "success not a bool": (
        _set(("episodes", 3, "success"), 1),
        r"at episodes\[3\]\.success: 1 is not of type 'boolean'",
    ),
    "unknown modality": (_set(("protocol", "modality"), "smell"), r"at protocol\.modality"),
    "seeds and trials disagree": (_set(("protocol", "seeds"), [0]), r"protocol\.trials=2 but"),
    "control character in agent name": (
        _set(("agent", "name"), "ran\x1bdom"),
        r"agent\.name=.* control character U\+001B",
    ),
}


@pytest.mark.parametrize("case", sorted(SCHEMA_CASES))
def test_schema_violations(
    case: str, tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    change, match = SCHEMA_CASES[case]
    doc = docs["random0"]
    change(doc)
    _refused(write_json(tmp_path / "r.json", doc), board, lb_manifest, match)


# -- 2. known dataset version ---------------------------------------------------------------------
def test_unknown_manifest_hash(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    doc["dataset"]["manifest_sha256"] = "0" * 64
    _refused(
        write_json(tmp_path / "r.json", doc),
        board,
        lb_manifest,
        r"manifest_sha256=000000000000\.\.\. .* not a dataset version this leaderboard knows "
        r".*--register-manifest",
    )


def test_known_hash_with_an_edited_manifest_id(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    doc["dataset"]["manifest_id"] = "synthetic-5x5-v8"
    _refused(write_json(tmp_path / "r.json", doc), board, lb_manifest, r"dataset\.manifest_id=")


# -- 3. episodes ----------------------------------------------------------------------------------
def _drop_one(doc: Doc) -> None:
    del doc["episodes"][7]
    _rescore(doc)


def _twice(doc: Doc) -> None:
    doc["episodes"].append(copy.deepcopy(doc["episodes"][0]))
    _rescore(doc)


def _extra(doc: Doc) -> None:
    doc["episodes"][2]["episode_id"] = "test/elsewhere/C4/9"


def _other_trial(doc: Doc) -> None:
    doc["episodes"][0]["trial"] = 5


def _moved_goal(doc: Doc) -> None:
    doc["episodes"][1]["area_id"] = "syn5-9999"


def _subset(doc: Doc) -> None:
    doc["episodes"] = [r for r in doc["episodes"] if r["distance"] != 8]
    doc["protocol"]["distances"] = [4, 5, 6, 7]
    _rescore(doc)


def _other_grid(doc: Doc) -> None:
    doc["protocol"]["grid"] = {"rows": 6, "cols": 6}


def _other_split(doc: Doc) -> None:
    doc["dataset"]["split"] = "train"


EPISODE_CASES: dict[str, tuple[Callable[[Doc], None], str]] = {
    "missing episode": (_drop_one, r"trial 0 lacks 1 of the 100 episodes .* \(first missing: "),
    "duplicated episode": (_twice, r"episodes\[200\] .* appears twice in trial 0"),
    "extra episode": (_extra, r"episodes\[2\] .* is not an episode of split 'test'"),
    "trial out of range": (_other_trial, r"episodes\[0\] .*trial=5, but protocol\.trials=2"),
    "edited area": (_moved_goal, r"episodes\[1\] .*: area_id='syn5-9999', but the manifest's"),
    "distance subset": (_subset, r"protocol\.distances=\[4, 5, 6, 7\]; the leaderboard ranks"),
    "other grid": (_other_grid, r"protocol\.grid=.* but manifest .* has a 5x5 grid"),
    "training split": (_other_split, r"dataset\.split='train'.*no fixed episodes"),
}


@pytest.mark.parametrize("case", sorted(EPISODE_CASES))
def test_episode_violations(
    case: str, tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    change, match = EPISODE_CASES[case]
    doc = docs["random0"]
    change(doc)
    _refused(write_json(tmp_path / "r.json", doc), board, lb_manifest, match)


# -- 4. metrics and 5. trajectories ---------------------------------------------------------------
def _flip_one(doc: Doc) -> int:
    i = next(i for i, r in enumerate(doc["episodes"]) if not r["success"])
    doc["episodes"][i]["success"] = True
    return i


def test_tampered_after_the_run_one_success_flipped(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    _flip_one(doc)
    _refused(
        write_json(tmp_path / "r.json", doc),
        board,
        lb_manifest,
        r"metrics\.per_distance\.\d\.sr states .* but the episodes give .* changed after the run",
    )


def test_stated_metric_edited(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    doc["metrics"]["sr"] = round(doc["metrics"]["sr"] + 0.05, 6)
    _refused(write_json(tmp_path / "r.json", doc), board, lb_manifest, r"metrics\.sr states")


def test_unknown_metric_cannot_be_checked(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    doc["metrics"]["bonus"] = 1.0
    _refused(write_json(tmp_path / "r.json", doc), board, lb_manifest, r"metrics\.bonus is not a")


def test_forged_success_with_rescored_metrics_is_caught_by_the_path(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    i = _flip_one(doc)
    _rescore(doc)
    _refused(
        write_json(tmp_path / "r.json", doc),
        board,
        lb_manifest,
        rf"episodes\[{i}\] .*success=True, but the path ends at cell",
    )


def test_teleporting_path_is_caught(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]

    def far(r: dict[str, Any]) -> bool:  # the cell before the last is 2+ cells from the goal
        row, col = divmod(r["path"][-2], 5)
        return abs(row - r["goal"][0]) + abs(col - r["goal"][1]) >= 2

    i = next(i for i, r in enumerate(doc["episodes"]) if not r["success"] and far(r))
    rec = doc["episodes"][i]
    gr, gc = rec["goal"]
    rec["path"][-1] = gr * 5 + gc
    rec["success"], rec["final_distance"] = True, 0
    _rescore(doc)
    _refused(
        write_json(tmp_path / "r.json", doc), board, lb_manifest, r"a step moves to a neighbouring"
    )


def test_shortened_failure_is_caught(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    i = next(i for i, r in enumerate(doc["episodes"]) if not r["success"])
    rec = doc["episodes"][i]
    rec["steps"], rec["path"] = 3, rec["path"][:4]
    fr, fc = divmod(rec["path"][-1], 5)
    rec["final_distance"] = abs(fr - rec["goal"][0]) + abs(fc - rec["goal"][1])
    _rescore(doc)
    _refused(write_json(tmp_path / "r.json", doc), board, lb_manifest, r"runs the full budget")


# -- names ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("team/agent", r"path separator '/' at position 4"),
        ("team\\agent", r"path separator '\\\\' at position 4"),
        ("bad\nname", r"control character U\+000A at position 3"),
        ("bell\x07", r"control character U\+0007"),
        ("evil\u202etxt", r"control character U\+202E"),
        ("", r"non-empty name"),
        (" padded", r"starts or ends with white space"),
        ("..", r"is not a name"),
        ("x" * 81, r"81 characters long"),
    ],
)
def test_bad_names(
    name: str,
    match: str,
    tmp_path: Path,
    board: Path,
    lb_manifest: Manifest,
    docs: dict[str, Doc],
) -> None:
    results = write_json(tmp_path / "r.json", docs["random0"])
    _refused(results, board, lb_manifest, match, name=name)


def test_agent_name_with_a_separator_needs_a_display_name(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    doc["agent"]["name"] = "lab/agent"
    results = write_json(tmp_path / "r.json", doc)
    _refused(results, board, lb_manifest, r"name='lab/agent' holds the path separator")
    outcome = submit(results, board, name="lab-agent", manifest=lb_manifest)
    assert outcome.entry["agent"]["name"] == "lab/agent"


def test_a_malformed_board_is_refused_not_overwritten(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    board.write_text('{"schema_version": 1, "entries": [}', encoding="utf-8")
    _refused(write_json(tmp_path / "r.json", docs["random0"]), board, lb_manifest, "not valid JSON")
    doc = json.loads(json.dumps({"schema_version": 7, "known_manifests": {}, "entries": []}))
    write_json(board, doc)
    _refused(
        write_json(tmp_path / "r.json", docs["random0"]),
        board,
        lb_manifest,
        r"schema_version=7; this agl-bench reads leaderboard schema 1",
    )
