"""The RL user's path: the env's manifest argument, the README's snippets, the Python API."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import agl_bench
from agl_bench.agent_api.base import Agent
from agl_bench.app.cli import main
from agl_bench.core.errors import AglError, ManifestError
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.run.runner import run_agent

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture()
def default_home(_data_home: Path, manifest_path: Path) -> Path:
    """A data home whose default manifest (synthetic-5x5-v3) is the small test manifest."""
    manifests = _data_home / "manifests"
    manifests.mkdir(parents=True, exist_ok=True)
    (manifests / "synthetic-5x5-v3").symlink_to(manifest_path, target_is_directory=True)
    return _data_home


def _snippet(section: str) -> str:
    """The first python block of a README section, as written."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    body = text.split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    match = re.search(r"```python\n(.*?)```", body, re.S)
    assert match, f"no python block in README section {section!r}"
    return match.group(1)


def test_the_readme_env_snippet_runs_as_written(default_home: Path) -> None:
    code = _snippet("Using the environment")
    namespace: dict[str, object] = {}
    exec(compile(code, "README.md", "exec"), namespace)
    env = namespace["env"]
    assert env.unwrapped.manifest.id == "synthetic-5x5-v3"  # type: ignore[attr-defined]
    assert env.unwrapped.budget == 10  # type: ignore[attr-defined]


def test_the_readme_training_snippet_runs(
    default_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """As written, but for the submit line: the packaged board knows the real default world,
    not this test's small one under its id (the example's test submits for real)."""
    pytest.importorskip("sb3_contrib")
    import torch

    monkeypatch.chdir(tmp_path)
    code = _snippet("Train your own agent and evaluate it from Python")
    kept = [line for line in code.splitlines() if not line.startswith("agl_bench.submit(")]
    assert len(kept) == len(code.splitlines()) - 1
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        namespace: dict[str, object] = {}
        exec(compile("\n".join(kept), "README.md", "exec"), namespace)
    finally:
        torch.set_num_threads(threads)
    results = namespace["results"]
    assert isinstance(results, agl_bench.Results)
    assert (tmp_path / "my_ppo.zip").is_file() and (tmp_path / "sr.png").is_file()
    assert agl_bench.load_results(tmp_path / "my_ppo.json").doc == results.doc
    assert results.doc["agent"]["name"] == "sb3" and results.doc["agent"]["origin"] == "built-in"
    assert results.doc["agent"]["kwargs"]["path"] == "my_ppo.zip"


def test_the_env_takes_ids_home_paths_and_no_manifest(
    default_home: Path, manifest_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    by_id = gym.make(agl_bench.ENV_ID, manifest="synthetic-5x5-v3").unwrapped
    default = gym.make(agl_bench.ENV_ID).unwrapped
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "m").symlink_to(manifest_path, target_is_directory=True)
    tilde = gym.make(agl_bench.ENV_ID, manifest="~/m").unwrapped
    as_path = gym.make(agl_bench.ENV_ID, manifest=Path(manifest_path)).unwrapped
    shas = {e.manifest.sha256 for e in (by_id, default, tilde, as_path)}  # type: ignore[attr-defined]
    assert len(shas) == 1
    with pytest.raises(ManifestError, match="no manifest at 'nope-v1'"):
        gym.make(agl_bench.ENV_ID, manifest="nope-v1")


def test_action_masks_is_the_info_mask(manifest_path: Path) -> None:
    env = gym.make(agl_bench.ENV_ID, manifest=str(manifest_path)).unwrapped
    with pytest.raises(gym.error.ResetNeeded):
        env.action_masks()  # type: ignore[attr-defined]
    _, info = env.reset(seed=1)
    for _ in range(6):
        assert env.action_masks().tolist() == info["action_mask"].tolist()  # type: ignore[attr-defined]
        action = int(np.flatnonzero(info["action_mask"])[-1])
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break


def test_verify_takes_an_id(default_home: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", "synthetic-5x5-v3"]) == 0
    assert capsys.readouterr().out.startswith("OK: ")
    assert main(["verify", "synthetic-9x9-v1"]) == 1
    assert "no manifest at 'synthetic-9x9-v1'" in capsys.readouterr().err


def test_import_stays_light() -> None:
    code = (
        "import sys, agl_bench; heavy = [m for m in ('torch', 'stable_baselines3', "
        "'agl_bench.app.api', 'agl_bench.run.runner', 'matplotlib') if m in sys.modules]; "
        "print(heavy)"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
    assert callable(agl_bench.evaluate) and callable(agl_bench.reference)


def test_evaluate_equals_the_runner_and_results_round_trip(
    manifest, manifest_path: Path, tmp_path: Path
) -> None:
    results = agl_bench.evaluate("random", manifest=str(manifest_path), trials=2)
    doc = run_agent("random", manifest, trials=2, salt=results.doc["protocol"]["salt"])
    assert results.doc["metrics"] == doc["metrics"]
    assert results.doc["episodes"] == doc["episodes"]
    assert results.sr == doc["metrics"]["sr"]
    assert results.per_distance == {
        int(c): m["sr"] for c, m in doc["metrics"]["per_distance"].items()
    }
    assert "random" in results.table() and "blind (exact)" in results.table()
    out = results.write(tmp_path / "r.json")
    with pytest.raises(AglError, match="exists; pass force=True"):
        results.write(out)
    assert agl_bench.load_results(out).doc == results.doc
    with pytest.raises(AglError, match="exists"):
        agl_bench.evaluate("random", manifest=manifest, out=out)
    four = agl_bench.evaluate("random", manifest=manifest, distances="4-5", trials=1)
    assert set(four.per_distance) == {4, 5}
    png = agl_bench.plot([results, four], tmp_path / "sr.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_agent_args_reach_the_constructor_and_the_results(manifest, manifest_path: Path) -> None:
    with pytest.raises(AglError, match="cannot be built with"):
        agl_bench.evaluate("random", manifest=manifest, agent_args={"nope": 1})
    with pytest.raises(AglError, match="agents given by name"):
        from agl_bench.agents import make_agent

        agl_bench.evaluate(make_agent("random"), manifest=manifest, agent_args={"x": 1})


def test_reference_matches_the_exact_values() -> None:
    blind = agl_bench.reference("blind", grid=5, budget=10)
    assert blind["exact"] and round(blind["mean"], 4) == 0.7967
    assert [round(blind["sr"][c], 4) for c in range(4, 9)] == [0.4833, 0.6, 0.9, 1.0, 1.0]
    walk = agl_bench.reference("random")
    assert [round(walk["sr"][c], 4) for c in range(4, 9)] == [0.1446, 0.0736, 0.0544, 0.022, 0.0177]
    search = agl_bench.reference("blind", track="search")
    assert round(search["mean"], 4) == 0.2222 and set(search["sr"]) == {
        "1-3",
        "4-6",
        "7-9",
        "10-14",
    }
    with pytest.raises(AglError, match="Did you mean 'blind'"):
        agl_bench.reference("blnd")


def test_submit_to_a_fresh_board(tmp_path: Path) -> None:
    path, _ = SyntheticBuilder(grid=5, n_train=1, n_val=1, n_test=2, cell_px=16, version=9).build(
        tmp_path / "m", progress=False
    )
    board = tmp_path / "board.json"
    results = agl_bench.evaluate("random", manifest=str(path), trials=1)
    with pytest.raises(AglError, match="not a dataset version this leaderboard knows"):
        agl_bench.submit(results, board)
    _, where, added = agl_bench.register_manifest(path, board)
    assert added and where == board
    outcome = agl_bench.submit(results, board, name="walker", reproduce=True)
    assert outcome.entry["name"] == "walker" and outcome.entry["tier"] == "reproduced"
    assert json.loads(board.read_text())["entries"][-1]["id"] == outcome.entry["id"]


def test_the_documented_minimal_agent_runs_through_the_python_api(manifest_path: Path) -> None:
    """An object with only ``act`` (the README's minimal agent) runs with the documented
    defaults: its class name, not privileged, stochastic; it once raised AttributeError from the
    results' agent block."""

    class First:
        def act(self, observation: dict, info: dict) -> int:
            return int(info["action_mask"].argmax())

    results = agl_bench.evaluate(First(), manifest=str(manifest_path), split="test", trials=1)
    agent = results.doc["agent"]
    assert (agent["name"], agent["privileged"], agent["stochastic"]) == ("First", False, True)
    assert 0.0 <= results.doc["metrics"]["sr"] <= 1.0 and len(results.doc["episodes"]) > 0


@pytest.mark.parametrize("batched", [False, True])
def test_an_exception_in_a_plugins_code_names_the_plugin(
    manifest_path: Path, batched: bool
) -> None:
    """A plug-in whose ``act`` raises gets a message that names it and its line, not the
    catch-all that asks to report an agl-bench bug; the original stays attached."""
    from agl_bench.run.evaluate import AgentCodeError

    class Broken:
        name = "broken"

        def act(self, observation: dict, info: dict) -> int:
            return {"up": 0}["north"]

    class BrokenBatch(Agent):
        name = "broken-batch"
        stochastic = False

        def reset_batch(self, batch: Any, seed: int) -> None:
            pass

        def act_batch(self, batch: Any) -> Any:
            raise KeyError("north")

        def act(self, observation: dict, info: dict) -> int:
            raise KeyError("north")

    agent = BrokenBatch() if batched else Broken()
    with pytest.raises(AgentCodeError, match=r"agent 'broken(-batch)?' raised KeyError") as info:
        agl_bench.evaluate(agent, manifest=str(manifest_path), split="test", trials=1)
    assert "test_api.py:" in str(info.value) and "not agl-bench's" in str(info.value)
    assert isinstance(info.value.__cause__, KeyError)


@pytest.mark.parametrize("action", [1.0, 1.7, "1", None])
def test_a_minimal_agent_returning_a_non_integer_action_is_refused(
    manifest_path: Path, action: Any
) -> None:
    """gymnasium's Discrete(4) holds no 1.0; the minimal-agent adapter used to cast it (and 1.7)
    down to 1 silently."""

    class Floats:
        def act(self, observation: dict, info: dict) -> Any:
            return action

    with pytest.raises(AglError, match=r"act must return an int action in 0\.\.3"):
        agl_bench.evaluate(Floats(), manifest=str(manifest_path), split="test", trials=1)
    gym_space = gym.spaces.Discrete(4)
    assert not gym_space.contains(action)  # the same rule as gymnasium's


def test_an_exception_in_a_built_in_agents_code_is_agl_benchs_to_fix() -> None:
    """The raise site walk counts every file of the package (the built-in agents now live in
    ``agl_bench/agents/``) as agl-bench's own: no plug-in site is named for it; a file outside
    the package is named."""
    import agl_bench.agents as agents_package
    from agl_bench.run.evaluate import _agent_raise_site

    def raise_from(filename: str) -> BaseException:
        """An exception whose traceback holds one frame, of code compiled as ``filename``."""
        source = "def act():\n    try:\n        raise KeyError('north')\n"
        source += "    except KeyError as exc:\n        return exc\n"
        namespace: dict[str, Any] = {}
        exec(compile(source, filename, "exec"), namespace)
        exc = namespace["act"]()
        assert isinstance(exc, KeyError)
        return exc

    built_in = str(Path(agents_package.__file__ or "").parent / "random.py")
    assert _agent_raise_site(raise_from(built_in)) is None
    assert _agent_raise_site(raise_from("/elsewhere/plugin.py")) == "plugin.py:3 in act"
