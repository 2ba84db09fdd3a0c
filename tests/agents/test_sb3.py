"""SB3Agent: stable-baselines3 policies trained on the env, evaluated on the same observations."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from agent_helpers import TinyEncoder

pytest.importorskip("sb3_contrib")

from sb3_contrib import MaskablePPO

import agl_bench
from agl_bench.agents.sb3 import SB3Agent
from agl_bench.core.errors import AglError
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.run.check import check_agent
from agl_bench.run.evaluate import evaluate
from agl_bench.run.wrappers import EmbeddingObservation


@pytest.fixture(autouse=True, scope="module")
def _one_thread() -> Any:
    """One torch thread: small policies on shared cores run faster, and the tests stay short."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _ppo(env: Any, steps: int = 128) -> Any:
    model = MaskablePPO("MultiInputPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0)
    return model.learn(steps)


@pytest.fixture(scope="module")
def embedding_model(tiny_manifest_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """MaskablePPO trained briefly on EmbeddingObservation (the train split, tiny encoder)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AGL_BENCH_HOME", str(tmp_path_factory.mktemp("sb3-home")))
        env = gym.make(agl_bench.ENV_ID, manifest=str(tiny_manifest_path), split="train")
        return _ppo(EmbeddingObservation(env, TinyEncoder()))


@pytest.fixture(scope="module")
def pixel_manifest_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """40 px patches: large enough for SB3's default CNN (36 px at least)."""
    builder = SyntheticBuilder(grid=5, n_train=2, n_val=1, n_test=2, cell_px=40, version=7)
    path, _ = builder.build(tmp_path_factory.mktemp("pixels"), progress=False)
    return path


@pytest.fixture(scope="module")
def pixel_model(pixel_manifest_path: Path) -> Any:
    """MaskablePPO on the raw env's pixels (SB3 transposes them to channels first)."""
    return _ppo(gym.make(agl_bench.ENV_ID, manifest=str(pixel_manifest_path), split="train"), 64)


def test_maskable_ppo_reads_the_env_mask_with_no_wrapper(tiny_manifest_path: Path) -> None:
    from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported
    from sb3_contrib.common.wrappers import ActionMasker

    env = EmbeddingObservation(
        gym.make(agl_bench.ENV_ID, manifest=str(tiny_manifest_path)), TinyEncoder()
    )
    _, info = env.reset(seed=0)
    assert is_masking_supported(env)
    assert get_action_masks(env).tolist() == info["action_mask"].tolist()
    masked = ActionMasker(env, lambda e: e.unwrapped.action_masks())  # the documented way too
    assert masked.action_masks().tolist() == info["action_mask"].tolist()


def test_embedding_agent_sees_what_the_wrapper_gave(
    embedding_model: Any, tiny_manifest: Manifest
) -> None:
    """The batched evaluator's inputs are the wrapper's observations, value for value."""
    agent = SB3Agent(embedding_model, encoder=TinyEncoder())
    seen: list[dict[str, np.ndarray]] = []
    act = agent._actions

    def spy(obs: dict[str, np.ndarray], mask: np.ndarray, rng: Any) -> np.ndarray:
        seen.append({k: np.array(v) for k, v in obs.items()})
        return act(obs, mask, rng)

    agent._actions = spy  # type: ignore[method-assign]
    episode = tiny_manifest.episodes("test")[3]
    run = evaluate(agent, tiny_manifest, split="test", trials=1, episodes=[episode], budget=10)
    env = EmbeddingObservation(
        gym.make(agl_bench.ENV_ID, manifest=tiny_manifest, split="test"), TinyEncoder()
    )
    obs, _ = env.reset(options={"episode_id": episode.episode_id})
    for key in ("patch", "goal", "position"):
        assert np.array_equal(seen[0][key][0], obs[key]), key
    assert int(seen[0]["step"][0]) == obs["step"] == 0
    # ...and along the path: each step's patch is the vector of the cell the agent stands on.
    path = run.records[0]["path"]
    for t, obs_t in enumerate(seen):
        r, c = divmod(path[t], 5)
        assert np.array_equal(obs_t["patch"][0], env.embeddings.patch(episode.area_id, r, c))


def test_embedding_agent_keeps_the_rules(embedding_model: Any, tiny_manifest: Manifest) -> None:
    """Valid actions, determinism, batched = gym (which encodes pixels), no leak."""
    agent = SB3Agent(embedding_model, encoder=TinyEncoder())
    report = check_agent(agent, tiny_manifest, budget=10, episodes=30, gym_episodes=8)
    assert report.ok, report.failures()
    deterministic = SB3Agent(embedding_model.policy, encoder=TinyEncoder(), deterministic=True)
    assert not deterministic.stochastic
    a = evaluate(deterministic, tiny_manifest, split="test", budget=10)
    b = evaluate(deterministic, tiny_manifest, split="test", budget=10, mode="gym")
    assert a.trials == 1 and a.records == b.records


def test_q_value_policies_act_too(tiny_manifest_path: Path, tiny_manifest: Manifest) -> None:
    from stable_baselines3 import DQN

    env = EmbeddingObservation(
        gym.make(agl_bench.ENV_ID, manifest=str(tiny_manifest_path), split="train"), TinyEncoder()
    )
    agent = SB3Agent(DQN("MultiInputPolicy", env, seed=0), encoder=TinyEncoder())
    run = evaluate(agent, tiny_manifest, split="test", budget=10, trials=1)
    assert all(r["steps"] >= 1 for r in run.records)
    assert (
        run.records == evaluate(agent, tiny_manifest, split="test", budget=10, mode="gym").records
    )


def test_pixel_policy_batched_equals_gym(pixel_model: Any, pixel_manifest_path: Path) -> None:
    agent = SB3Agent(pixel_model)
    assert agent.observation == "pixels"
    manifest = load_manifest(pixel_manifest_path)
    episodes = manifest.episodes("test")[::5]
    a = evaluate(agent, manifest, split="test", trials=2, episodes=episodes, salt="5a17")
    b = evaluate(
        agent, manifest, split="test", trials=2, episodes=episodes, mode="gym", salt="5a17"
    )
    assert len(a.records) == 20 and a.records == b.records


def test_a_saved_zip_runs_from_the_command_line_and_reproduces(
    pixel_model: Any, pixel_manifest_path: Path, tmp_path: Path, capsys: Any
) -> None:
    from agl_bench.app.cli import main

    pixel_model.save(tmp_path / "model")  # SB3 adds .zip
    args = json.dumps({"path": str(tmp_path / "model"), "name": "my-ppo"})
    out = tmp_path / "r.json"
    manifest = ["--manifest", str(pixel_manifest_path)]
    run = ["run", "--agent", "sb3", "--quiet", *manifest, "--trials", "1", "--distances", "4"]
    assert main([*run, "--agent-args", args, "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["agent"]["name"] == "my-ppo" and doc["agent"]["registry_name"] == "sb3"
    assert doc["agent"]["kwargs"] == json.loads(args)
    assert doc["agent"]["config"]["observation"] == "pixels"
    assert len(doc["agent"]["config"]["sha256"]) == 64
    assert main(["reproduce", str(out), *manifest, "--quiet"]) == 0
    capsys.readouterr()
    assert main([*run, "--agent-args", "{path: 1}"]) == 1
    assert "--agent-args must be a JSON object" in capsys.readouterr().err
    assert main([*run, "--agent-args", '{"path": "nope.zip"}']) == 1
    assert "no stable-baselines3 model at nope.zip" in capsys.readouterr().err


def test_policies_the_adapter_cannot_serve_are_refused(tiny_manifest_path: Path) -> None:
    from stable_baselines3 import PPO

    with pytest.raises(AglError, match="exactly one"):
        SB3Agent()
    flat = gym.wrappers.FlattenObservation(
        gym.wrappers.FilterObservation(
            gym.make(agl_bench.ENV_ID, manifest=str(tiny_manifest_path)), ["position", "step"]
        )
    )
    with pytest.raises(AglError, match="Dict observation"):
        SB3Agent(PPO("MlpPolicy", flat, n_steps=16, batch_size=16))
