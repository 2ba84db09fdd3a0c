"""GOMAA-Geo: GASP labels, the position feature, masks, save/load/evaluate and every ablation."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from agent_helpers import TINY_OPTIONS, TinyEncoder

from agl_bench.agents import make_agent
from agl_bench.agents.gomaa.gasp import distance_reducing, position_features, sample_walks
from agl_bench.agents.training import TrainJob, train_agent
from agl_bench.core.errors import CheckpointError, TrainingError
from agl_bench.core.protocol import ACTION_DELTAS, Grid
from agl_bench.data.manifest import Manifest
from agl_bench.run.check import check_agent
from agl_bench.run.evaluate import evaluate

TINY: dict[str, Any] = TINY_OPTIONS["gomaa"]
PLANNER_STEPS = 128


def _train(agent: str, manifest: Manifest, out: Path, **extra: Any) -> dict[str, Any]:
    job = TrainJob(
        agent=agent,
        manifest=manifest,
        out=out,
        steps=PLANNER_STEPS,
        seed=0,
        encoder=TinyEncoder(),  # type: ignore[arg-type]
        eval_every=PLANNER_STEPS,
        progress=False,
        options={**TINY, **extra},
    )
    return train_agent(job)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, tiny_manifest_path: Path) -> Path:
    """One full ``gomaa`` run (GASP then planner), shared by the tests of this module."""
    from agl_bench.data.manifest import load_manifest

    out = tmp_path_factory.mktemp("gomaa") / "gomaa"
    _train("gomaa", load_manifest(tiny_manifest_path), out)
    return out


def _paths(run: Any) -> list[list[int]]:
    return [r["path"] for r in run.records]


# -- GASP labels and positions ---------------------------------------------------------------------
def test_gasp_labels_are_exactly_the_distance_reducing_actions() -> None:
    grid = Grid.square(5)
    cells = np.stack([grid.coords(k) for k in range(25)])
    for goal in cells:
        labels = distance_reducing(cells, goal[None])
        for cell, row in zip(cells, labels, strict=True):
            d0 = abs(cell - goal).sum()
            for a in range(4):
                moved = cell + ACTION_DELTAS[a]
                on_grid = bool((moved >= 0).all() and (moved < 5).all())
                reduces = on_grid and abs(moved - goal).sum() < d0
                assert row[a] == reduces
        assert not distance_reducing(goal, goal).any()


def test_random_walks_never_stay_and_carry_their_labels() -> None:
    grid = Grid.square(5)
    rng = np.random.default_rng(0)
    cells = rng.normal(size=(3, 5, 5, 4)).astype(np.float32)
    walks = sample_walks(cells, cells, grid, 9, 64, rng)
    moves = np.abs(np.diff(walks["positions"], axis=1)).sum(axis=2)
    assert (moves == 1).all()  # every step moves to a neighbour: no stay-in-place steps
    assert ((walks["positions"] >= 0) & (walks["positions"] < 5)).all()
    expect = distance_reducing(walks["positions"], walks["goals"][:, None])
    assert (walks["labels"] == expect).all()


@pytest.mark.parametrize("n", [5, 10])
def test_position_feature_distinguishes_every_cell(n: int) -> None:
    cells = np.array([(r, c) for r in range(n) for c in range(n)])
    feats = position_features(cells, n, n)
    assert len({tuple(np.round(f, 6)) for f in feats}) == n * n
    # Opposite edges get different codes (the public code's sinusoid confuses them).
    left, right = position_features(np.array([[2, 0], [2, n - 1]]), n, n)
    assert not np.allclose(left, right)


# -- training, checkpoints, evaluation -------------------------------------------------------------
def test_two_stages_save_load_evaluate_identically(trained: Path, tiny_manifest) -> None:
    config = json.loads((trained / "config.json").read_text())
    assert config["agent"] == "gomaa"
    assert config["model"]["stage"] == "planner"
    assert config["train"]["split_selected"] == "val"
    gasp = json.loads((trained / "gasp" / "config.json").read_text())
    assert gasp["model"]["stage"] == "gasp"
    first = make_agent("gomaa", checkpoint=str(trained), encoder=TinyEncoder())
    second = make_agent("gomaa", checkpoint=str(trained), encoder=TinyEncoder())
    a = evaluate(first, tiny_manifest, split="test", trials=2, seed=5, salt="a5")
    b = evaluate(second, tiny_manifest, split="test", trials=2, seed=5, salt="a5")
    assert a.mode == "batched"
    assert _paths(a) == _paths(b)
    gym = evaluate(first, tiny_manifest, split="test", trials=1, seed=5, mode="gym")
    assert len(gym.records) == len(tiny_manifest.episodes("test"))


def _check_valid(run: Any, grid: Grid) -> None:
    for record in run.records:
        path = record["path"]
        for here, there in itertools.pairwise(path):
            (r0, c0), (r1, c1) = grid.coords(here), grid.coords(there)
            assert abs(r0 - r1) + abs(c0 - c1) == 1  # a valid action always moves


def test_acts_only_among_valid_actions(trained: Path, tiny_manifest) -> None:
    for mode in ("batched", "gym"):
        agent = make_agent("gomaa", checkpoint=str(trained), encoder=TinyEncoder())
        _check_valid(evaluate(agent, tiny_manifest, split="test", trials=1, mode=mode), Grid(5, 5))


def test_text_goals_and_a_larger_grid_use_the_same_checkpoint(
    trained: Path, tiny_manifest, manifest10_path: Path
) -> None:
    from agl_bench.data.manifest import load_manifest

    agent = make_agent("gomaa", checkpoint=str(trained), encoder=TinyEncoder())
    text = evaluate(agent, tiny_manifest, split="test", modality="text", trials=1)
    assert len(text.records) == len(tiny_manifest.episodes("test"))
    big = load_manifest(manifest10_path)
    run = evaluate(agent, big, split="test", budget=20, trials=1)
    assert {r["distance"] for r in run.records} == set(big.distances)
    _check_valid(run, Grid(10, 10))


def test_llm_geo_runs_on_the_gasp_stage_and_is_greedy(trained: Path, tiny_manifest) -> None:
    for folder in (trained, trained / "gasp"):
        agent = make_agent("llm-geo", checkpoint=str(folder), encoder=TinyEncoder())
        assert agent.stochastic is False
        run = evaluate(agent, tiny_manifest, split="test", seed=0)
        again = evaluate(agent, tiny_manifest, split="test", seed=1)
        assert run.trials == 1 and _paths(run) == _paths(again)
        _check_valid(run, Grid(5, 5))
    with pytest.raises(CheckpointError, match="llm-geo"):
        make_agent("gomaa", checkpoint=str(trained / "gasp"), encoder=TinyEncoder())


@pytest.mark.parametrize("agent", ["gomaa-sparse", "gomaa-nohistory", "gomaa-goalblind"])
def test_each_ablation_trains_and_runs(agent: str, trained: Path, tiny_manifest, tmp_path) -> None:
    extra = {} if agent == "gomaa-goalblind" else {"gasp_from": str(trained / "gasp")}
    _train(agent, tiny_manifest, tmp_path / agent, **extra)
    config = json.loads((tmp_path / agent / "config.json").read_text())
    assert config["agent"] == agent
    assert config["model"]["gasp"]["mask_goal"] == (agent == "gomaa-goalblind")
    assert config["model"]["planner"]["context"] == (
        "current" if agent == "gomaa-nohistory" else "full"
    )
    assert config["model"]["planner"]["reward"] == (
        "sparse" if agent == "gomaa-sparse" else "dense"
    )
    built = make_agent(agent, checkpoint=str(tmp_path / agent), encoder=TinyEncoder())
    run = evaluate(built, tiny_manifest, split="test", trials=1)
    _check_valid(run, Grid(5, 5))
    report = check_agent(built, tiny_manifest, budget=10, episodes=30, gym_episodes=8)
    assert report.ok, report.failures()
    with pytest.raises(CheckpointError, match=agent):
        make_agent("gomaa", checkpoint=str(tmp_path / agent), encoder=TinyEncoder())


def test_planner_stage_needs_a_gasp(tiny_manifest, tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match="GASP"):
        _train("gomaa", tiny_manifest, tmp_path / "none", stage="planner")


def test_sparse_reward_world() -> None:
    import torch

    from agl_bench.agents.gomaa.planner import LatentWorld

    class Latent(torch.nn.Module):
        def observation_latents(self, goal: Any, obs: Any, pos: Any, acts: Any) -> Any:
            return torch.cat([obs, pos], dim=2)

    grid = Grid.square(5)
    rng = np.random.default_rng(0)
    cells = rng.normal(size=(2, 5, 5, 3)).astype(np.float32)
    world = LatentWorld(cells, cells, grid, 10, 16, rng, gasp=Latent(), reward="sparse")
    for _ in range(10):
        mask = world.action_mask()
        actions = np.argmax(rng.random((16, 4)) * mask, axis=1)
        reward, terminated, truncated = world.step(actions)
        assert set(np.unique(reward)) <= {0.0, 1.0}
        assert (reward == terminated).all()
        feats = world.features()
        assert feats.shape == (16, 3 + 6)
        done = terminated | truncated
        world.reset(done)


@pytest.mark.parametrize("agent", ["gomaa", "llm-geo"])
def test_the_agent_checker_passes(agent: str, trained: Path, tiny_manifest) -> None:
    built = make_agent(agent, checkpoint=str(trained), encoder=TinyEncoder())
    report = check_agent(built, tiny_manifest, budget=10, episodes=30, gym_episodes=8)
    assert report.ok, report.failures()
    assert {r.name: r.status for r in report.results}["no-leak"] == "pass"


def test_mask_gomaa_hides_the_goal_of_the_trained_model(trained: Path, tiny_manifest) -> None:
    """The paper's Mask-GOMAA: gomaa's own checkpoint, the goal token masked from attention."""
    import torch

    from agl_bench.agents.gomaa.gasp import Context

    masked = make_agent("mask-gomaa", checkpoint=str(trained), encoder=TinyEncoder())
    plain = make_agent("gomaa", checkpoint=str(trained), encoder=TinyEncoder())
    assert masked.ckpt_config.agent == "gomaa" and masked.hide_goal and not plain.hide_goal
    gasp = masked.model.gasp
    rng = np.random.default_rng(0)
    dim = int(masked.ckpt_config.embed_dim)
    goals_a, goals_b = rng.normal(size=(2, 3, dim)).astype(np.float32)
    obs = rng.normal(size=(3, dim)).astype(np.float32)
    pos = np.array([[0, 0], [1, 2], [3, 4]])
    latents = {}
    for hide in (True, False):
        for name, goals in (("a", goals_a), ("b", goals_b)):
            ctx = Context(gasp, goals, Grid(5, 5), "full", torch.device("cpu"), hide_goal=hide)
            first = ctx.latent(obs, pos, np.full(3, -1))
            second = ctx.latent(obs, pos, np.array([1, 2, 3]))
            latents[hide, name] = torch.cat([first, second]).numpy()
    np.testing.assert_allclose(latents[True, "a"], latents[True, "b"], atol=1e-6)
    assert not np.allclose(latents[False, "a"], latents[False, "b"], atol=1e-4)
    run = evaluate(masked, tiny_manifest, split="test", trials=1)
    _check_valid(run, Grid(5, 5))
    report = check_agent(masked, tiny_manifest, budget=10, episodes=30, gym_episodes=8)
    assert report.ok, report.failures()


def test_random_episode_lengths_truncate_within_c_and_b() -> None:
    """The public code's planner episodes: truncated at a length drawn in [C, B] (opt-in)."""
    from agl_bench.agents.training import VectorWorld

    rng = np.random.default_rng(0)
    cells = rng.normal(size=(3, 5, 5, 4)).astype(np.float32)
    world = VectorWorld(cells, cells, Grid(5, 5), 10, 256, np.random.default_rng(1))
    assert (world.limit == 10).all()
    world.random_lengths = True
    world.reset(np.ones(world.n, dtype=bool))
    c = np.abs(world.pos - world.goal).sum(axis=1)
    assert ((world.limit >= c) & (world.limit <= 10)).all() and len(set(world.limit)) > 3
    ended = np.zeros(world.n, dtype=bool)
    for t in range(1, 11):
        stay = np.where(world.action_mask()[:, 0], 0, 2)  # wander without aiming at the goal
        _, reached, truncated = world.step(stay)
        newly = truncated & ~ended
        assert (world.limit[newly] == t).all()
        ended |= reached | truncated


def test_public_code_walks_stay_at_the_border_and_have_random_lengths() -> None:
    from agl_bench.agents.gomaa.gasp import sample_walks

    rng = np.random.default_rng(0)
    cells = rng.normal(size=(3, 5, 5, 4)).astype(np.float32)
    walks = sample_walks(cells, cells, Grid(5, 5), 10, 400, rng, public=True)
    steps = np.abs(np.diff(walks["positions"], axis=1)).sum(axis=2)
    assert set(np.unique(steps)) == {0, 1}  # invalid moves stay in place
    assert walks["lengths"].min() == 1 and walks["lengths"].max() == 10
    plain = sample_walks(cells, cells, Grid(5, 5), 9, 400, np.random.default_rng(0))
    assert "lengths" not in plain
    assert (np.abs(np.diff(plain["positions"], axis=1)).sum(axis=2) == 1).all()


@pytest.mark.parametrize("name", ["gomaa", "mask-gomaa", "llm-geo"])
def test_records_do_not_depend_on_chunks_or_on_dropping_ended_episodes(
    name: str, trained: Path, tiny_manifest, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Bounded chunks and ended episodes dropped from the key/value cache give the very records
    of one batch run to the budget (per-episode random streams), and the transformer then
    computes one latent per step an episode actually takes."""
    from agl_bench.agents.gomaa.gasp import Context

    computed = []
    latent = Context.latent

    def counting(self: Any, obs: np.ndarray, *args: Any) -> Any:
        computed.append(len(obs))
        return latent(self, obs, *args)

    monkeypatch.setattr(Context, "latent", counting)
    folder = trained / "gasp" if name == "llm-geo" else trained
    agent = make_agent(name, checkpoint=str(folder), encoder=TinyEncoder())
    agent.drop_finished = False
    whole = evaluate(
        agent, tiny_manifest, split="test", trials=2, seed=3, batch_size=1 << 16, salt="a3"
    )
    steps = sum(r["steps"] for r in whole.records)
    assert sum(computed) >= steps
    longest = max(r["steps"] for r in whole.records)
    if any(r["steps"] < longest for r in whole.records):  # some ended before others
        assert sum(computed) > steps  # ended episodes were computed too
    agent.drop_finished = True
    for batch_size in (1 << 16, 16, 5):
        computed.clear()
        run = evaluate(
            agent, tiny_manifest, split="test", trials=2, seed=3, batch_size=batch_size, salt="a3"
        )
        assert run.records == whole.records, batch_size
        assert sum(computed) == steps, batch_size


def test_a_pretrained_backbone_that_changed_is_named_on_load(
    tiny_manifest_path: Path, tmp_path: Path
) -> None:
    """GASP from a local pretrained GPT-2 folder (``pretrained``), then that folder replaced by a
    GPT-2 of another width: loading the checkpoint names the cause, not a torch size error."""
    from transformers import GPT2Config, GPT2Model

    from agl_bench.agents import make_agent
    from agl_bench.core.errors import CheckpointError
    from agl_bench.data.manifest import load_manifest

    folder = tmp_path / "gpt2-tiny"
    GPT2Model(GPT2Config(n_embd=16, n_layer=1, n_head=2, n_positions=64)).save_pretrained(folder)
    out = tmp_path / "llm-geo"
    options = {k: v for k, v in TINY.items() if k != "backbone_config"}
    _train("llm-geo", load_manifest(tiny_manifest_path), out, pretrained=str(folder), **options)
    make_agent("llm-geo", checkpoint=str(out), encoder=TinyEncoder())  # loads as trained
    GPT2Model(GPT2Config(n_embd=32, n_layer=1, n_head=2, n_positions=64)).save_pretrained(folder)
    with pytest.raises(CheckpointError, match=r"rebuilt from pretrained=.*now holds another"):
        make_agent("llm-geo", checkpoint=str(out), encoder=TinyEncoder())
