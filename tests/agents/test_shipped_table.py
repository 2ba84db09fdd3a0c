"""The shipped checkpoints still give the paper track's results table (and the belief agents'
paper-track rows), as docs/results/README.md shows it.

`python scripts/paper_tables.py` writes `docs/results/paper_tables.json`; that page's agents x C
table is copied from it. Here the default world is built from scratch (as a user's first run does),
every agent of that table is evaluated with its shipped checkpoint, and each SR(C) must come out as
the table states. The world and the encoder's vectors are the same bytes on every CPU; the learned
agents' float32 networks are not (docs/protocol.md, "Reproducibility"), and the margin of 0.01 per C
(12 of 1,250 records) leaves room for another CPU's kernels flipping a few sampled actions; it is
far below the gaps that page discusses.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
TABLE = ROOT / "docs" / "results" / "paper_tables.json"
MARGIN_PER_C = 0.01
MARGIN_MEAN = 0.005


@pytest.fixture(scope="module")
def fresh_home(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data home in which the default world is built from scratch, once for this module."""
    return tmp_path_factory.mktemp("fresh-home")


@pytest.mark.slow
def test_a_fresh_install_builds_the_released_world_and_submits_to_the_packaged_board(
    fresh_home: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The README's first command, then a submission to the packaged board, as a new user does
    them: the world built here is the one the board knows, so no warning and an accepted entry."""
    from agl_bench.app.cli import main
    from agl_bench.data.datasets import reference_hashes, resolve_manifest

    monkeypatch.setenv("AGL_BENCH_HOME", str(fresh_home))
    assert main(["run", "--agent", "random"]) == 0
    err = capsys.readouterr().err
    assert "this release builds" not in err, err
    manifest = resolve_manifest(None, quiet=True)
    assert manifest.sha256 == reference_hashes()[manifest.id], (
        f"the default world built here ({manifest.sha256[:12]}) is not the one the packaged board "
        f"knows ({reference_hashes()[manifest.id][:12]})"
    )
    assert main(["submit", "results.json", "--name", "fresh install", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["action"] == "accepted" and out["written"] and out["tier"] == "self-reported"


@pytest.mark.skipif(not TABLE.is_file(), reason="docs/results/paper_tables.json is not in the tree")
@pytest.mark.slow
def test_shipped_checkpoints_reproduce_the_readme_table(
    fresh_home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("torch")
    from agl_bench.agents import make_agent
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.run.evaluate import evaluate

    monkeypatch.setenv("AGL_BENCH_HOME", str(fresh_home))
    doc = json.loads(TABLE.read_text(encoding="utf-8"))
    manifest = resolve_manifest(None, quiet=True)  # the default world, built from scratch
    assert manifest.sha256 == doc["manifest_sha256"], (
        f"the default world built here has sha256 {manifest.sha256[:12]}, the table was made on "
        f"{doc['manifest_sha256'][:12]}: re-run `python scripts/paper_tables.py`"
    )
    problems: list[str] = []
    checked = 0
    for name, stated in doc["main"].items():
        if stated is None:
            continue
        agent = make_agent(name)
        trials = doc["trials"] if agent.stochastic else 1
        # The table was made with the public salt (scripts/paper_tables.py), so re-made with it.
        run = evaluate(agent, manifest, split="test", trials=trials, salt="")
        per_c: dict[str, list[bool]] = {}
        for r in run.records:
            per_c.setdefault(str(r["distance"]), []).append(bool(r["success"]))
        got: dict[str, Any] = {c: sum(v) / len(v) for c, v in per_c.items()}
        for c, want in stated["per_distance"].items():
            if abs(got[c] - want["sr"]) > MARGIN_PER_C:
                problems.append(f"{name} C={c}: {got[c]:.4f}, the table says {want['sr']:.4f}")
        mean = sum(got.values()) / len(got)
        if abs(mean - stated["sr"]) > MARGIN_MEAN:
            problems.append(f"{name} mean: {mean:.4f}, the table says {stated['sr']:.4f}")
        checked += 1
    assert checked >= 6, f"only {checked} agents in the table"
    # The belief agents' paper-track rows (docs/results/belief_tables.json), on the same world.
    belief = ROOT / "docs" / "results" / "belief_tables.json"
    if belief.is_file():
        paper = json.loads(belief.read_text(encoding="utf-8"))["tracks"].get("paper")
        assert paper is not None and paper["manifest_sha256"] == manifest.sha256, (
            "docs/results/belief_tables.json was made on another world: re-run "
            "`python scripts/belief_tables.py`"
        )
        for name in ("belief", "belief-noprior", "belief-nolikelihood", "belief-greedy"):
            stated = paper["agents"][name]
            run = evaluate(make_agent(name), manifest, split="test", budget=10, trials=1, salt="")
            per_c = {}
            for r in run.records:
                per_c.setdefault(str(r["distance"]), []).append(bool(r["success"]))
            got = {c: sum(v) / len(v) for c, v in per_c.items()}
            for c, want in stated["per_distance"].items():
                if abs(got[c] - want["sr"]) > MARGIN_PER_C:
                    problems.append(f"{name} C={c}: {got[c]:.4f}, the table says {want['sr']:.4f}")
            if abs(sum(got.values()) / len(got) - stated["sr"]) > MARGIN_MEAN:
                problems.append(f"{name} mean: the table says {stated['sr']:.4f}")
    assert not problems, "; ".join(problems)
