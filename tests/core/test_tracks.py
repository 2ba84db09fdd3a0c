"""Tracks: the search track's episodes, training tasks, blind reference, scoring, manifests, CLI."""

from __future__ import annotations

import itertools
import json
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from agl_bench.app.cli import main
from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid
from agl_bench.core.tracks import PAPER, SEARCH, get_track, track_from
from agl_bench.data.episodes import (
    TaskSampler,
    draw_area_episodes,
    draw_search_episodes,
    search_pair,
)
from agl_bench.data.manifest import Manifest, load_manifest, manifest_id
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.run.runner import run_agent
from agl_bench.score.reference import blind_reference, random_walk_pooled, random_walk_sr
from agl_bench.score.results import rescore
from agl_bench.score.scoring import score

SEARCH_SMALL = {"grid": 8, "n_train": 2, "n_val": 2, "n_test": 4, "cell_px": 16, "workers": 1}


@pytest.fixture(scope="session")
def search_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("search-manifests")
    path, created = SyntheticBuilder(track="search", **SEARCH_SMALL).build(root, progress=False)
    assert created
    return path


@pytest.fixture()
def search_manifest(search_path: Path) -> Manifest:
    return load_manifest(search_path)


# -- the tracks as data ----------------------------------------------------------------------------
def test_the_two_tracks() -> None:
    assert (PAPER.name, PAPER.version, PAPER.aggregation) == ("paper", 1, "mean-over-C")
    assert (PAPER.grid, PAPER.budget, PAPER.distances) == (Grid(5, 5), 10, (4, 5, 6, 7, 8))
    assert PAPER.budget_for(Grid(10, 10)) == 20
    assert PAPER.distances_for(Grid(10, 10)) == (12, 13, 14, 15, 16)
    assert (SEARCH.name, SEARCH.version, SEARCH.aggregation) == ("search", 1, "pooled")
    assert (SEARCH.grid, SEARCH.budget) == (Grid(8, 8), 14)
    assert SEARCH.distances == tuple(range(1, 15)) == Grid(8, 8).distances()
    assert SEARCH.budget == max(SEARCH.distances)  # the oracle reaches every goal
    assert list(SEARCH.bin_labels(SEARCH.distances)) == ["1-3", "4-6", "7-9", "10-14"]
    assert SEARCH.bin_labels((4, 5)) == {"4-6": (4, 5)}
    assert list(SEARCH.bin_labels(Grid(10, 10).distances())) == ["1-3", "4-6", "7-9", "10-18"]
    assert PAPER.bin_labels(PAPER.distances) == {}
    assert track_from(None) is PAPER and track_from({"grid": {}}) is PAPER
    assert track_from({"track": {"name": "search", "version": 1}}) is SEARCH
    with pytest.raises(AglError, match="Did you mean 'search'"):
        get_track("serach")
    with pytest.raises(AglError, match="search v2 is not known"):
        track_from({"track": {"name": "search", "version": 2}})


def test_pair_weights_are_the_episode_distributions() -> None:
    grid = Grid(4, 4)
    p = SEARCH.pair_weights(grid)
    assert p.sum() == pytest.approx(1.0) and np.all(np.diag(p) == 0)
    assert np.allclose(p[~np.eye(16, dtype=bool)], 1 / (16 * 15))  # uniform distinct pairs
    q = PAPER.pair_weights(grid, (2, 3))
    assert q.sum() == pytest.approx(1.0)
    for c in (2, 3):
        n_c = len(grid.pairs_at(c))
        rows, cols = np.divmod(np.arange(16), 4)
        d = np.abs(rows[:, None] - rows) + np.abs(cols[:, None] - cols)
        assert np.allclose(q[d == c], 1 / (2 * n_c))  # C uniform, then pairs uniform at C


# -- episodes --------------------------------------------------------------------------------------
def test_search_pairs_enumerate_every_ordered_pair_of_distinct_cells() -> None:
    grid = Grid(3, 4)
    n = grid.n_cells
    pairs = [search_pair(grid, i) for i in range(n * (n - 1))]
    assert len(set(pairs)) == n * (n - 1) and all(s != g for s, g in pairs)


def test_search_episodes_are_uniform_over_ordered_pairs() -> None:
    grid = Grid(3, 3)
    counts: dict[tuple[tuple[int, int], tuple[int, int]], int] = {}
    for a in range(4000):
        for e in draw_search_episodes(grid, f"a{a}", "test", k=5, seed=0):
            assert e.start != e.goal and e.distance == Grid.manhattan(e.start, e.goal)
            counts[(e.start, e.goal)] = counts.get((e.start, e.goal), 0) + 1
    assert len(counts) == 72  # every ordered pair of distinct cells occurs
    observed = np.array(list(counts.values()))
    assert stats.chisquare(observed).pvalue > 1e-3
    # On the track's grid: the goal is uniform over the area, the start too.
    grid8 = Grid(8, 8)
    eps = [e for a in range(3000) for e in draw_search_episodes(grid8, f"b{a}", "test")]
    for cells in ([e.goal for e in eps], [e.start for e in eps]):
        hist = np.bincount([r * 8 + c for r, c in cells], minlength=64)
        assert stats.chisquare(hist).pvalue > 1e-3


def test_search_episodes_are_deterministic_and_independent_of_other_areas() -> None:
    grid = Grid(8, 8)
    first = draw_search_episodes(grid, "syn8-0007", "test")
    assert first == draw_search_episodes(grid, "syn8-0007", "test")
    assert first != draw_search_episodes(grid, "syn8-0008", "test")
    assert first != draw_search_episodes(grid, "syn8-0007", "test", seed=1)
    assert [e.episode_id.split("/")[-1] for e in first] == ["0", "1", "2", "3", "4"]
    assert all(e.episode_id == f"test/syn8-0007/C{e.distance}/{i}" for i, e in enumerate(first))
    # A stream of its own: not the paper track's stream of any (area, C).
    paper = draw_area_episodes(grid, "syn8-0007", "test", (5,))
    assert [(e.start, e.goal) for e in paper] != [(e.start, e.goal) for e in first]


def test_builds_share_the_episodes_of_shared_areas(tmp_path: Path) -> None:
    """Independent draws (version 2); a balanced split is one design over all its areas."""
    old = {**SEARCH_SMALL, "version": 2}
    a, _ = SyntheticBuilder(track="search", **old).build(tmp_path / "a", progress=False)
    more = {**old, "n_test": 6}
    b, _ = SyntheticBuilder(track="search", **more).build(tmp_path / "b", progress=False)
    small, big = load_manifest(a).episodes("test"), load_manifest(b).episodes("test")
    assert big[: len(small)] == small and len(big) == 30


# -- training tasks --------------------------------------------------------------------------------
def test_paper_training_tasks_keep_their_random_draws() -> None:
    grid = Grid.square(5)
    old = TaskSampler(grid).sample_batch(np.random.default_rng(3), 500)
    new = TaskSampler.for_track(grid, PAPER).sample_batch(np.random.default_rng(3), 500)
    assert all(np.array_equal(x, y) for x, y in zip(old, new, strict=True))
    one = TaskSampler(grid).sample(np.random.default_rng(4))
    assert TaskSampler.for_track(grid, PAPER).sample(np.random.default_rng(4)) == one


def test_search_training_tasks_are_uniform_pairs() -> None:
    grid = Grid(3, 3)
    sampler = TaskSampler.for_track(grid, SEARCH)
    starts, goals = sampler.sample_batch(np.random.default_rng(0), 72 * 300)
    assert not (starts == goals).all(axis=1).any()
    keys = (starts[:, 0] * 3 + starts[:, 1]) * 9 + goals[:, 0] * 3 + goals[:, 1]
    counts = np.bincount(keys, minlength=81)
    assert stats.chisquare(counts[counts > 0]).pvalue > 1e-3 and (counts > 0).sum() == 72
    start, goal, distance = sampler.sample(np.random.default_rng(1))
    assert distance == Grid.manhattan(start, goal) > 0


def test_training_worlds_and_walks_take_the_tracks_sampler() -> None:
    from agl_bench.agents.gomaa.gasp import sample_walks
    from agl_bench.agents.training import VectorWorld

    grid = Grid(8, 8)
    cells = np.zeros((2, 8, 8, 4), dtype=np.float32)
    sampler = TaskSampler.for_track(grid, SEARCH)
    world = VectorWorld(cells, cells, grid, 14, 64, np.random.default_rng(0), sampler=sampler)
    assert world.sampler is sampler
    walks = sample_walks(cells, cells, grid, 13, 16, np.random.default_rng(0), sampler=sampler)
    ref = sampler.sample_batch(np.random.default_rng(0), 16)
    assert np.array_equal(walks["positions"][:, 0], ref[0])
    assert np.array_equal(walks["goals"], ref[1])
    paper = sample_walks(cells, cells, grid, 13, 16, np.random.default_rng(0))
    assert np.array_equal(
        paper["goals"], TaskSampler(grid).sample_batch(np.random.default_rng(0), 16)[1]
    )


# -- the blind reference ---------------------------------------------------------------------------
def _brute_force(grid: Grid, budget: int, weight: np.ndarray) -> tuple[Fraction, dict]:
    """Every one of the 4^B action sequences from every start: the optimum of the pair-weight
    objective (exact fractions) and, per start, the first optimal sequence of valid moves."""
    total = Fraction(int(weight.sum()))
    best_total = Fraction(0)
    first: dict[int, tuple[int, ...]] = {}
    for s in range(grid.n_cells):
        best, best_valid, best_seq = -1, -1, None
        for seq in itertools.product(range(4), repeat=budget):
            row, col = grid.coords(s)
            cells, valid = set(), True
            for a in seq:
                row, col, ok = grid.move(row, col, a)
                valid &= ok
                cells.add(row * grid.cols + col)
            value = sum(int(weight[s, g]) for g in cells if g != s)
            best = max(best, value)
            if valid and value > best_valid:
                best_valid, best_seq = value, seq
        assert best_valid == best and best_seq is not None
        best_total += best
        first[s] = best_seq
    return best_total / total, first


@pytest.mark.parametrize(
    ("rows", "cols", "budget", "distances"),
    [(3, 3, 3, None), (3, 3, 5, None), (2, 4, 6, None), (3, 4, 5, (3, 5)), (3, 3, 4, (2, 4))],
)
def test_the_search_blind_reference_equals_brute_force(
    rows: int, cols: int, budget: int, distances: tuple[int, ...] | None
) -> None:
    grid = Grid(rows, cols)
    dist = distances or grid.distances()
    n = grid.n_cells
    r, c = np.divmod(np.arange(n), cols)
    d = np.abs(r[:, None] - r) + np.abs(c[:, None] - c)
    exact, first = _brute_force(grid, budget, np.isin(d, dist).astype(int))
    ref = blind_reference(grid, budget, dist, objective="pooled")
    assert ref.exact and ref.upper is None
    assert ref.mean == pytest.approx(float(exact), abs=1e-12)
    assert ref.actions == first  # ties: the first optimal valid sequence in action order
    for cc in dist:
        assert ref.hits[cc] == round(ref.sr[cc] * ref.pairs[cc])


def test_any_pair_weight_matrix_equals_brute_force() -> None:
    grid = Grid(3, 3)
    weight = np.random.default_rng(0).integers(0, 5, size=(9, 9))
    np.fill_diagonal(weight, 0)
    exact, _ = _brute_force(grid, 4, weight)
    ref = blind_reference(grid, 4, weights=weight)
    assert ref.exact and ref.objective == "weights"
    assert ref.mean == pytest.approx(float(exact), abs=1e-12)
    # The paper track's own weights as a matrix give the paper track's optimum.
    paper = blind_reference(Grid(5, 5), 10)
    as_matrix = blind_reference(Grid(5, 5), 10, weights=PAPER.pair_weights(Grid(5, 5)))
    assert as_matrix.mean == pytest.approx(paper.mean, abs=1e-9)


def test_the_search_blind_reference_is_14_of_63_and_proven() -> None:
    ref = blind_reference(Grid(8, 8), 14, track=SEARCH)
    assert ref.exact and ref.objective == "pooled" and "bounds meet" in ref.method
    assert ref.mean == pytest.approx(14 / 63, abs=1e-12)
    for s in range(64):  # every start covers B distinct cells: a self-avoiding walk
        assert len(ref.covered(s) - {s}) == 14
    bins = ref.bin_sr(SEARCH.bin_labels(SEARCH.distances))
    assert {k: round(v, 4) for k, v in bins.items()} == {
        "1-3": 0.2608,
        "4-6": 0.1962,
        "7-9": 0.2054,
        "10-14": 0.2821,
    }
    weights = [ref.pairs[c] for c in SEARCH.distances]
    assert float(np.dot(weights, [ref.sr[c] for c in SEARCH.distances]) / 4032) == pytest.approx(
        14 / 63
    )
    assert round(random_walk_pooled(Grid(8, 8), 14, SEARCH.distances), 4) == 0.1304
    walk = random_walk_sr(Grid(8, 8), 14)
    pooled = sum(walk[c] * ref.pairs[c] for c in walk) / 4032
    assert random_walk_pooled(Grid(8, 8), 14, SEARCH.distances) == pytest.approx(pooled)


def test_paper_blind_reference_is_unchanged_by_the_generalisation() -> None:
    ref = blind_reference(Grid(5, 5), 10)
    assert ref.objective == "mean-over-C" and ref.exact
    assert {c: round(v, 4) for c, v in ref.sr.items()} == {
        4: 0.4833,
        5: 0.6,
        6: 0.9,
        7: 1.0,
        8: 1.0,
    }
    assert ref.mean == sum(ref.sr.values()) / 5
    assert blind_reference(Grid(5, 5), 10, track=PAPER).sr == ref.sr


# -- manifests -------------------------------------------------------------------------------------
def test_a_paper_manifest_is_written_exactly_as_before_tracks(tmp_path: Path) -> None:
    """The default (paper) build path writes what it wrote before tracks existed: no track
    field, the same builder parameters, the same episode and area files (their sha256 were
    taken before the change; images are compared by the shipped-table test's full hash)."""
    builder = SyntheticBuilder(
        grid=5, n_train=2, n_val=1, n_test=2, cell_px=16, workers=1, version=2
    )
    path, _ = builder.build(tmp_path, progress=False)
    doc = json.loads((path / "manifest.json").read_text())
    assert doc["id"] == "synthetic-5x5-v2" == path.name
    assert doc["protocol"] == {"version": 1, "seed": 0, "k": 5, "distances": [4, 5, 6, 7, 8]}
    assert doc["builder"]["params"] == {
        "grid": 5,
        "n_train": 2,
        "n_val": 1,
        "n_test": 2,
        "cell_px": 16,
        "world_seed": 0,
        "protocol_seed": 0,
        "k": 5,
        "version": 2,  # the manifest version: 2 since the world's bytes are portable
    }
    assert doc["files"]["episodes/test.jsonl"] == (
        "19fb332550ae01ec3963760ac40c2984cdcc183cc342a41786958ec18d3de061"
    )
    assert doc["files"]["episodes/val.jsonl"] == (
        "ddeeecb86d88f3be5d7db6d45af44663eb3a6dd4978eefed1a2c818524783f4a"
    )
    assert doc["files"]["areas/test.jsonl"] == (
        "c1f0accc5263d8b6433ac8118f65826c798d1f35976130360fa117c3531966b1"
    )
    assert load_manifest(path).track is PAPER
    defaults = SyntheticBuilder()  # version 3: balanced val / test, 48 areas each
    assert (defaults.grid, defaults.n_train, defaults.n_val, defaults.n_test) == (5, 300, 48, 48)
    assert (defaults.world, defaults.cell_px, defaults.k, defaults.design) == (
        "v1",
        64,
        5,
        "balanced",
    )
    assert "track" not in defaults.params() and "world" not in defaults.params()
    assert defaults.params()["design"] == "balanced"
    v2 = SyntheticBuilder(version=2)
    assert (v2.n_train, v2.n_val, v2.n_test, v2.design) == (300, 50, 50, "independent")
    assert SyntheticBuilder(grid=10).n_train == 100


def test_a_search_manifest_records_its_track(search_manifest: Manifest) -> None:
    m = search_manifest
    assert m.id == "synthetic-search-8x8-v3" == manifest_id("synthetic", Grid(8, 8), 3, "search")
    assert m.track is SEARCH and m.doc["protocol"]["track"] == {"name": "search", "version": 1}
    assert m.distances == SEARCH.distances and m.grid == Grid(8, 8)
    params = m.doc["builder"]["params"]
    assert (params["track"], params["world"]) == ("search", "v2")
    assert m.splits["test"].n_episodes == 4 * 8 and m.splits["val"].n_episodes == 2 * 8
    for e in m.episodes("test"):
        assert e.start != e.goal and e.distance == Grid.manhattan(e.start, e.goal)
    from agl_bench.data.episodes import draw_balanced_split

    ids = list(m.areas("test"))
    expected = draw_balanced_split(SEARCH, m.grid, ids, "test", SEARCH.distances, 8, 0)
    assert m.episodes("test") == expected
    assert len({(e.start, e.goal) for e in expected}) == len(expected)  # 32 of 4,032 pairs
    defaults = SyntheticBuilder(track="search")
    assert (defaults.grid, defaults.n_train, defaults.n_val, defaults.n_test) == (8, 400, 504, 504)
    assert (defaults.world, defaults.k, defaults.design, defaults.version) == (
        "v2",
        8,
        "balanced",
        3,
    )
    v2 = SyntheticBuilder(track="search", version=2)  # the earlier default, as it was built
    assert (v2.n_train, v2.n_val, v2.n_test, v2.k, v2.design) == (400, 100, 500, 5, "independent")
    assert "design" not in v2.params() and v2.params()["k"] == 5


def test_the_world_flag(tmp_path: Path) -> None:
    v1 = SyntheticBuilder(track="search", world="v1", **SEARCH_SMALL)
    assert v1.params()["world"] == "v1"
    with pytest.raises(AglError, match="world"):
        SyntheticBuilder(world="v3")
    path, _ = v1.build(tmp_path, progress=False)
    images = {k: v for k, v in load_manifest(path).doc["files"].items() if k.startswith("images/")}
    v2_path, _ = SyntheticBuilder(track="search", **SEARCH_SMALL).build(
        tmp_path / "v2", progress=False
    )
    v2_images = {
        k: v for k, v in load_manifest(v2_path).doc["files"].items() if k.startswith("images/")
    }
    assert images.keys() == v2_images.keys() and images != v2_images


def test_the_default_search_id_builds_on_first_use(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from agl_bench.data import datasets

    def tiny(grid: Grid, track: object = PAPER, version: int = 3) -> SyntheticBuilder:
        name = getattr(track, "name", "paper")
        return SyntheticBuilder(
            grid=grid.rows,
            track=name,
            n_train=1,
            n_val=1,
            n_test=2,
            cell_px=16,
            workers=1,
            version=version,
        )

    monkeypatch.setattr(datasets, "default_builder", tiny)
    m = datasets.resolve_manifest("synthetic-search-8x8-v3", quiet=True)
    assert m.id == "synthetic-search-8x8-v3" and m.track is SEARCH
    assert m.doc["protocol"]["design"] == "balanced"
    old = datasets.resolve_manifest("synthetic-search-8x8-v2", quiet=True)  # still built by id
    assert old.id == "synthetic-search-8x8-v2" and "design" not in old.doc["builder"]["params"]
    assert datasets.resolve_manifest(None, quiet=True, track=SEARCH).path == m.path
    code = main(
        [
            "run",
            "--agent",
            "random",
            "--track",
            "search",
            "--quiet",
            "--trials",
            "1",
            "--out",
            str(m.path.parent / "r.json"),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0 and "track search v1" in out and "B=14," in out and "pooled" in out
    code = main(["run", "--agent", "random", "--manifest", str(m.path), "--track", "paper"])
    assert code == 1 and "--track paper, but manifest" in capsys.readouterr().err


# -- scoring and results ---------------------------------------------------------------------------
def test_run_on_a_search_manifest_pools_and_rescores(search_manifest: Manifest) -> None:
    doc = run_agent("random", search_manifest, trials=2)
    assert doc["protocol"]["track"] == {"name": "search", "version": 1}
    assert doc["protocol"]["budget"] == 14
    m = doc["metrics"]
    records = doc["episodes"]
    assert m["aggregation"] == "pooled" and m["n"] == len(records) == 2 * 32
    assert m["sr"] == round(sum(r["success"] for r in records) / len(records), 6)
    assert m["sr_ci_low"] <= m["sr"] <= m["sr_ci_high"]
    order = ["1-3", "4-6", "7-9", "10-14"]
    assert list(m["per_bin"]) == [b for b in order if b in m["per_bin"]]
    assert sum(b["n"] for b in m["per_bin"].values()) == m["n"]
    assert sum(b["successes"] for b in m["per_bin"].values()) == m["successes"]
    ref = doc["reference"]
    assert ref["blind_sr_pooled"] == round(14 / 63, 6) and ref["blind_exact"] is True
    assert "blind_sr_mean" not in ref and ref["random_walk_sr_pooled"] == 0.130413
    # Normalized against the larger of the exact and the evaluated-episode blind optimum; on 32
    # episodes a blind path per start can cover every goal, and then it is undefined.
    against = ref["normalized_against"]["pooled"]
    assert against == max(ref["blind_sr_pooled"], ref["blind_sr_evaluated_pooled"])
    if against < 1:
        norm = (m["sr"] - against) / (1 - against)
        assert m["normalized"] == pytest.approx(norm, abs=1e-6)
    else:
        assert m["normalized"] is None
    for t in m["trials"]:
        trial = [r["success"] for r in records if r["trial"] == t["trial"]]
        assert t["sr"] == round(sum(trial) / len(trial), 6)
    assert rescore(doc) == m


def test_the_blind_agent_plays_the_search_tracks_optimum(search_manifest: Manifest) -> None:
    doc = run_agent("blind", search_manifest)
    assert doc["agent"]["config"]["objective"] == "pooled"
    assert doc["metrics"]["sr"] == doc["reference"]["blind_sr_episodes_pooled"]


def test_paper_metrics_are_unchanged_by_the_track_argument(manifest: Manifest) -> None:
    doc = run_agent("random", manifest, trials=2)
    assert doc["protocol"]["track"] == {"name": "paper", "version": 1}
    against = doc["reference"]["normalized_against"]
    blind, mean = against["sr"], against["mean"]
    plain = score(doc["episodes"], doc["protocol"]["distances"], blind=blind, blind_mean=mean)
    assert plain == doc["metrics"] == rescore(doc)
    again = score(
        doc["episodes"], doc["protocol"]["distances"], blind=blind, blind_mean=mean, track=PAPER
    )
    assert again == plain
    assert "per_bin" not in plain and "aggregation" not in plain
    old = {k: v for k, v in doc["protocol"].items() if k != "track"}
    assert rescore({**doc, "protocol": old}) == plain  # a file from before tracks: the paper's


def test_the_default_test_split_gives_tight_pooled_intervals() -> None:
    """The version 3 test split, 504 areas x 8 balanced episodes, SR 0.5 with an area effect
    (area SR ~ Beta, sd 0.15): the 95 % interval of the pooled SR is at most +-0.03 (measured
    0.0195; version 2's 500 x 5 gave 0.023)."""
    from agl_bench.data.episodes import draw_balanced_split

    rng = np.random.default_rng(0)
    a = 0.5 * (0.25 / 0.15**2 - 1)
    grid = Grid(8, 8)
    ids = [f"syn8-{i:04d}" for i in range(504)]
    by_area: dict[str, list[Any]] = {}
    for e in draw_balanced_split(SEARCH, grid, ids, "test", SEARCH.distances, k=8):
        by_area.setdefault(e.area_id, []).append(e)
    assert sum(len(v) for v in by_area.values()) == 4032
    records = []
    for i in ids:
        p = rng.beta(a, a)
        for e in by_area[i]:
            ok = bool(rng.random() < p)
            records.append(
                {
                    "episode_id": e.episode_id,
                    "area_id": e.area_id,
                    "distance": e.distance,
                    "success": ok,
                    "steps": e.distance if ok else 14,
                    "final_distance": 0 if ok else 1,
                    "trial": 0,
                }
            )
    m = score(records, SEARCH.distances, track=SEARCH)
    half = (m["sr_ci_high"] - m["sr_ci_low"]) / 2
    assert 0.015 < half <= 0.03


def test_tables_and_plots_name_the_track(
    search_manifest: Manifest, manifest: Manifest, tmp_path: Path
) -> None:
    from agl_bench.score.render import plot_sr
    from agl_bench.score.tables import header_line, results_table

    doc = run_agent("random", search_manifest, trials=1)
    text = results_table(doc)
    assert "pooled" in text and "1-3" in text and "0.2222" in text and "0.1304" in text
    assert "track search v1" in header_line(doc) and "not the track's" not in header_line(doc)
    longer = run_agent("random", search_manifest, trials=1, budget=20)
    assert "B=20 (not the track's B=14)" in header_line(longer)
    out = tmp_path / "bins.png"
    plot_sr(
        out,
        [doc, longer],
        doc["reference"]["random_walk_sr_bins"],
        doc["reference"]["blind_sr_bins"],
    )
    assert out.stat().st_size > 1000
    paper = run_agent("random", manifest, trials=1)
    assert "track paper v1" in header_line(paper)
    with pytest.raises(AglError, match="different tracks"):
        plot_sr(tmp_path / "mixed.png", [doc, paper])


def test_cli_reference_for_the_search_track(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reference", "blind", "--track", "search"]) == 0
    out = capsys.readouterr().out
    assert "8x8, B=14" in out and "exact" in out and "0.2222" in out and "10-14" in out
    assert main(["reference", "random", "--track", "search"]) == 0
    out = capsys.readouterr().out
    assert "0.1304" in out and "0.3347" in out
    assert main(["reference", "blind", "--track", "search", "--grid", "4"]) == 0
    assert "4x4, B=6" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["random", "blind"])
def test_the_agent_checker_on_a_search_manifest(search_manifest: Manifest, name: str) -> None:
    """On the search track the blank-world bound is the pooled blind optimum (14/63 on 8x8)."""
    from agl_bench.agents import make_agent
    from agl_bench.run.check import check_agent

    report = check_agent(make_agent(name), search_manifest, budget=14, episodes=40)
    assert report.ok, report.failures()
    leak = next(r for r in report.results if r.name == "no-leak")
    assert "exact 0.2222" in leak.message


def test_evaluate_and_the_checker_take_the_tracks_budget(search_manifest: Manifest) -> None:
    """Without a budget, ``evaluate`` and ``check_agent`` run the manifest's track's: B = 14 on
    the search track's 8 x 8 (they once ran B = 10 and the paper rule's B = 16)."""
    from agl_bench.agents import make_agent
    from agl_bench.run.check import check_agent
    from agl_bench.run.evaluate import evaluate

    run = evaluate(make_agent("random"), search_manifest, trials=1)
    assert max(r["steps"] for r in run.records) == 14
    assert any(not r["success"] for r in run.records)  # some ran out of their 14 steps
    report = check_agent(make_agent("blind"), search_manifest, episodes=32)
    leak = next(r for r in report.results if r.name == "no-leak")
    assert report.ok and "exact 0.2222" in leak.message  # 14 / 63: the bound of B = 14
