"""The light install: the core runs without any optional package, and a command that needs one
names the extra and its pip line instead of the catch-all "unexpected" message.

The optional packages are hidden from a child interpreter by an import hook (they are installed
in the test environment), so this checks what a ``pip install agl-bench`` user meets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agl_bench.core.errors import OPTIONAL_PACKAGES, DependencyError, missing_extra

#: A child interpreter in which every optional package fails to import, as when not installed.
HIDE = """
import importlib.abc, sys
HIDDEN = set(sys.argv.pop(1).split(","))
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in HIDDEN:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Hide())
from agl_bench.app.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _cli(hidden: list[str], *argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", HIDE, ",".join(hidden), *argv],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
        check=False,
    )


def test_the_core_runs_without_any_optional_package(manifest_path: Path, tmp_path: Path) -> None:
    done = _cli(
        list(OPTIONAL_PACKAGES),
        "run",
        "--agent",
        "random",
        "--manifest",
        str(manifest_path),
        "--trials",
        "2",
        "--out",
        "r.json",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["agent"]["name"] == "random" and doc["reference"]
    blind = _cli(list(OPTIONAL_PACKAGES), "run", "--agent", "blind", "--manifest",
                 str(manifest_path), "--out", "b.json", cwd=tmp_path)  # fmt: skip
    assert blind.returncode == 0, blind.stderr[-2000:]
    # and the leaderboard: its schema check is part of the core
    board = _cli(list(OPTIONAL_PACKAGES), "leaderboard", "--out", "board.html", cwd=tmp_path)
    assert board.returncode == 0, board.stderr[-2000:]
    assert (tmp_path / "board.html").stat().st_size > 1000


@pytest.mark.parametrize(
    ("hidden", "argv", "extra"),
    [
        (["safetensors", "torch"], ["run", "--agent", "belief"], "agents"),
        (["safetensors", "torch"], ["run", "--agent", "gomaa"], "agents"),
        (["torch", "stable_baselines3", "sb3_contrib"], ["run", "--agent", "ppo"], "agents"),
    ],
)
def test_a_learned_agent_without_its_extra_names_the_extra(
    hidden: list[str], argv: list[str], extra: str, manifest_path: Path, tmp_path: Path
) -> None:
    done = _cli(hidden, *argv, "--manifest", str(manifest_path), cwd=tmp_path)
    assert done.returncode == 1
    assert f"agl-bench[{extra}]" in done.stderr and "torch==2.13.0" in done.stderr
    assert "unexpected" not in done.stderr
    assert not (tmp_path / "results.json").exists()


def test_missing_extra_knows_each_optional_package() -> None:
    for name, (extra, _) in OPTIONAL_PACKAGES.items():
        error = missing_extra(ModuleNotFoundError(f"No module named {name!r}", name=f"{name}.x"))
        assert isinstance(error, DependencyError) and f"[{extra}]" in str(error)
    assert missing_extra(ModuleNotFoundError("No module named 'numpyy'", name="numpyy")) is None
    assert missing_extra(ValueError("torch")) is None


def test_the_light_extras_hold_no_cuda_build() -> None:
    """The README's learned-agent line pins torch's CPU build; the extra itself holds neither
    torchvision nor open_clip (the [clip] extra does)."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    root = Path(__file__).resolve().parents[2]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    assert extras["agents"] == ["agl-bench[rl,encoders]"]
    for name in ("rl", "encoders"):
        assert not any(dep.startswith(("torchvision", "open_clip")) for dep in extras[name])
    assert all(not dep.startswith("torch") for dep in project["dependencies"])
    readme = (root / "README.md").read_text()
    assert 'pip install "torch==2.13.0" -e ".[agents]"' in readme
