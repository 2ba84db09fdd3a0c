"""A training run can be watched: progress bar, TensorBoard events, a CSV log; threads set once."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from agent_helpers import TinyEncoder, train_tiny

from agl_bench.agents.training import CSV_LOG, LOG_FOLDER, TrainJob, train_agent
from agl_bench.data.manifest import Manifest

pytest.importorskip("stable_baselines3")


def _scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list[tuple[int, float]]] = {}
    for events in sorted(folder.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events))
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
    return out


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / CSV_LOG).open(newline="") as handle:
        return list(csv.DictReader(handle))


def test_ppo_logs_to_tensorboard_and_csv_and_resumes_them(
    tiny_manifest: Manifest, tmp_path: Path
) -> None:
    pytest.importorskip("tensorboard")
    out = tmp_path / "ppo"
    record = train_tiny("ppo", tiny_manifest, TinyEncoder(), out, 256, eval_every=128)
    scalars = _scalars(out / LOG_FOLDER)
    assert [s for s, _ in scalars["val/sr"]] == [128, 256]  # SB3 trains 64 envs x 32 steps
    assert "train/loss" in scalars and "train/entropy_loss" in scalars  # SB3's own scalars
    # and its rollout statistics, from the training world's episode infos (README, docs/results)
    for key in ("rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate"):
        assert key in scalars, sorted(scalars)
    assert all(1 <= length <= 10 for _, length in scalars["rollout/ep_len_mean"])  # B = 10
    assert all(0.0 <= rate <= 1.0 for _, rate in scalars["rollout/success_rate"])
    rows = _rows(out)
    assert [int(r["step"]) for r in rows] == [h["step"] for h in record["val_history"]]
    assert float(rows[-1]["val_sr"]) == record["val_history"][-1]["sr"]
    assert rows[0]["train/loss"] != "" and "val_sr_C4" in rows[0]
    again = train_tiny("ppo", tiny_manifest, TinyEncoder(), out, 512, eval_every=128)
    steps = [int(r["step"]) for r in _rows(out)]
    assert steps == [h["step"] for h in again["val_history"]] and steps[:2] == [128, 256]
    assert [s for s, _ in _scalars(out / LOG_FOLDER)["val/sr"]][-1] == steps[-1]


@pytest.mark.parametrize("agent, steps", [("dit", 6), ("airloc", 1200)])
def test_other_trainers_log_their_loss(
    agent: str, steps: int, tiny_manifest: Manifest, tmp_path: Path
) -> None:
    pytest.importorskip("tensorboard")
    out = tmp_path / agent
    train_tiny(agent, tiny_manifest, TinyEncoder(), out, steps, eval_every=steps // 2)
    scalars = _scalars(out / LOG_FOLDER)
    assert "train/loss" in scalars and len(scalars["val/sr"]) == 2
    assert len(_rows(out)) == 2


def test_threads_are_set_by_the_run_not_by_agents(tiny_manifest: Manifest, tmp_path: Path) -> None:
    import torch

    from agl_bench.agents import make_agent

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        make_agent("ppo")  # a constructor leaves the process's threads alone
        make_agent("gomaa")
        assert torch.get_num_threads() == 3
        job = TrainJob(
            agent="dit",
            manifest=tiny_manifest,
            out=tmp_path / "dit",
            steps=2,
            encoder=TinyEncoder(),
            progress=False,
            threads=1,
        )
        train_agent(job)
        assert torch.get_num_threads() == 1
        with pytest.raises(Exception, match="--threads must be >= 1"):
            train_agent(TrainJob(**{**job.__dict__, "threads": 0}))
    finally:
        torch.set_num_threads(before)
