"""An outside agent package, installed for real, discovered through ``agl_bench.agents``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from agl_bench.agents import AGENTS
from agl_bench.core.errors import AglError, NotFoundError
from agl_bench.core.registry import Registry

PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "agl-always-down"
version = "0.0.1"

[project.entry-points."agl_bench.agents"]
always-down = "always_down:AlwaysDown"
act-only = "always_down:ActOnly"
no-act = "always_down:NoAct"

[tool.setuptools]
py-modules = ["always_down"]
"""

MODULE = '''
"""A tiny outside agent: down when it can, else right, else any valid action."""
import numpy as np

class AlwaysDown:
    name = "always-down"
    privileged = False
    stochastic = False

    def setup(self, spec):
        self.spec = spec

    def reset(self, observation, info, seed):
        pass

    def act(self, observation, info):
        mask = info["action_mask"]
        for action in (2, 1, 0, 3):
            if mask[action]:
                return action


class ActOnly:
    """The smallest plug-in there is: act alone (name, flags, setup and reset are defaults)."""

    def act(self, observation, info):
        return int(np.flatnonzero(info["action_mask"])[-1])


class NoAct:
    """Not an agent: it forgot act."""

    def step(self, observation):
        return 0
'''


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    src = tmp_path_factory.mktemp("plugin-src")
    (src / "pyproject.toml").write_text(textwrap.dedent(PYPROJECT))
    (src / "always_down.py").write_text(textwrap.dedent(MODULE))
    site = tmp_path_factory.mktemp("plugin-site")
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "--no-deps",
        "--no-build-isolation",
        "--no-index",
    ]
    cmd += ["--quiet", "--target", str(site), str(src)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        pytest.fail(f"installing the plug-in failed:\n{out.stdout}\n{out.stderr}")
    return site


def _cli(site: Path, home: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(site), AGL_BENCH_HOME=str(home))
    exe = shutil.which("agl-bench")
    cmd = [exe] if exe else [sys.executable, "-m", "agl_bench.app.cli"]
    return subprocess.run([*cmd, *argv], capture_output=True, text=True, env=env, check=False)


def test_outside_agent_is_listed_and_runs(
    plugin_site: Path, manifest_path: Path, tmp_path: Path, _data_home: Path
) -> None:
    listed = _cli(plugin_site, _data_home, "agents")
    assert listed.returncode == 0, listed.stderr
    assert "always-down" in listed.stdout and "agl-always-down" in listed.stdout
    out_file = tmp_path / "plugin.json"
    ran = _cli(
        plugin_site,
        _data_home,
        *("run", "--agent", "always-down", "--manifest", str(manifest_path)),
        *("--out", str(out_file), "--quiet"),
    )
    assert ran.returncode == 0, ran.stderr
    doc = json.loads(out_file.read_text())
    assert doc["agent"]["name"] == "always-down" and doc["protocol"]["evaluator"] == "gym"
    assert doc["protocol"]["trials"] == 1  # deterministic agent


@pytest.mark.slow
def test_a_minimal_act_only_plugin_runs_and_checks(
    plugin_site: Path, manifest_path: Path, tmp_path: Path, _data_home: Path
) -> None:
    out_file = tmp_path / "act-only.json"
    ran = _cli(
        plugin_site,
        _data_home,
        *("run", "--agent", "act-only", "--manifest", str(manifest_path)),
        *("--out", str(out_file), "--quiet", "--trials", "2"),
    )
    assert ran.returncode == 0, ran.stderr
    doc = json.loads(out_file.read_text())
    assert doc["agent"]["name"] == "act-only"
    assert doc["agent"]["privileged"] is False and doc["agent"]["stochastic"] is True
    checked = _cli(
        plugin_site,
        _data_home,
        *("check-agent", "act-only", "--manifest", str(manifest_path), "--episodes", "30"),
    )
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert "no-leak" in checked.stdout and "all checks passed" in checked.stdout


def test_a_plugin_without_act_gets_a_message_not_a_traceback(
    plugin_site: Path, manifest_path: Path, _data_home: Path
) -> None:
    ran = _cli(
        plugin_site, _data_home, "run", "--agent", "no-act", "--manifest", str(manifest_path)
    )
    assert ran.returncode == 1
    assert "no act(observation, info) method" in ran.stderr and "Traceback" not in ran.stderr


def test_registry_errors() -> None:
    reg: Registry[object] = Registry("agent")
    reg.add("a", "json:dumps")
    with pytest.raises(AglError, match="taken twice"):
        reg.add("a", "json:loads", origin="other-dist")
    with pytest.raises(NotFoundError, match="Did you mean 'a'"):
        reg.get("b" if False else "aa")
    reg.add("broken", "no_such_module_xyz:Thing")
    with pytest.raises(AglError, match="cannot be loaded"):
        reg.get("broken")
    assert "random" in AGENTS and "oracle" in AGENTS
