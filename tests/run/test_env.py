"""The gymnasium environment: API conformance, rules, seeding, options, vector API."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agl_bench  # noqa: F401  (registers the env)
from agl_bench.core.errors import ManifestError, ProtocolError
from agl_bench.core.protocol import DOWN, LEFT, RIGHT, UP
from agl_bench.run.env import ENV_ID, AGLEnv


def make(manifest_path: Path, **kwargs: object) -> AGLEnv:
    return gym.make(ENV_ID, manifest=str(manifest_path), **kwargs).unwrapped  # type: ignore[return-value]


@pytest.mark.parametrize("modality", ["aerial", "text"])
def test_gymnasium_check_env(manifest_path: Path, modality: str) -> None:
    """gymnasium's checker, its warnings (an observation outside its space, a wrong dtype, a
    non-deterministic reset) raised as errors, so that the test can fail on them."""
    import warnings

    env = gym.make(ENV_ID, manifest=str(manifest_path), split="test", modality=modality)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("split", ["test", "train"])
def test_stable_baselines3_check_env(manifest_path: Path, split: str) -> None:
    import warnings

    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = AGLEnv(str(manifest_path), split=split)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Advice about SB3's default CnnPolicy on the tests' 32 px patches, not a defect.
        warnings.filterwarnings("ignore", message="The minimal resolution for an image")
        sb3_env_checker.check_env(env, warn=True)


def test_action_mask_is_in_info_after_reset_and_step(manifest_path: Path) -> None:
    env = make(manifest_path)
    _, info = env.reset(seed=0)
    assert info["action_mask"].dtype == bool and info["action_mask"].shape == (4,)
    row, col = info["position"]
    assert info["action_mask"].tolist() == env.grid.action_mask(row, col).tolist()
    _, _, _, _, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
    assert "action_mask" in info and "valid_action" in info


def test_seeded_resets_are_deterministic(manifest_path: Path) -> None:
    env = make(manifest_path)
    env.reset(seed=123)
    a = env.unwrapped.task.episode_id
    ids = set()
    for s in range(20):
        env.reset(seed=s)
        ids.add(env.unwrapped.task.episode_id)
    env.reset(seed=123)
    assert env.unwrapped.task.episode_id == a
    assert len(ids) > 1


def test_reset_options_choose_the_episode(manifest_path: Path, manifest: object) -> None:
    env = make(manifest_path)
    target = env.episode_list[7]
    _, info = env.reset(options={"episode_id": target.episode_id})
    assert env.unwrapped.task == target and info["position"] == target.start
    _, info = env.reset(options={"episode_index": 3})
    assert env.unwrapped.task == env.episode_list[3]
    with pytest.raises(ProtocolError, match="episode_index=9999"):
        env.reset(options={"episode_index": 9999})


def _run(env: AGLEnv, task: dict[str, object], actions: list[int]) -> list[tuple]:
    env.reset(options={"task": task})
    return [env.step(a)[1:4] for a in actions]


def test_rules_through_the_env(manifest_path: Path) -> None:
    env = make(manifest_path, budget=10)
    area = env.area_ids[0]
    task = {"area_id": area, "start": (0, 0), "goal": (2, 2)}
    # Invalid (stays: -1), closer (+1), back to the start (revisit: -1), farther (-1).
    out = _run(env, task, [UP, RIGHT, LEFT, LEFT])
    assert [r for r, _, _ in out] == [-1.0, 1.0, -1.0, -1.0]
    assert env.path == [0, 0, 1, 0, 0]
    # Reaching the goal: +2 and terminates.
    out = _run(env, task, [DOWN, DOWN, RIGHT, RIGHT])
    assert out[-1] == (2.0, True, False)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(UP)


def test_goal_on_a_revisited_cell_pays_goal(manifest_path: Path) -> None:
    env = make(manifest_path)
    # Start next to the goal; go away and come back onto... the goal is never visited before
    # success, so revisiting only matters for non-goal cells: a closer move onto a visited cell.
    task = {"area_id": env.area_ids[0], "start": (0, 0), "goal": (0, 3)}
    out = _run(env, task, [RIGHT, DOWN, UP, RIGHT, RIGHT])
    # right +1, down (farther) -1, up onto (0,1): closer but visited -> -1, right +1, right goal +2
    assert [r for r, _, _ in out] == [1.0, -1.0, -1.0, 1.0, 2.0]
    assert out[-1][1] is True


def test_budget_truncates(manifest_path: Path) -> None:
    env = make(manifest_path, budget=3)
    out = _run(env, {"area_id": env.area_ids[0], "start": (0, 0), "goal": (4, 4)}, [UP] * 3)
    assert [(t, tr) for _, t, tr in out] == [(False, False), (False, False), (False, True)]


def test_sparse_reward(manifest_path: Path) -> None:
    env = make(manifest_path, reward="sparse")
    out = _run(
        env, {"area_id": env.area_ids[0], "start": (0, 0), "goal": (0, 2)}, [UP, RIGHT, RIGHT]
    )
    assert [r for r, _, _ in out] == [0.0, 0.0, 1.0]


def test_observation_is_the_cell_patch_and_goal_patch(manifest_path: Path) -> None:
    env = make(manifest_path)
    obs, info = env.reset(
        options={"task": {"area_id": env.area_ids[0], "start": (1, 2), "goal": (3, 4)}}
    )
    cells = env.store.cells(env.area_ids[0])
    assert np.array_equal(obs["patch"], cells[1, 2])
    assert np.array_equal(obs["goal"], cells[3, 4])
    assert obs["position"].tolist() == [1, 2] and obs["step"] == 0
    assert "goal_position" not in info  # the goal position is never given to the agent
    obs, *_ = env.step(DOWN)
    assert np.array_equal(obs["patch"], cells[2, 2])


def test_text_goal_is_the_goal_cells_description(manifest_path: Path) -> None:
    env = make(manifest_path, modality="text")
    obs, _ = env.reset(
        options={"task": {"area_id": env.area_ids[0], "start": (0, 0), "goal": (2, 3)}}
    )
    area = env.manifest.areas("test")[env.area_ids[0]]
    assert obs["goal"] == area.cell_text[2 * 5 + 3]
    assert env.observation_space["goal"].contains(obs["goal"])


def test_privileged_env_shows_the_goal(manifest_path: Path) -> None:
    env = make(manifest_path, privileged=True)
    _, info = env.reset(seed=1)
    assert info["goal_position"] == env.task.goal


def test_training_split_samples_fresh_tasks(manifest_path: Path) -> None:
    env = make(manifest_path, split="train")
    tasks = set()
    for s in range(30):
        env.reset(seed=s)
        tasks.add((env.unwrapped.task.area_id, env.task.start, env.task.goal))
    assert len(tasks) > 20


def test_vector_env(manifest_path: Path) -> None:
    envs = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync", manifest=str(manifest_path))
    obs, info = envs.reset(seed=0)
    assert obs["patch"].shape[0] == 3 and info["action_mask"].shape == (3, 4)
    for _ in range(12):
        obs, reward, _, _, info = envs.step(np.array([1, 2, 1]))
        assert reward.shape == (3,)
    envs.close()


def test_render_rgb_array(manifest_path: Path) -> None:
    env = make(manifest_path, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(int(np.flatnonzero(env.grid.action_mask(*env.task.start))[0]))
    frame = env.render()
    assert frame is not None and frame.shape == (160, 160, 3)


def test_bad_arguments(manifest_path: Path) -> None:
    with pytest.raises(ProtocolError, match="budget"):
        AGLEnv(str(manifest_path), budget=0)
    with pytest.raises(ProtocolError, match="no 'ground' goals"):
        AGLEnv(str(manifest_path), modality="ground")
    with pytest.raises(ProtocolError, match=r"no episodes at C=\[9\]"):
        AGLEnv(str(manifest_path), distances=[9])
    with pytest.raises(Exception, match="Did you mean 'test'"):
        AGLEnv(str(manifest_path), split="tset")
    with pytest.raises(ManifestError):
        AGLEnv(str(manifest_path.parent / "missing"))


def test_tampered_image_is_refused_when_read(tmp_path: Path) -> None:
    from agl_bench.dataset_builders.synthetic import SyntheticBuilder

    path, _ = SyntheticBuilder(n_train=0, n_val=0, n_test=1, cell_px=16).build(tmp_path, False)
    image = next((path / "images" / "test").iterdir())
    data = bytearray(image.read_bytes())
    data[-30] ^= 0x55
    image.write_bytes(bytes(data))
    env = AGLEnv(str(path))
    with pytest.raises(ManifestError, match="does not match the sha256"):
        env.reset(seed=0)


def test_info_names_nothing_of_the_episode(manifest_path: Path) -> None:
    """A non-privileged agent's info holds an opaque token, not the episode, area or goal."""
    env = make(manifest_path)
    obs, info = env.reset(seed=0)
    task = env.unwrapped.task
    assert set(obs) == {"patch", "goal", "position", "step"}
    assert set(info) == {"action_mask", "episode_token", "step", "position"}
    assert (
        task.episode_id not in info["episode_token"] and task.area_id not in info["episode_token"]
    )
    _, _, _, _, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
    assert not {"episode_id", "area_id", "goal_position", "distance"} & set(info)
    first = info["episode_token"]
    env.reset(seed=0)
    assert env.unwrapped._info()["episode_token"] == first  # stable within one env object
    other = make(manifest_path)
    other.reset(seed=0)
    assert other.unwrapped._info()["episode_token"] != first  # salted: meaningless across objects


def test_privileged_env_names_the_goal(manifest_path: Path) -> None:
    env = make(manifest_path, privileged=True)
    _, info = env.reset(seed=0)
    task = env.unwrapped.task
    assert info["episode_id"] == task.episode_id and info["goal_position"] == task.goal
