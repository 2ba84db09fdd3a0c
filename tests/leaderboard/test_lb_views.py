"""Views: ranking, sections kept apart, filters, escaping, and the CLI commands."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import write_json

from agl_bench.app.cli import build_parser, main
from agl_bench.core.errors import LeaderboardError, NotFoundError
from agl_bench.data.manifest import Manifest
from agl_bench.leaderboard.board import read_board, serialise
from agl_bench.leaderboard.html import render_html, script_json
from agl_bench.leaderboard.submit import submit
from agl_bench.leaderboard.views import build_view, md_escape, plain, ranked, render

INJECTION = '<img src=x onerror="window.__pwned=1"><script>window.__pwned=1</script>'


@pytest.fixture()
def filled(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> Path:
    """A board with three verified random runs, the oracle, and the reported rows."""
    for key, name in (("random0", "alpha"), ("random10", "beta"), ("random20", "gamma|pipe")):
        submit(
            write_json(tmp_path / f"{key}.json", docs[key]), board, name=name, manifest=lb_manifest
        )
    submit(write_json(tmp_path / "o.json", docs["oracle"]), board, manifest=lb_manifest)
    return board


def _with_injection(board_path: Path) -> dict[str, Any]:
    board = read_board(board_path)
    entry = copy.deepcopy(next(e for e in board["entries"] if e["name"] == "alpha"))
    entry.update(id="v-" + "f" * 16, name=INJECTION, results_sha256="f" * 64)
    entry["agent"]["name"] = INJECTION
    board["entries"].append(entry)
    return board


def test_ranking_is_by_mean_sr_with_shared_ranks() -> None:
    rows = [
        {"id": "a", "name": "a", "sr": 0.2},
        {"id": "b", "name": "b", "sr": 0.5},
        {"id": "c", "name": "c", "sr": 0.2},
        {"id": "d", "name": "d", "sr": 0.1},
    ]
    out = ranked(rows)
    assert [(r["id"], r["rank"]) for r in out] == [("b", 1), ("a", 2), ("c", 2), ("d", 4)]
    assert all(r["rank"] is None for r in ranked(rows, with_rank=False))


def test_view_keeps_sections_apart(filled: Path) -> None:
    view = build_view(read_board(filled))
    kinds = [s["kind"] for s in view["sections"]]
    assert kinds == ["verified", "privileged", "reported"]
    sections = {s["kind"]: s for s in view["sections"]}
    verified = [e for t in sections["verified"]["tracks"] for e in t["entries"]]
    privileged = [e for t in sections["privileged"]["tracks"] for e in t["entries"]]
    reported = [e for t in sections["reported"]["tracks"] for e in t["entries"]]
    assert {e["kind"] for e in verified} == {"verified"} and len(verified) == 3
    assert [e["agent"]["name"] for e in privileged] == ["oracle"]
    assert privileged[0]["rank"] is None
    assert {e["kind"] for e in reported} == {"reported"} and len(reported) == 28
    srs = [e["sr"] for e in verified]
    assert srs == sorted(srs, reverse=True)
    assert verified[0]["rank"] == 1


def test_filters(filled: Path) -> None:
    board = read_board(filled)
    masa = build_view(board, dataset="masa")
    counts = {s["kind"]: sum(len(t["entries"]) for t in s["tracks"]) for s in masa["sections"]}
    assert counts == {"verified": 0, "privileged": 0, "reported": 8}
    text = build_view(board, modality="text")
    labels = [t["label"] for s in text["sections"] for t in s["tracks"]]
    assert labels == ["MM-GAG, test split, 5x5 grid, B=10, text goals, paper track v1"]
    mine = build_view(board, dataset="synthetic-5x5-v9")
    assert sum(len(t["entries"]) for s in mine["sections"] for t in s["tracks"]) == 4
    with pytest.raises(LeaderboardError, match="Did you mean 'Masa'"):
        build_view(board, dataset="mas")
    with pytest.raises(NotFoundError, match="unknown modality 'smell'"):
        build_view(board, modality="smell")


def test_table_view(filled: Path) -> None:
    text = render(build_view(read_board(filled)), "table")
    verified = text.index("== VERIFIED")
    privileged = text.index("== PRIVILEGED")
    reported = text.index("== REPORTED")
    assert verified < privileged < reported
    block = text[verified:privileged]
    assert "synthetic-5x5-v9, test split, 5x5 grid, B=10, aerial goals" in block
    assert re.search(r"C=4 .* C=8", block)
    assert re.search(r"\d\.\d{3} \[\d\.\d{3}, \d\.\d{3}\]", block)  # per-C SR with interval
    assert "oracle" in text[privileged:reported] and "oracle" not in block
    assert "GOMAA-Geo" in text[reported:] and "GOMAA-Geo" not in text[:reported]
    assert "[1] Sarkar, Sastry, Pirinen, Zhang, Jacobs, Vorobeychik (2024)" in text


def test_table_view_makes_control_characters_visible() -> None:
    assert plain("a\x1b[31mred\u202e") == "a\\u001b[31mred\\u202e"


def test_markdown_view_escapes_pipes_and_markup(filled: Path) -> None:
    md = render(build_view(_with_injection(filled)), "md")
    assert "## Verified" in md and "## Privileged (not ranked)" in md and "## Reported" in md
    assert md.index("## Verified") < md.index("## Reported")
    assert "gamma\\|pipe" in md
    assert "<img" not in md and "<script" not in md
    assert '&lt;img src=x onerror="window.\\_\\_pwned=1"&gt;' in md
    for line in md.splitlines():  # every table row keeps its column count
        if line.startswith("| ") and "alpha" in line:
            cells = re.split(r"(?<!\\)\|", line)
            header = next(h for h in md.splitlines() if h.startswith("| rank | name | agent"))
            assert len(cells) == len(header.split("|"))
    assert md_escape("a|b*c_<d>&") == "a\\|b\\*c\\_&lt;d&gt;&amp;"


def test_json_view_is_deterministic_and_ranked(filled: Path) -> None:
    view = build_view(read_board(filled))
    first, second = render(view, "json"), render(build_view(read_board(filled)), "json")
    assert first == second
    data = json.loads(first)
    assert data["leaderboard_schema_version"] == 1
    assert data["sections"][0]["tracks"][0]["entries"][0]["rank"] == 1


def test_html_is_one_self_contained_file_with_everything_escaped(filled: Path) -> None:
    page = render_html(build_view(_with_injection(filled)))
    assert page.startswith("<!DOCTYPE html>")
    assert INJECTION not in page
    assert "<img" not in page
    # Only the page's own two script elements; the data one is inert JSON.
    assert page.count("<script") == 2 and '<script type="application/json"' in page
    assert "\\u003cimg src=x onerror=" in page
    assert not re.search(r"(src|href)=\"?(https?:)?//", page)  # nothing loaded from outside
    assert "Content-Security-Policy" in page and "script-src 'sha256-" in page
    assert "innerHTML" not in page and "textContent" in page
    payload = page.split('id="board-data">', 1)[1].split("</script>", 1)[0]
    assert json.loads(payload)["sections"][0]["kind"] == "verified"


def test_script_json_escapes_what_could_end_the_element() -> None:
    text = script_json({"name": "</script><!--&\u2028"})
    assert "<" not in text and ">" not in text and "&" not in text and "\u2028" not in text
    assert json.loads(text) == {"name": "</script><!--&\u2028"}


# -- CLI ------------------------------------------------------------------------------------------
def test_cli_submit_and_leaderboard(
    tmp_path: Path,
    lb_manifest_path: Path,
    docs: dict[str, dict[str, Any]],
    capsys: pytest.CaptureFixture[str],
) -> None:
    board = tmp_path / "b.json"
    results = write_json(tmp_path / "r.json", docs["random0"])
    common = ["--leaderboard", str(board)]
    assert main(["submit", str(results), *common, "--manifest", str(lb_manifest_path)]) == 1
    assert "not a dataset version this leaderboard knows" in capsys.readouterr().err
    assert not board.exists()
    assert main(["submit", "--register-manifest", str(lb_manifest_path), *common]) == 0
    assert "registered" in capsys.readouterr().out
    args = ["submit", str(results), *common, "--manifest", str(lb_manifest_path)]
    assert main([*args, "--name", "cli run", "--dry-run"]) == 0
    assert "dry run, nothing written" in capsys.readouterr().out
    assert main([*args, "--name", "cli run"]) == 0
    assert "accepted: 'cli run'" in capsys.readouterr().out
    before = board.read_bytes()
    assert main([*args, "--name", "again"]) == 1
    assert "already on the leaderboard" in capsys.readouterr().err
    assert main([*args, "--name", "a/b"]) == 1
    assert board.read_bytes() == before

    assert main(["leaderboard", *common]) == 0
    out = capsys.readouterr().out
    assert "cli run" in out and "GOMAA-Geo" in out
    for fmt, marker in (("md", "## Verified"), ("json", '"sections"'), ("html", "<!DOCTYPE")):
        target = tmp_path / f"board.{fmt}"
        assert main(["leaderboard", *common, "--format", fmt, "--out", str(target)]) == 0
        assert marker in target.read_text(encoding="utf-8")
    capsys.readouterr()
    assert main(["leaderboard", *common, "--dataset", "nowhere"]) == 1
    assert "no entry of the leaderboard has dataset='nowhere'" in capsys.readouterr().err
    assert main(["leaderboard", "--leaderboard", str(tmp_path / "none.json")]) == 1


def test_cli_submit_needs_a_results_file_or_a_manifest(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["submit"]) == 1
    assert "give a results file" in capsys.readouterr().err


def test_cli_help_has_examples() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ("submit", "leaderboard"):
        text = sub.choices[name].format_help()  # type: ignore[attr-defined]
        assert "examples:" in text and f"agl-bench {name}" in text


def test_board_bytes_are_canonical(filled: Path) -> None:
    assert filled.read_bytes() == serialise(read_board(filled))
