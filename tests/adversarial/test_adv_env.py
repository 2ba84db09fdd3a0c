"""Bad ``reset`` options and env settings: each raises an :class:`AglError` that names the
option, none a raw ``TypeError``/``IndexError``, and none silently picks another cell."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agl_bench.core.errors import AglError
from agl_bench.run.env import AGLEnv

GOOD = {"start": [0, 0], "goal": [2, 3]}


def task(**change: Any) -> dict[str, Any]:
    out: dict[str, Any] = {**GOOD, **change}
    return {"task": {k: v for k, v in out.items() if v is not ...}}


BAD_OPTIONS = [
    ("episode_id", "must be a dict"),
    (["episode_id"], "must be a dict"),
    ({"episode_id": []}, "episode_id'] must be a string"),
    ({"episode_id": None}, "episode_id'] must be a string"),
    ({"episode_id": "test/nope/C4/0"}, "not in split"),
    ({"episode_index": 2.7}, "whole number"),
    ({"episode_index": "3"}, "whole number"),
    ({"episode_index": True}, "whole number"),
    ({"episode_index": -1}, "outside"),
    ({"episode_index": 10**30}, "outside"),
    ({"episod_id": "x"}, "unknown keys"),
    ({"episode_index": 0, "task": GOOD}, "give one"),
    ({"task": "start"}, "must be a dict"),
    (task(start=...), "lacks 'start'"),
    (task(goal=...), "lacks 'goal'"),
    (task(start=[0.9, 0]), "whole number"),
    (task(start=[0, 0, 0]), "pair"),
    (task(start="00"), "pair"),
    (task(start=None), "pair"),
    (task(goal=[0, 99]), "outside"),
    (task(goal=[-1, 0]), "outside"),
    (task(window=[50, 50]), "does not fit"),
    (task(window=[-1, -1]), "does not fit"),
    (task(goal=[0, 0], window=[-1, -1], start=[1, 1]), "does not fit"),
    (task(window=[0.5, 0]), "whole number"),
    (task(area_id=[]), "area_id'] must be a string"),
    (task(area_id="no-such-area"), "not in split"),
    (task(text=123), "text'] must be a string"),
    (task(text="x" * 100_000), "characters"),
    (task(ground="../../../etc/passwd"), "outside"),
    (task(colour="red"), "unknown keys"),
]


@pytest.fixture(scope="module")
def env(manifest_path: Path) -> AGLEnv:
    return AGLEnv(str(manifest_path), split="test", budget=10)


@pytest.mark.parametrize(("options", "match"), BAD_OPTIONS, ids=[str(i) for i in range(31)])
def test_bad_reset_options_raise_a_clear_error(env: AGLEnv, options: Any, match: str) -> None:
    with pytest.raises(AglError, match=match):
        env.reset(options=options)
        if "ground" in str(options):  # only read when the modality asks for it
            env.store.ground(str(options["task"]["ground"]), (8, 8))


def test_good_options_still_work(env: AGLEnv) -> None:
    _, info = env.reset(options={"task": {"start": (np.int64(0), np.int64(0)), "goal": (2, 3)}})
    assert info["position"] == (0, 0)
    env.reset(options={"episode_index": np.int32(1)})
    env.reset(options={"episode_id": env.episode_list[0].episode_id})
    env.reset(options=None)
    env.reset(options={})


def test_a_negative_window_never_shows_another_cell(env: AGLEnv) -> None:
    """(0, 0) + window (-1, -1) used to index cell (-1, -1), the patch of cell (4, 4)."""
    with pytest.raises(AglError, match="does not fit"):
        env.reset(options={"task": {"start": [1, 1], "goal": [0, 0], "window": [-1, -1]}})
    obs, _ = env.reset(options={"task": {"start": [1, 1], "goal": [0, 0]}})
    area = env.task.area_id
    assert np.array_equal(obs["goal"], env.store.cells(area, "goal")[0, 0])


def test_a_numpy_budget_is_a_budget(manifest_path: Path) -> None:
    import numpy as np

    assert AGLEnv(str(manifest_path), split="test", budget=np.int64(10)).budget == 10


@pytest.mark.parametrize("budget", [0, -3, 10**6, 2.5])
def test_bounded_env_budget(manifest_path: Path, budget: Any) -> None:
    with pytest.raises(AglError, match="budget"):
        AGLEnv(str(manifest_path), split="test", budget=budget)
