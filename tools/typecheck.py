"""Run mypy on the whole ``agl_bench`` package as it is installed.

The repository keeps ``agents/``, ``dataset_builders/`` and ``leaderboard/`` as top-level folders
that install as ``agl_bench.agents`` and so on (see ``pyproject.toml``). mypy cannot follow that
mapping, so this script lays the installed package out as links in a temporary folder, runs
``mypy -p agl_bench`` there, and prints the errors with the repository's own paths.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MAPPED = {"agents": "agents", "dataset_builders": "dataset_builders", "leaderboard": "leaderboard"}


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="agl-typecheck-") as tmp:
        pkg = Path(tmp) / "agl_bench"
        pkg.mkdir()
        for entry in (ROOT / "agl_bench").iterdir():
            if entry.name != "__pycache__":
                (pkg / entry.name).symlink_to(entry)
        for name, folder in MAPPED.items():
            (pkg / name).symlink_to(ROOT / folder)
        cmd = [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml")]
        cmd += ["-p", "agl_bench"]
        env = dict(os.environ, MYPYPATH=tmp)
        out = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, check=False)
        text = out.stdout + out.stderr
        for name, folder in MAPPED.items():
            text = text.replace(f"agl_bench/{name}/", f"{folder}/")
        print(text, end="")
        return out.returncode


if __name__ == "__main__":
    sys.exit(main())
