"""The examples run from a fresh data home and do what they say."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_train_maskable_ppo_trains_evaluates_submits_and_plots(tmp_path: Path) -> None:
    pytest.importorskip("sb3_contrib")
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    cmd = [sys.executable, str(REPO / "examples" / "train_maskable_ppo.py"), "--out", str(out)]
    done = subprocess.run([*cmd, "--steps", "2048"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "trained MaskablePPO for 2048 steps" in done.stdout
    results = json.loads((out / "results.json").read_text())
    assert results["agent"]["name"] == "my-maskable-ppo"
    assert results["agent"]["registry_name"] == "sb3"
    assert results["agent"]["config"]["observation"] == "embeddings"
    assert results["dataset"]["manifest_id"] == "synthetic-5x5-v100"
    board = json.loads((out / "leaderboard.json").read_text())
    entry = board["entries"][-1]
    assert entry["name"] == "my-maskable-ppo" and entry["tier"] == "reproduced"
    assert (out / "sr.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "model.zip").is_file()
