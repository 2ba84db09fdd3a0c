"""Tiers (reproduced / self-reported), privilege from the registry, and the references shown."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import forge_shortest_paths, write_json

from agl_bench.app.cli import main
from agl_bench.core.errors import LeaderboardError
from agl_bench.data.manifest import Manifest
from agl_bench.leaderboard.board import read_board
from agl_bench.leaderboard.html import render_html
from agl_bench.leaderboard.submit import submit
from agl_bench.leaderboard.views import build_view, render

Doc = dict[str, Any]


def _verified(board: Path) -> list[Doc]:
    return [e for e in read_board(board)["entries"] if e["kind"] == "verified"]


def _section_entries(view: Doc, kind: str) -> list[Doc]:
    section = next(s for s in view["sections"] if s["kind"] == kind)
    return [e for t in section["tracks"] for e in t["entries"]]


# -- privilege ------------------------------------------------------------------------------------
def test_an_oracle_edited_to_unprivileged_stays_privileged(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["oracle"]
    doc["agent"]["privileged"] = False  # the edit: claim the oracle is a method
    outcome = submit(write_json(tmp_path / "o.json", doc), board, manifest=lb_manifest)
    agent = outcome.entry["agent"]
    assert agent["privileged"] is True and agent["stated_privileged"] is False
    assert agent["privilege_from"] == "registry" and agent["origin"] == "built-in"
    assert outcome.rank is None  # not ranked
    assert any("agent.privileged=false in the results file" in n for n in outcome.notes)
    view = build_view(read_board(board))
    assert [e["agent"]["name"] for e in _section_entries(view, "privileged")] == ["oracle"]
    assert _section_entries(view, "verified") == []
    table = render(view, "table")
    assert "oracle" not in table[table.index("== VERIFIED") : table.index("== PRIVILEGED")]


def test_a_random_run_claiming_privilege_is_ranked_as_a_method(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    doc["agent"]["privileged"] = True
    outcome = submit(write_json(tmp_path / "r.json", doc), board, manifest=lb_manifest)
    assert outcome.entry["agent"]["privileged"] is False and outcome.rank == 1
    assert outcome.entry["agent"]["stated_privileged"] is True


def test_an_agent_unknown_here_keeps_the_files_privilege(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    doc = docs["random0"]
    doc["agent"].update(name="someone-elses-agent", origin="their-dist")
    doc["agent"]["package"] = {"name": "their-dist", "version": "1.2"}
    results = write_json(tmp_path / "r.json", doc)
    outcome = submit(results, board, manifest=lb_manifest)
    assert outcome.entry["agent"]["privilege_from"] == "results file"
    assert outcome.entry["agent"]["privileged"] is False
    assert outcome.entry["tier"] == "self-reported" and outcome.notes == ()
    # It cannot be reproduced here: the message says what to install.
    with pytest.raises(LeaderboardError, match=r"pip install 'their-dist==1\.2'"):
        submit(results, board, manifest=lb_manifest, reproduce=True)


# -- tiers ----------------------------------------------------------------------------------------
def test_plain_submit_is_self_reported_and_reproduce_is_reproduced(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    plain = submit(write_json(tmp_path / "a.json", docs["random0"]), board, manifest=lb_manifest)
    assert plain.entry["tier"] == "self-reported" and "reproduction" not in plain.entry
    again = submit(
        write_json(tmp_path / "b.json", docs["random10"]),
        board,
        manifest=lb_manifest,
        reproduce=True,
    )
    entry = again.entry
    assert entry["tier"] == "reproduced"
    assert entry["reproduction"]["records"] == len(docs["random10"]["episodes"])
    assert sorted(e["tier"] for e in _verified(board)) == ["reproduced", "self-reported"]
    # Both tiers are ranked together, by SR.
    rows = _section_entries(build_view(read_board(board)), "verified")
    assert rows[0]["rank"] == 1 and all(r["rank"] is not None for r in rows)
    assert [r["sr"] for r in rows] == sorted((r["sr"] for r in rows), reverse=True)
    assert {r["tier"] for r in rows} == {"reproduced", "self-reported"}


def test_reproducing_a_listed_result_upgrades_its_entry(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    results = write_json(tmp_path / "r.json", docs["random0"])
    submit(results, board, name="first", manifest=lb_manifest)
    with pytest.raises(LeaderboardError, match="submit it with --reproduce"):
        submit(results, board, manifest=lb_manifest)
    outcome = submit(results, board, manifest=lb_manifest, reproduce=True)
    assert outcome.upgraded and outcome.entry["tier"] == "reproduced"
    entries = _verified(board)
    assert len(entries) == 1 and entries[0]["name"] == "first"
    assert entries[0]["tier"] == "reproduced"
    before = board.read_bytes()
    with pytest.raises(LeaderboardError, match="already on the leaderboard"):
        submit(results, board, manifest=lb_manifest, reproduce=True)
    assert board.read_bytes() == before


def test_shortest_path_forgery_passes_plain_checks_but_not_reproduction(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    forged = forge_shortest_paths(docs["random0"])
    results = write_json(tmp_path / "forged.json", forged)
    dry = submit(results, board, manifest=lb_manifest, dry_run=True)
    assert dry.entry["sr"] == 1.0 and dry.entry["tier"] == "self-reported"
    before = board.read_bytes()
    with pytest.raises(LeaderboardError, match=r"not reproduced: .* first difference: episode '"):
        submit(results, board, manifest=lb_manifest, reproduce=True)
    assert board.read_bytes() == before


def test_boards_without_tiers_read_as_self_reported(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    submit(write_json(tmp_path / "r.json", docs["random0"]), board, manifest=lb_manifest)
    doc = read_board(board)
    for e in doc["entries"]:
        e.pop("tier", None)
        e.get("agent", {}).pop("privilege_from", None)
        e.get("agent", {}).pop("origin", None)
    old = write_json(tmp_path / "old.json", doc)
    view = build_view(read_board(old))  # still a valid board
    assert [e["tier"] for e in _section_entries(view, "verified")] == ["self-reported"]
    assert "self-reported" in render(view, "table")


# -- views ----------------------------------------------------------------------------------------
@pytest.fixture()
def tiered(tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, Doc]) -> Path:
    submit(
        write_json(tmp_path / "a.json", docs["random0"]),
        board,
        name="alpha",
        manifest=lb_manifest,
        reproduce=True,
    )
    beta = write_json(tmp_path / "b.json", docs["random10"])
    submit(beta, board, name="beta", manifest=lb_manifest)
    return board


def _row(text: str, name: str) -> str:
    return next(line for line in text.splitlines() if re.search(rf"\b{name}\b", line))


def test_every_view_shows_the_tier(tiered: Path) -> None:
    view = build_view(read_board(tiered))
    table = render(view, "table")
    header = next(line for line in table.splitlines() if line.startswith("rank"))
    assert header.split()[:5] == ["rank", "name", "agent", "tier", "SR"]
    assert "reproduced" in _row(table, "alpha") and "self-reported" in _row(table, "beta")
    md = render(view, "md")
    assert "| rank | name | agent | tier | SR |" in md
    assert "| reproduced |" in _row(md, "alpha") and "| self-reported |" in _row(md, "beta")
    data = json.loads(render(view, "json"))
    tiers = {e["name"]: e["tier"] for e in _section_entries(data, "verified")}
    assert tiers == {"alpha": "reproduced", "beta": "self-reported"}
    assert [t["tier"] for t in data["tiers"]] == ["evaluated", "reproduced", "self-reported"]
    page = render_html(view)
    payload = json.loads(page.split('id="board-data">', 1)[1].split("</script>", 1)[0])
    assert {e["name"]: e["tier"] for e in _section_entries(payload, "verified")} == tiers
    assert 'label: "tier"' in page and '"tier " + tier' in page  # the badge column
    assert "<em>reproduced</em>" in page and "<em>self-reported</em>" in page


def test_references_are_computed_for_every_track(
    tiered: Path, tmp_path: Path, lb_manifest: Manifest, docs: dict[str, Doc]
) -> None:
    """Both references come from the track's grid, budget and distances, not from the entries:
    an entry cannot change them, and reported rows (papers) get them too."""
    board = read_board(tiered)
    view = build_view(board)
    track = next(s for s in view["sections"] if s["kind"] == "verified")["tracks"][0]
    ref = track["reference"]
    # The random walk is exact and always there (PROTOCOL.md: 0.1446 at C=4, 5x5, B=10).
    assert ref["random_walk_sr"]["4"] == pytest.approx(0.1446, abs=5e-5)
    assert "random walk (exact) SR" in render(view, "table")
    stated = docs["random0"].get("reference", {}).get("blind_sr")
    assert stated and ref["blind_sr"] == {c: stated[c] for c in ref["blind_sr"]}
    assert ref["blind_exact"] is True
    tampered = copy.deepcopy(board)
    for e in tampered["entries"]:
        e.pop("reference", None)
        if e["kind"] == "verified":
            e["reference"] = {"blind_sr": {"4": 0.01}, "blind_sr_mean": 0.01}
    again = next(s for s in build_view(tampered)["sections"] if s["kind"] == "verified")
    assert again["tracks"][0]["reference"]["blind_sr"] == ref["blind_sr"]
    reported = next(s for s in view["sections"] if s["kind"] == "reported")["tracks"][0]
    t = reported["track"]
    if (t["grid"]["rows"], t["grid"]["cols"], t["budget"]) == (5, 5, 10):
        assert reported["reference"]["blind_sr_mean"] == pytest.approx(0.7967, abs=5e-5)
    assert "blind (exact) SR 0.7967" in render(view, "table")


def test_the_normalized_score_is_a_column_only_when_present(tiered: Path) -> None:
    board = read_board(tiered)
    for e in board["entries"]:
        e.pop("normalized", None)
    headers = [line for line in render(build_view(board), "md").splitlines() if "| tier |" in line]
    assert headers and all("norm." not in h for h in headers)
    for e in board["entries"]:
        if e["name"] == "alpha":
            e["normalized"] = -0.25
    md = render(build_view(board), "md")
    assert "| rank | name | agent | tier | SR | norm. |" in md
    assert "-0.2500" in _row(md, "alpha") and "| - |" in _row(md, "beta")
    assert "-0.2500" in _row(render(build_view(board), "table"), "alpha")


# -- CLI ------------------------------------------------------------------------------------------
def test_cli_submit_reproduce_prints_the_tier(
    tmp_path: Path,
    board: Path,
    lb_manifest_path: Path,
    docs: dict[str, Doc],
    capsys: pytest.CaptureFixture[str],
) -> None:
    common = ["--leaderboard", str(board), "--manifest", str(lb_manifest_path)]
    plain = write_json(tmp_path / "a.json", docs["random0"])
    assert main(["submit", str(plain), *common]) == 0
    assert "tier self-reported" in capsys.readouterr().out
    genuine = write_json(tmp_path / "b.json", docs["random10"])
    assert main(["submit", str(genuine), *common, "--reproduce"]) == 0
    out = capsys.readouterr().out
    n = len(docs["random10"]["episodes"])
    assert f"tier reproduced ({n} records identical on a re-run)" in out
    forged = write_json(tmp_path / "f.json", forge_shortest_paths(docs["random20"]))
    before = board.read_bytes()
    assert main(["submit", str(forged), *common, "--reproduce"]) == 1
    assert "not reproduced" in capsys.readouterr().err
    assert board.read_bytes() == before
    assert main(["submit", str(genuine), *common, "--checkpoint", "x"]) == 1
    assert "add --reproduce" in capsys.readouterr().err
