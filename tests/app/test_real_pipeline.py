"""The real-data path end to end (``scripts/real_pipeline.py``): a generated Masa fixture in its
official layout -> ``build --track search`` -> ``train-encoder`` -> ``train`` belief, GOMAA-Geo,
PPO, AiRLoc, DiT -> ``run`` -> ``submit`` (belief and GOMAA-Geo reproduced) -> ``leaderboard``,
each step its own ``agl-bench`` process, as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_real_dataset_to_leaderboard(tmp_path: Path) -> None:
    out = tmp_path / "pipe"
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "real_pipeline.py"), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    summary = json.loads((out / "pipeline.json").read_text())
    steps = [s["step"] for s in summary["steps"]]
    assert steps[:2] == ["build", "train-encoder"] and steps[-1] == "leaderboard"
    assert all(s["rc"] == 0 for s in summary["steps"])
    agents = ["random", "belief", "gomaa", "ppo", "airloc", "dit"]
    assert list(summary["results"]) == agents
    for r in summary["results"].values():  # every score beside the exact references
        assert r["blind_exact"] == pytest.approx(14 / 63, abs=1e-6)
        assert 0.0 <= r["ci"][0] <= r["sr"] <= r["ci"][1] <= 1.0
    encoder = out / "encoder.safetensors"
    from safetensors import safe_open

    with safe_open(str(encoder), framework="pt") as handle:
        info = json.loads((handle.metadata() or {})["info"])
    assert info["target"] == "aerial" and info["manifest_id"] == "masa-search-8x8-v3"
    for agent in agents[1:]:
        config = json.loads((out / "checkpoints" / agent / "config.json").read_text())
        assert config["encoder"] == f"default:{encoder}"
        assert config["manifest_id"] == "masa-search-8x8-v3"
    board = json.loads((out / "leaderboard.json").read_text())
    ours = {
        e["name"]: e for e in board["entries"] if e["track"]["manifest_id"] == "masa-search-8x8-v3"
    }
    assert set(ours) == set(agents)
    assert ours["belief"]["tier"] == ours["gomaa"]["tier"] == "reproduced"
    assert ours["ppo"]["tier"] == "self-reported"
