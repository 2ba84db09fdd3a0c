"""The exact blind reference: the protocol's table, brute force, bounds, the agent, CLI, tables."""

from __future__ import annotations

import itertools
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from agl_bench.agents import make_agent
from agl_bench.app.cli import main
from agl_bench.core.protocol import Grid, default_distances
from agl_bench.core.specs import Episode
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.run.evaluate import evaluate
from agl_bench.score.reference import (
    blind_episode_sr,
    blind_reference,
    blind_sr,
    normalized,
    reference_section,
)
from agl_bench.score.tables import blind_of, results_table

PROTOCOL_TABLE = {4: 0.4833, 5: 0.6000, 6: 0.9000, 7: 1.0000, 8: 1.0000}


def test_matches_the_protocol_table_and_is_quick() -> None:
    t0 = time.perf_counter()
    ref = blind_reference(Grid.square(5), 10, (4, 5, 6, 7, 8), beam=255)  # not cached yet
    assert time.perf_counter() - t0 < 5.0
    assert ref.exact and ref.upper is None and ref.upper_mean is None
    assert {c: round(v, 4) for c, v in ref.sr.items()} == PROTOCOL_TABLE
    assert round(ref.mean, 4) == 0.7967
    assert blind_sr(Grid.square(5), 10) == ref.sr  # default distances: the protocol's set
    assert all(len(seq) == 10 for seq in ref.actions.values()) and len(ref.actions) == 25


def _brute_force(grid: Grid, budget: int, distances: tuple[int, ...]) -> tuple[Fraction, dict]:
    """Every one of the 4^B action sequences from every start, in exact fractions, with no
    search, pruning or deduplication. Returns the optimal mean SR and, per start, the first
    optimal sequence among those that never make an invalid move (the documented tie-break)."""
    n_pairs = {c: len(grid.pairs_at(c)) for c in distances}
    total = Fraction(0)
    first: dict[int, tuple[int, ...]] = {}
    for s in range(grid.n_cells):
        s_rc = grid.coords(s)
        best, best_valid, best_seq = Fraction(-1), Fraction(-1), None
        for seq in itertools.product(range(4), repeat=budget):
            row, col = s_rc
            cells, valid = set(), True
            for a in seq:
                row, col, ok = grid.move(row, col, a)
                valid &= ok
                cells.add((row, col))
            value = sum(
                (
                    Fraction(1, len(distances) * n_pairs[d])
                    for g in cells
                    if (d := Grid.manhattan(s_rc, g)) in n_pairs
                ),
                Fraction(0),
            )
            best = max(best, value)
            if valid and value > best_valid:
                best_valid, best_seq = value, seq
        assert best_valid == best  # an invalid move never helps
        total += best
        assert best_seq is not None
        first[s] = best_seq
    return total, first


@pytest.mark.parametrize(
    ("rows", "cols", "budget", "distances"),
    [(3, 3, 4, None), (3, 4, 5, None), (4, 3, 5, (2, 4)), (2, 5, 4, (1, 3, 5))],
)
def test_equals_brute_force_over_every_action_sequence(
    rows: int, cols: int, budget: int, distances: tuple[int, ...] | None
) -> None:
    grid = Grid(rows, cols)
    dist = distances or default_distances(rows, cols)
    exact, first = _brute_force(grid, budget, dist)
    ref = blind_reference(grid, budget, dist)
    assert ref.exact
    assert ref.mean == pytest.approx(float(exact), abs=1e-12)
    assert ref.actions == first  # ties: the first optimal valid sequence in action order
    # The per-C split is that of the chosen paths, over all pairs at each C.
    for c in dist:
        pairs = grid.pairs_at(c)
        starts = pairs[:, 0] * cols + pairs[:, 1]
        goals = pairs[:, 2] * cols + pairs[:, 3]
        assert ref.sr[c] == pytest.approx(blind_episode_sr(ref, grid, starts, goals), abs=1e-12)


@pytest.mark.parametrize(
    ("grid", "budget", "max_states"),
    [(Grid.square(5), 10, 0), (Grid.square(5), 10, 3000), (Grid(3, 4), 5, 40), (Grid(4, 4), 6, 0)],
)
def test_the_bound_brackets_the_exact_value(grid: Grid, budget: int, max_states: int) -> None:
    exact = blind_reference(grid, budget)
    bound = blind_reference(grid, budget, max_states=max_states, beam=2)
    assert exact.exact and not bound.exact
    assert bound.upper is not None and bound.upper_mean is not None
    assert "bound" in bound.method
    assert bound.mean <= exact.mean + 1e-12 <= bound.upper_mean + 2e-12
    for c in exact.sr:
        assert bound.upper[c] >= exact.sr[c] - 1e-12  # no blind policy exceeds upper[C]
        assert bound.upper[c] >= bound.sr[c] - 1e-12
    # The lower bound is a real policy: its paths achieve exactly what it reports.
    for c in bound.sr:
        pairs = grid.pairs_at(c)
        starts = pairs[:, 0] * grid.cols + pairs[:, 1]
        goals = pairs[:, 2] * grid.cols + pairs[:, 3]
        assert bound.sr[c] == pytest.approx(blind_episode_sr(bound, grid, starts, goals))


def test_ten_by_ten_is_exact_and_quick() -> None:
    t0 = time.perf_counter()
    ref = blind_reference(Grid.square(10), 20, (12, 13, 14, 15, 16))
    assert time.perf_counter() - t0 < 20.0
    assert ref.exact
    rounded = {c: round(v, 4) for c, v in ref.sr.items()}
    assert rounded == {12: 0.5238, 13: 0.6250, 14: 0.7714, 15: 0.9500, 16: 1.0}
    assert round(ref.mean, 4) == 0.7740


def test_normalized() -> None:
    assert normalized(0.8, 0.6) == pytest.approx(0.5)
    assert normalized(0.6, 0.6) == 0.0
    assert normalized(1.0, 0.2) == 1.0
    assert normalized(0.1, 0.6) == pytest.approx(-1.25)
    assert normalized(1.0, 1.0) is None


def test_episode_sr_counts_goals_on_the_path() -> None:
    grid = Grid.square(5)
    ref = blind_reference(grid, 10)
    start = 0
    on = sorted(ref.covered(start) - {start})
    off = sorted(set(range(25)) - ref.covered(start) - {start})
    assert blind_episode_sr(ref, grid, np.array([start] * len(on)), np.array(on)) == 1.0
    if off:
        assert blind_episode_sr(ref, grid, np.array([start] * len(off)), np.array(off)) == 0.0


@pytest.fixture(scope="module")
def manifest4(tmp_path_factory: pytest.TempPathFactory) -> Manifest:
    root = tmp_path_factory.mktemp("manifests4")
    builder = SyntheticBuilder(grid=4, n_train=1, n_val=1, n_test=2, cell_px=16)
    path, _ = builder.build(root, progress=False)
    return load_manifest(path)


def _all_pairs(manifest: Manifest, distances: tuple[int, ...]) -> list[Episode]:
    """Every ordered pair at every C once: with SR averaged per C, this list is the
    distribution (C uniform, pairs uniform at each C)."""
    areas = list(manifest.areas("test"))
    out = []
    for c in distances:
        for i, (sr, sc, gr, gc) in enumerate(manifest.grid.pairs_at(c).tolist()):
            area = areas[i % len(areas)]
            out.append(Episode(f"all/{c}/{i}", area, (sr, sc), (gr, gc), c))
    return out


@pytest.mark.parametrize("mode", ["batched", "gym"])
def test_the_blind_agent_achieves_the_reference(manifest4: Manifest, mode: str) -> None:
    grid, budget = manifest4.grid, 6
    distances = default_distances(grid.rows, grid.cols)
    episodes = _all_pairs(manifest4, distances)
    agent = make_agent("blind")
    assert not agent.privileged and not agent.stochastic
    run = evaluate(
        agent, manifest4, budget=budget, distances=distances, episodes=episodes, mode=mode
    )
    ref = blind_reference(grid, budget, distances)
    assert ref.exact
    by_id = {e.episode_id: e for e in episodes}
    measured = {}
    for c in distances:
        records = [r for r in run.records if r["distance"] == c]
        assert len(records) == len(grid.pairs_at(c))
        measured[c] = np.mean([r["success"] for r in records])
    assert measured == pytest.approx(ref.sr, abs=1e-12)
    assert np.mean(list(measured.values())) == pytest.approx(ref.mean, abs=1e-12)
    for r in run.records:  # per episode: success iff the goal lies on the start's path
        e = by_id[r["episode_id"]]
        start, goal = grid.index(*e.start), grid.index(*e.goal)
        predicted = blind_episode_sr(ref, grid, np.array([start]), np.array([goal]))
        assert r["success"] == bool(predicted)
        if not r["success"]:
            assert r["path"][1:] == [int(k) for k in _path(grid, start, ref.actions[start])]


def _path(grid: Grid, start: int, actions: tuple[int, ...]) -> list[int]:
    row, col = grid.coords(start)
    cells = []
    for a in actions:
        row, col, _ = grid.move(row, col, a)
        cells.append(grid.index(row, col))
    return cells


def test_reference_section_has_every_key() -> None:
    grid = Grid.square(5)
    episodes = [Episode("e0", "a", (0, 0), (4, 4), 8), Episode("e1", "a", (0, 0), (0, 4), 4)]
    section = reference_section(grid, 10, (4, 8), episodes)
    for key in (
        "random_walk_sr",
        "random_walk_sr_episodes",
        "blind_sr",
        "blind_sr_mean",
        "blind_exact",
        "blind_upper",
        "blind_sr_episodes",
        "blind_method",
        "note",
    ):
        assert key in section, key
    assert set(section["blind_sr"]) == {"4", "8"} and section["blind_exact"] is True
    assert section["blind_upper"] is None
    ref = blind_reference(grid, 10, (4, 8))
    for c, goal in (("8", 24), ("4", 4)):
        assert section["blind_sr_episodes"][c] == float(goal in ref.covered(0))


def _doc(sr: dict[int, float], with_blind: bool) -> dict:
    grid = Grid.square(5)
    reference: dict = {"random_walk_sr": {str(c): 0.1 for c in sr}}
    if with_blind:
        reference = reference_section(grid, 10, tuple(sr), [])
    per = {
        str(c): {
            "sr": v,
            "n": 10,
            "ci_low": 0.0,
            "ci_high": 1.0,
            "spl": 0.5,
            "mean_steps_success": 5.0,
            "mean_final_distance_failure": 2.0,
        }
        for c, v in sr.items()
    }
    return {
        "protocol": {"grid": {"rows": 5, "cols": 5}, "budget": 10, "distances": list(sr)},
        "metrics": {"per_distance": per, "n": 10 * len(sr), "sr": 0.5, "spl": 0.5},
        "reference": reference,
    }


@pytest.mark.parametrize("with_blind", [True, False])
def test_results_table_shows_blind_and_normalized(with_blind: bool) -> None:
    doc = _doc({4: 0.7, 5: 0.6, 6: 0.9, 7: 1.0, 8: 1.0}, with_blind)  # old files too
    assert blind_of(doc)["sr"]["4"] == pytest.approx(0.483333, abs=1e-6)
    text = results_table(doc)
    assert "blind (exact)" in text and "norm." in text and "95% CI" in text
    assert "0.4833" in text and "0.6000" in text
    row4 = next(line for line in text.splitlines() if line.startswith("4 "))
    assert f"{(0.7 - 0.483333) / (1 - 0.483333):.3f}" in row4
    row8 = next(line for line in text.splitlines() if line.startswith("8 "))
    assert row8.rstrip().endswith("-")  # blind = 1: undefined
    mean_row = next(line for line in text.splitlines() if line.startswith("mean"))
    # The normalized mean over every C: (mean SR - mean blind) / (1 - mean blind), the mean SR
    # being the document's (0.5), not a mean over the C where blind < 1.
    expected = (0.5 - 0.796667) / (1 - 0.796667)
    assert f"{expected:.3f}" in mean_row
    assert "normalized mean" in text and "blind (these episodes)" in text


def test_results_table_takes_normalized_and_ci_method_from_metrics() -> None:
    doc = _doc({4: 0.7, 5: 0.6, 6: 0.9, 7: 1.0, 8: 1.0}, True)
    doc["metrics"]["per_distance"]["4"]["normalized"] = 0.123456
    doc["metrics"]["ci_method"] = "some interval method"
    text = results_table(doc)
    assert "0.123" in text and "95% CI: some interval method" in text


def test_cli_prints_the_blind_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reference", "blind", "--grid", "5", "--budget", "10"]) == 0
    out = capsys.readouterr().out
    assert "exact" in out
    for value in (*(f"{v:.4f}" for v in PROTOCOL_TABLE.values()), "0.7967"):
        assert value in out
    assert main(["reference", "blind", "--grid", "5", "--distances", "4-6"]) == 0
    rows = [line.split()[0] for line in capsys.readouterr().out.splitlines() if line[:1].isdigit()]
    assert rows == ["4", "5", "6"]


def test_cli_labels_a_bound(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reference", "blind", "--grid", "5", "--max-states", "0"]) == 0
    out = capsys.readouterr().out
    assert "bound" in out and "upper" in out and "lower" in out and "0.7967" in out


def test_cli_reference_without_agent_shows_both_examples(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["reference"]) == 2
    out = capsys.readouterr().out
    assert "agl-bench reference random" in out and "agl-bench reference blind" in out
    assert main(["reference", "blindd"]) == 1
    assert "Did you mean 'blind'" in capsys.readouterr().err


def test_plot_draws_the_blind_line(tmp_path: Path) -> None:
    from agl_bench.score.render import plot_sr

    doc = _doc({4: 0.7, 5: 0.6, 6: 0.9, 7: 1.0, 8: 1.0}, True)
    doc["agent"] = {"name": "x"}
    doc["dataset"] = {"manifest_id": "m", "split": "test"}
    doc["protocol"]["modality"] = "aerial"
    out = tmp_path / "sr.png"
    plot_sr(out, [doc], doc["reference"]["random_walk_sr"], blind_of(doc)["sr"])
    assert out.stat().st_size > 1000


def test_pruning_changes_nothing() -> None:
    from agl_bench.score.reference import _best_paths, _Problem, _search

    grid = Grid.square(5)
    prob = _Problem(grid, 10, (4, 5, 6, 7, 8))
    level, history, done = _search(prob, None, None, 10**9)  # duplicate removal only
    assert done == 10
    best, paths = _best_paths(prob, level, history)
    ref = blind_reference(grid, 10)
    assert paths == [ref.actions[s] for s in range(25)]
    assert float(best.sum()) / (prob.scale * 5) == pytest.approx(ref.mean, abs=1e-12)
