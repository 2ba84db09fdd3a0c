"""The leaderboard keeps protocol tracks apart: a search-track and a paper-track entry."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import write_json

from agl_bench.core.errors import LeaderboardError
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.leaderboard.board import read_board
from agl_bench.leaderboard.submit import register_manifest, submit
from agl_bench.leaderboard.views import build_view, render
from agl_bench.run.runner import run_agent


@pytest.fixture(scope="session")
def search_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("lb-search")
    # Version 3 keeps the tiny manifest's id apart from the default synthetic-search-8x8-v2
    # (which would be built on first use).
    builder = SyntheticBuilder(
        track="search", grid=8, n_train=1, n_val=1, n_test=3, cell_px=16, workers=1, version=9
    )
    path, _ = builder.build(root, progress=False)
    return path


@pytest.fixture(scope="session")
def search_doc(search_path: Path) -> dict[str, Any]:
    return dict(run_agent("random", load_manifest(search_path), trials=2))


def test_search_and_paper_entries_stay_in_their_own_tracks(
    tmp_path: Path,
    board: Path,
    docs: dict[str, dict[str, Any]],
    lb_manifest: Manifest,
    search_path: Path,
    search_doc: dict[str, Any],
) -> None:
    m = load_manifest(search_path)
    register_manifest(m, board)
    search = submit(write_json(tmp_path / "s.json", search_doc), board, "searcher", m)
    paper = submit(write_json(tmp_path / "p.json", docs["random0"]), board, "paperer", lb_manifest)
    assert search.entry["track"]["protocol_track"] == {"name": "search", "version": 1}
    assert paper.entry["track"]["protocol_track"] == {"name": "paper", "version": 1}
    assert (search.rank, search.of, paper.rank, paper.of) == (1, 1, 1, 1)
    assert search.entry["sr"] == search_doc["metrics"]["sr"]  # the pooled SR
    assert set(search.entry["per_bin"]) == set(search_doc["metrics"]["per_bin"])

    view = build_view(read_board(board))
    verified = next(s for s in view["sections"] if s["kind"] == "verified")
    labels = {t["label"]: t for t in verified["tracks"]}
    assert len(labels) == 2
    s_track = next(t for label, t in labels.items() if label.endswith("search track v1"))
    p_track = next(t for label, t in labels.items() if label.endswith("paper track v1"))
    assert [e["name"] for e in s_track["entries"]] == ["searcher"]
    assert [e["name"] for e in p_track["entries"]] == ["paperer"]
    assert s_track["track"]["bins"] == ["1-3", "4-6", "7-9", "10-14"]
    assert s_track["reference"]["blind_sr_pooled"] == round(14 / 63, 6)
    assert s_track["reference"]["random_walk_sr_pooled"] == 0.130413
    assert p_track["reference"]["blind_sr_mean"] == 0.796667
    for fmt in ("table", "md", "html", "json"):
        text = render(view, fmt)
        assert "search track v1" in text and "paper track v1" in text
    table = render(view, "table")
    assert "SR (pooled)" in table and "C=10-14" in table and "0.2222 pooled" in table


def test_a_results_track_must_be_the_manifests(
    tmp_path: Path, board: Path, search_path: Path, search_doc: dict[str, Any]
) -> None:
    m = load_manifest(search_path)
    register_manifest(m, board)
    doc = copy.deepcopy(search_doc)
    doc["protocol"]["track"] = {"name": "paper", "version": 1}
    with pytest.raises(LeaderboardError, match=r"protocol\.track is paper v1, but manifest"):
        submit(write_json(tmp_path / "edited.json", doc), board, manifest=m)
    doc = copy.deepcopy(search_doc)
    del doc["protocol"]["track"]  # no track: a paper-track run, which this manifest is not
    with pytest.raises(LeaderboardError, match="holds search v1-track episodes"):
        submit(write_json(tmp_path / "untracked.json", doc), board, manifest=m)
    doc = copy.deepcopy(search_doc)
    doc["reference"]["blind_sr_pooled"] = 0.5
    with pytest.raises(LeaderboardError, match="not the exact blind reference of this track"):
        submit(write_json(tmp_path / "blind.json", doc), board, manifest=m)
    doc = copy.deepcopy(search_doc)
    doc["metrics"]["sr"] = round(doc["metrics"]["sr"] + 0.01, 6)
    with pytest.raises(LeaderboardError, match=r"metrics\.sr states"):
        submit(write_json(tmp_path / "sr.json", doc), board, manifest=m)
