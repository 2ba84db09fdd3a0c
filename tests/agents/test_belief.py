"""Belief search: the planner (exact on small grids), the posterior, the prior-only ablation
against the exact blind optimum, training, both evaluator paths and the posterior picture."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from agent_helpers import TINY_OPTIONS, TinyEncoder

from agl_bench.agents import make_agent
from agl_bench.agents.belief.model import (
    Posterior,
    offset_marginal,
    offset_table,
    track_prior,
    uniform_prior,
)
from agl_bench.agents.belief.planner import PathPlanner
from agl_bench.agents.training import TrainJob, train_agent
from agl_bench.core.errors import AglError, CheckpointError, TrainingError
from agl_bench.core.protocol import Grid
from agl_bench.core.tracks import PAPER, SEARCH
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.run.check import all_pair_episodes, check_agent
from agl_bench.run.evaluate import evaluate
from agl_bench.score.reference import blind_reference, neighbours

TINY = TINY_OPTIONS["belief"]


# -- the planner -----------------------------------------------------------------------------------
def _brute_force(grid: Grid, mass: np.ndarray, start: int, horizon: int) -> float:
    """The most mass any sequence of ``horizon`` valid moves from ``start`` collects."""
    nbr = neighbours(grid)
    best = 0.0
    for seq in itertools.product(range(4), repeat=horizon):
        cell, covered, ok = start, set(), True
        for a in seq:
            cell = int(nbr[cell, a])
            if cell < 0:
                ok = False
                break
            covered.add(cell)
        if ok:
            best = max(best, float(mass[sorted(covered)].sum()))
    return best


def _value_of_first_move(grid: Grid, mass: np.ndarray, start: int, action: int, h: int) -> float:
    nbr = neighbours(grid)
    nxt = int(nbr[start, action])
    assert nxt >= 0
    rest = mass.copy()
    gained = rest[nxt]
    rest[nxt] = 0.0
    return gained + (_brute_force(grid, rest, nxt, h - 1) if h > 1 else 0.0)


@pytest.mark.parametrize("horizon", [1, 2, 3, 5])
def test_exact_planner_finds_the_best_path(horizon: int) -> None:
    grid = Grid(3, 4)
    rng = np.random.default_rng(horizon)
    mass = rng.random((6, grid.n_cells)) ** 3
    starts = rng.integers(grid.n_cells, size=6)
    mass[np.arange(6), starts] = 0.0
    actions, values = PathPlanner(grid, beam=0).plan(mass, starts, horizon)
    for k in range(6):
        best = _brute_force(grid, mass[k], int(starts[k]), horizon)
        assert values[k] == pytest.approx(best, abs=1e-12)
        # the first move it returns starts a path that reaches that best value
        got = _value_of_first_move(grid, mass[k], int(starts[k]), int(actions[k]), horizon)
        assert got == pytest.approx(best, abs=1e-12)


def test_exact_planner_on_a_grid_of_more_than_64_cells() -> None:
    """Covered sets take two uint64 words on 9 x 9."""
    grid = Grid(9, 9)
    rng = np.random.default_rng(4)
    mass = rng.random((5, grid.n_cells)) ** 3
    starts = np.array([0, 40, 63, 64, 80])  # on both sides of bit 64
    mass[np.arange(5), starts] = 0.0
    planner = PathPlanner(grid, beam=0)
    assert planner.words == 2
    actions, values = planner.plan(mass, starts, 4)
    for k in range(5):
        best = _brute_force(grid, mass[k], int(starts[k]), 4)
        assert values[k] == pytest.approx(best, abs=1e-12)
        got = _value_of_first_move(grid, mass[k], int(starts[k]), int(actions[k]), 4)
        assert got == pytest.approx(best, abs=1e-12)


def test_beam_planner_never_beats_the_exact_one_and_rows_are_independent() -> None:
    grid = Grid(5, 5)
    rng = np.random.default_rng(0)
    mass = rng.random((40, grid.n_cells)) ** 4
    starts = rng.integers(grid.n_cells, size=40)
    mass[np.arange(40), starts] = 0.0
    _, exact = PathPlanner(grid, beam=0).plan(mass, starts, 6)
    beam = PathPlanner(grid, beam=8)
    a8, v8 = beam.plan(mass, starts, 6)
    assert (v8 <= exact + 1e-12).all()
    # measured on these masses: mean 0.995 of the exact value, worst 0.86 (margins below)
    assert (v8 / exact).mean() >= 0.98 and (v8 >= 0.8 * exact).all()
    # an episode's plan does not depend on which others share its batch
    for k in (0, 7, 39):
        a1, v1 = beam.plan(mass[k : k + 1], starts[k : k + 1], 6)
        assert (a1[0], v1[0]) == (a8[k], v8[k])
    ra, rv = beam.plan(mass[::-1], starts[::-1], 6)
    assert (ra[::-1] == a8).all() and (rv[::-1] == v8).all()


def test_exact_planner_refuses_a_search_too_large_for_memory() -> None:
    from agl_bench.core.errors import AglError

    grid = Grid(8, 8)
    mass = np.random.default_rng(0).random((64, 64))
    with pytest.raises(AglError, match="use a beam"):
        PathPlanner(grid, beam=0).plan(mass, np.arange(64), 14)


def test_planner_moves_are_valid_even_without_mass() -> None:
    grid = Grid(4, 4)
    nbr = neighbours(grid)
    starts = np.arange(grid.n_cells)
    actions, values = PathPlanner(grid).plan(np.zeros((16, 16)), starts, 3)
    assert (nbr[starts, actions] >= 0).all() and (values == 0).all()


# -- the model -------------------------------------------------------------------------------------
def test_prior_is_the_tracks_pair_distribution_and_offsets_are_consistent() -> None:
    grid = PAPER.grid
    prior = track_prior(grid, "paper")
    weights = PAPER.pair_weights(grid)
    assert np.allclose(prior, weights / weights.sum(axis=1, keepdims=True))
    rows, cols = np.divmod(np.arange(grid.n_cells), grid.cols)
    dist = np.abs(rows[:, None] - rows) + np.abs(cols[:, None] - cols)
    assert (prior[dist < 4] == 0).all() and np.allclose(prior.sum(axis=1), 1.0)
    search = track_prior(SEARCH.grid, "search")
    assert np.allclose(search, uniform_prior(SEARCH.grid))
    off = offset_table(grid)
    assert off[0, 24] == (4 + 4) * 9 + (4 + 4) and off[24, 0] == 0 and off[12, 12] == 4 * 9 + 4
    pi = offset_marginal(grid)
    assert pi[4 * 9 + 4] == 0 and pi.sum() == pytest.approx(1.0)


def test_posterior_zeroes_visited_cells_and_counts_a_cell_once() -> None:
    grid = Grid(4, 4)
    post = Posterior(grid, uniform_prior(grid), np.array([0, 5]))
    m = post.mass(np.arange(2))
    assert m[0, 0] == 0 and m[1, 5] == 0 and np.allclose(m.sum(axis=1), 1.0)
    log_q = np.log(np.full((1, 49), 1 / 49))
    log_q[0, 3 * 7 + 3 + 1] = np.log(0.5)  # "the goal is one cell to the east"
    first = post.visit(np.array([0]), np.array([1]))
    assert first.tolist() == [True]
    post.update(np.array([0]), np.array([1]), log_q, 1.0)
    m = post.mass(np.array([0]))[0]
    assert m[1] == 0 and m.argmax() == 2
    assert post.visit(np.array([0]), np.array([1])).tolist() == [False]  # no second evidence


# -- the prior-only ablation is the blind optimum --------------------------------------------------
@pytest.fixture(scope="module")
def search_manifest(tmp_path_factory: pytest.TempPathFactory) -> Manifest:
    root = tmp_path_factory.mktemp("belief-search")
    builder = SyntheticBuilder(
        track="search", grid=8, n_train=3, n_val=2, n_test=2, cell_px=16, workers=1
    )
    path, _ = builder.build(root, progress=False)
    return load_manifest(path)


def test_prior_only_belief_equals_the_exact_blind_optimum_on_the_paper_track(
    tiny_manifest: Manifest,
) -> None:
    """Over every ordered pair (the paper track's distribution itself) the prior-only agent's
    mean SR is the blind optimum's exactly: the planner's check."""
    episodes = all_pair_episodes(tiny_manifest, "test", PAPER.distances)
    agent = make_agent("belief-nolikelihood")
    run = evaluate(agent, tiny_manifest, split="test", budget=10, episodes=episodes)
    per_c = {
        c: np.mean([r["success"] for r in run.records if r["distance"] == c])
        for c in PAPER.distances
    }
    ref = blind_reference(PAPER.grid, 10, PAPER.distances)
    assert ref.exact
    assert np.mean(list(per_c.values())) == pytest.approx(ref.mean, abs=1e-12)


def test_prior_only_belief_equals_the_exact_blind_optimum_on_the_search_track(
    search_manifest: Manifest,
) -> None:
    episodes = all_pair_episodes(search_manifest, "test", SEARCH.distances)
    agent = make_agent("belief-nolikelihood")
    run = evaluate(agent, search_manifest, split="test", budget=14, episodes=episodes)
    assert len(run.records) == 64 * 63
    sr = np.mean([r["success"] for r in run.records])
    assert sr == pytest.approx(14 / 63, abs=1e-12)


def test_prior_only_belief_takes_no_checkpoint() -> None:
    with pytest.raises(CheckpointError, match="uses no model"):
        make_agent("belief-nolikelihood", checkpoint="somewhere")


@pytest.mark.parametrize(
    "kwargs",
    [{"beam": -1}, {"beam": 2.5}, {"beam": True}, {"temperature": "hot"}, {"temperature": -1}],
)
def test_bad_settings_are_refused_with_a_message(kwargs: dict[str, Any]) -> None:
    """The wrong kind is refused before the agent is built (the constructor's annotations), a bad
    value of the right kind by the agent itself."""
    with pytest.raises(AglError, match=r"(beam|temperature)(=\S+)? must"):
        make_agent("belief-nolikelihood", **kwargs)


# -- training and the learned agents ---------------------------------------------------------------
def _train(manifest: Manifest, out: Path, steps: int = 30, **options: Any) -> dict[str, Any]:
    job = TrainJob(
        agent="belief",
        manifest=manifest,
        out=out,
        steps=steps,
        seed=0,
        encoder=TinyEncoder(),  # type: ignore[arg-type]
        eval_every=steps,
        progress=False,
        options={**TINY, **options},
        budget=10,
    )
    return train_agent(job)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, tiny_manifest_path: Path) -> Path:
    out = tmp_path_factory.mktemp("belief") / "belief"
    _train(load_manifest(tiny_manifest_path), out)
    return out


def test_training_writes_a_checkpoint_with_the_temperature_chosen_on_val(trained: Path) -> None:
    config = json.loads((trained / "config.json").read_text())
    assert config["agent"] == "belief"
    assert config["model"]["temperature"] in (0.5, 1.0)
    assert set(config["train"]["temperature_val_sr"]) == {"0.5", "1.0"}
    assert config["train"]["split_trained"] == "train"
    assert config["train"]["split_selected"] == "val"
    assert (trained / "model.safetensors").is_file()


def test_unknown_training_options_are_refused(tiny_manifest: Manifest, tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match="unknown belief option"):
        _train(tiny_manifest, tmp_path / "x", lern_rate=1.0)
    with pytest.raises(TrainingError, match="goal_noise"):
        _train(tiny_manifest, tmp_path / "y", goal_noise=-1.0)


def test_goal_noise_trains(tiny_manifest: Manifest, tmp_path: Path) -> None:
    record = _train(tiny_manifest, tmp_path / "noisy", steps=10, goal_noise=0.5)
    assert record["options"]["goal_noise"] == 0.5


@pytest.mark.parametrize(
    "name", ["belief", "belief-noprior", "belief-greedy", "belief-nolikelihood"]
)
def test_the_agent_checker_passes(name: str, trained: Path, tiny_manifest: Manifest) -> None:
    kwargs: dict[str, Any] = {} if name == "belief-nolikelihood" else {"checkpoint": str(trained)}
    agent = make_agent(name, encoder=TinyEncoder(), **kwargs)
    report = check_agent(agent, tiny_manifest, budget=10, episodes=30, gym_episodes=8)
    assert report.ok, report.failures()
    assert {r.name: r.status for r in report.results}["no-leak"] == "pass"


@pytest.mark.slow
def test_records_do_not_depend_on_batch_size_or_order(
    trained: Path, tiny_manifest: Manifest
) -> None:
    agent = make_agent("belief", checkpoint=str(trained), encoder=TinyEncoder())
    episodes = all_pair_episodes(tiny_manifest, "test", (2, 4, 6))
    whole = evaluate(agent, tiny_manifest, split="test", budget=10, episodes=episodes)
    for batch_size in (7, 1):
        run = evaluate(
            agent, tiny_manifest, split="test", budget=10, episodes=episodes, batch_size=batch_size
        )
        assert run.records == whole.records, batch_size
    backwards = evaluate(agent, tiny_manifest, split="test", budget=10, episodes=episodes[::-1])
    by_id = {r["episode_id"]: r for r in backwards.records}
    assert all(by_id[r["episode_id"]] == r for r in whole.records)
    # the distance set is a rule of the run (it shapes the prior): the same for this subset
    some = episodes[::9]
    gym = evaluate(
        agent,
        tiny_manifest,
        split="test",
        budget=10,
        distances=(2, 4, 6),
        episodes=some,
        mode="gym",
        batch_size=1,
    )
    assert gym.records == whole.records[::9]


def test_every_variant_differs_where_it_should(trained: Path, tiny_manifest: Manifest) -> None:
    paths = {}
    for name in ("belief", "belief-noprior", "belief-greedy", "belief-nolikelihood"):
        kwargs: dict[str, Any] = (
            {} if name == "belief-nolikelihood" else {"checkpoint": str(trained)}
        )
        agent = make_agent(name, encoder=TinyEncoder(), **kwargs)
        run = evaluate(agent, tiny_manifest, split="test", budget=10)
        paths[name] = [r["path"] for r in run.records]
        assert agent.config()["planner"] == (
            "greedy-mode" if name == "belief-greedy" else "best-path"
        )
    assert paths["belief"] != paths["belief-noprior"]
    assert paths["belief"] != paths["belief-greedy"]
    assert paths["belief"] != paths["belief-nolikelihood"]


def test_a_checkpoint_of_another_grid_or_agent_is_refused(
    trained: Path, search_manifest: Manifest, tmp_path: Path
) -> None:
    agent = make_agent("belief", checkpoint=str(trained), encoder=TinyEncoder())
    with pytest.raises(CheckpointError, match="5x5 grid"):
        evaluate(agent, search_manifest, split="test", budget=14)
    other = tmp_path / "other"
    other.mkdir()
    config = json.loads((trained / "config.json").read_text())
    (other / "config.json").write_text(json.dumps({**config, "agent": "ppo"}))
    (other / "model.safetensors").write_bytes((trained / "model.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match="not a belief agent"):
        make_agent("belief", checkpoint=str(other))


def test_render_draws_the_posterior_of_a_run(
    trained: Path, tiny_manifest: Manifest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from agl_bench.agents.belief.render import posterior_frames, save_posterior_png
    from agl_bench.data.areas import AreaStore

    agent = make_agent("belief", checkpoint=str(trained), encoder=TinyEncoder())
    episode = next(iter(tiny_manifest.episodes("test")))
    record, frames = posterior_frames(agent, tiny_manifest, "test", episode, 10)
    assert len(frames) == record["steps"]
    assert [cell for cell, _ in frames] == record["path"][: len(frames)]
    for k, (_, mass) in enumerate(frames):
        assert mass.sum() == pytest.approx(1.0)
        assert (mass[record["path"][: k + 1]] == 0).all()  # visited cells hold no mass
    store = AreaStore(tiny_manifest)
    out = tmp_path / "posterior.png"
    save_posterior_png(
        out, store.image(episode.area_id), tiny_manifest.grid, record, episode, frames, "t"
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


class _SmallBatchRounding(TinyEncoder):
    """A tiny encoder whose numbers, like a CPU convolution's, depend on the batch size: a batch
    of fewer than 16 rows rounds each vector a little differently."""

    def encode_aerial(self, patches: np.ndarray) -> np.ndarray:
        out = super().encode_aerial(patches)
        return out + (1e-3 if len(patches) < 16 else 0.0)


def test_gym_loop_encodes_a_patch_as_the_cache_does(tiny_manifest: Manifest) -> None:
    from agl_bench.agents._features import Featuriser, as_cached
    from agl_bench.data.areas import AreaStore

    encoder = _SmallBatchRounding()
    feats = Featuriser(encoder, tiny_manifest.grid, 10, "aerial")
    area = next(iter(tiny_manifest.areas("test")))
    cells = AreaStore(tiny_manifest).cells(area)
    flat = cells.reshape(-1, *cells.shape[2:])
    cached = as_cached(encoder.encode_aerial(flat))  # how the cache computes an area
    obs = {"patch": flat[7], "goal": flat[3], "position": np.array([1, 2]), "step": 0}
    row = feats.single(obs)[0]
    d = encoder.dim
    assert np.array_equal(row[:d], cached[7]) and np.array_equal(row[d : 2 * d], cached[3])


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    from agl_bench.app.cli import main

    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_render_posterior_from_the_command_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert _cli(capsys, "build", "--areas", "3,2,3", "--cell-px", "24", "--quiet")[0] == 0
    results = tmp_path / "nolik.json"
    code, _, err = _cli(
        capsys, "run", "--agent", "belief-nolikelihood", "--out", str(results), "--quiet"
    )
    assert code == 0, err
    doc = json.loads(results.read_text())
    episode = doc["episodes"][0]["episode_id"]
    png = tmp_path / "posterior.png"
    code, out, err = _cli(
        capsys, "render", str(results), "--episode", episode, "--posterior", "--out", str(png)
    )
    assert code == 0, err
    assert png.read_bytes()[:4] == b"\x89PNG" and "steps of the posterior" in out
    other = tmp_path / "random.json"
    assert _cli(capsys, "run", "--agent", "random", "--out", str(other), "--quiet")[0] == 0
    code, _, err = _cli(
        capsys, "render", str(other), "--episode", episode, "--posterior", "--out", str(png)
    )
    assert code != 0 and "belief agent's posterior" in err


def test_the_tables_script_judges_the_goals_from_the_numbers() -> None:
    """scripts/belief_tables.py's checks say met or missed from the numbers they are given."""
    import importlib.util

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location(
        "belief_tables", root / "scripts/belief_tables.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def m(sr: float, lo: float, hi: float, n: float, nlo: float, nhi: float) -> dict[str, Any]:
        return {
            "sr": sr,
            "sr_ci_low": lo,
            "sr_ci_high": hi,
            "normalized": n,
            "normalized_ci_low": nlo,
            "normalized_ci_high": nhi,
            "reference": {"blind_sr_pooled": 0.2222, "blind_sr_mean": 0.7967},
        }

    good = {
        "search": {
            "agents": {
                "belief-nolikelihood": m(0.22, 0.20, 0.24, 0.0, -0.02, 0.02),
                "belief": m(0.34, 0.32, 0.36, 0.15, 0.13, 0.18),
                "gomaa": m(0.22, 0.21, 0.24, 0.002, -0.02, 0.02),
            },
            "text": m(0.30, 0.28, 0.32, 0.10, 0.08, 0.12),
            "control_other_goal": m(0.21, 0.19, 0.23, -0.01, -0.03, 0.01),
        }
    }
    lines = "\n".join(mod.checks(good))
    assert "within its interval" in lines and "**met**" in lines and "vanishes" in lines
    bad = {
        "search": {
            "agents": {
                "belief-nolikelihood": m(0.15, 0.13, 0.17, -0.1, -0.12, -0.08),
                "belief": m(0.23, 0.21, 0.25, 0.01, -0.01, 0.03),
                "gomaa": m(0.22, 0.21, 0.24, 0.002, -0.02, 0.02),
            },
            "text": m(0.10, 0.08, 0.12, -0.1, -0.12, -0.08),
            "control_other_goal": m(0.30, 0.28, 0.32, 0.1, 0.08, 0.12),
        }
    }
    lines = "\n".join(mod.checks(bad))
    assert "OUTSIDE" in lines and "OVERLAP" in lines and "REMAINS" in lines
    assert "**met**" not in lines
