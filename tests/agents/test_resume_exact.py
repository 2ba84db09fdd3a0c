"""A run killed after a checkpoint and resumed ends where the uninterrupted run ends.

Every built-in trainer saves, beside the weights and the optimiser, the state of everything random
in the run (its generators, torch's and numpy's global ones that stable-baselines3 draws from, the
training world's episodes in flight, SB3's last observation) and restores it on resume, so the
resumed run draws the same tasks, minibatches and actions: the same validation curve, the same
selected step and the same weights, byte for byte. Before, a resume reseeded from the step and
selected another checkpoint (val 0.68 at step 25 against 0.70 at step 35 in the hardening issue).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from agent_helpers import TINY_OPTIONS, TinyEncoder, train_tiny

from agl_bench.agents.training import Selector
from agl_bench.data.manifest import Manifest

#: agent -> (steps, eval_every, options): at least three checkpoints, so the kill falls mid-run.
RUNS: dict[str, tuple[int, int, dict[str, Any]]] = {
    "ppo": (512, 128, TINY_OPTIONS["ppo"]),
    "airloc": (480, 120, TINY_OPTIONS["airloc"]),
    "dit": (30, 10, TINY_OPTIONS["dit"]),
    "belief": (30, 10, TINY_OPTIONS["belief"]),
    "gomaa": (384, 128, {**TINY_OPTIONS["gomaa"], "gasp_eval_every": 10}),  # GASP saves twice
}


class Killed(Exception):
    """Stands in for kill -9 right after a checkpoint was written."""


def _train(agent: str, manifest: Manifest, out: Path) -> dict[str, Any]:
    steps, every, options = RUNS[agent]
    return train_tiny(agent, manifest, TinyEncoder(), out, steps, every, options=options)


def _killed_after(agent: str, manifest: Manifest, out: Path, n: int) -> None:
    """Train until the ``n``-th checkpoint (counting every stage's) is saved, then die."""
    original = Selector.checkpoint
    seen = [0]

    def checkpoint(self: Selector, *args: Any, **kwargs: Any) -> float:
        value = original(self, *args, **kwargs)
        seen[0] += 1
        if seen[0] == n:
            raise Killed
        return value

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Selector, "checkpoint", checkpoint)
        with pytest.raises(Killed):
            _train(agent, manifest, out)


def _curve(record: dict[str, Any]) -> list[tuple[Any, ...]]:
    """The validation curve and the training scalars beside it, without wall-clock times."""
    out = []
    for point in record["val_history"]:
        scores = {k: v for k, v in point.items() if k not in ("seconds", "train")}
        train = {k: v for k, v in point["train"].items() if not k.startswith("time/")}
        out.append((tuple(sorted(scores.items())), tuple(sorted(train.items()))))
    return out


def _weights(folder: Path) -> dict[str, bytes]:
    """The selected weights, tensor by tensor (the file's header also holds the wall time)."""
    from safetensors.numpy import load_file

    return {k: v.tobytes() for k, v in load_file(str(folder / "model.safetensors")).items()}


@pytest.mark.parametrize(
    ("agent", "kill_at"),
    [
        ("ppo", 2),
        ("airloc", 2),
        ("dit", 1),
        ("belief", 2),
        ("gomaa", 1),  # inside GASP
        ("gomaa", 4),  # inside the planner (GASP saved twice, then the planner's first two)
    ],
)
def test_a_resumed_run_ends_as_the_uninterrupted_one(
    agent: str, kill_at: int, tiny_manifest: Manifest, tmp_path: Path
) -> None:
    whole = _train(agent, tiny_manifest, tmp_path / "whole")
    _killed_after(agent, tiny_manifest, tmp_path / "resumed", kill_at)
    resumed = _train(agent, tiny_manifest, tmp_path / "resumed")
    assert _curve(resumed) == _curve(whole)
    assert resumed["selected_step"] == whole["selected_step"]
    assert resumed["options"] == whole["options"]
    assert _weights(tmp_path / "resumed") == _weights(tmp_path / "whole")
    if agent == "gomaa":
        gasp = tmp_path / "resumed" / "gasp"
        assert _weights(gasp) == _weights(tmp_path / "whole" / "gasp")


def test_a_state_without_its_random_part_resumes_with_a_note(
    tiny_manifest: Manifest, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A ``last/state.pt`` of an earlier release (no random state) still resumes, and says that
    the continuation is reseeded and will differ from an uninterrupted run."""
    import torch

    out = tmp_path / "dit"
    _killed_after("dit", tiny_manifest, out, 1)
    state = torch.load(out / "last" / "state.pt", weights_only=True)
    assert "random" in state
    del state["random"]
    torch.save(state, out / "last" / "state.pt")
    record = _train("dit", tiny_manifest, out)
    assert [h["step"] for h in record["val_history"]] == [10, 20, 30]
    assert "reseeded" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda r: r.update(torch="noise"), r"random\.torch"),
        (lambda r: r.update(numpy="{not json"), r"random\.numpy"),
        (lambda r: r["world"].update(pos=r["world"]["pos"][:1]), r"random\.world\.pos"),
        (
            lambda r: r.update(generators={"rng": '{"bit_generator": "MT0"}'}),
            r"random\.generators\.rng",
        ),
    ],
)
def test_a_tampered_random_state_is_refused_with_the_fix(
    edit: Any, message: str, tiny_manifest: Manifest, tmp_path: Path
) -> None:
    import torch

    from agl_bench.core.errors import TrainingError

    out = tmp_path / "dit"
    _killed_after("dit", tiny_manifest, out, 1)
    state = torch.load(out / "last" / "state.pt", weights_only=True)
    edit(state["random"])
    torch.save(state, out / "last" / "state.pt")
    with pytest.raises(TrainingError, match=message) as info:
        _train("dit", tiny_manifest, out)
    assert "--no-resume" in str(info.value)


def test_a_state_and_progress_of_two_checkpoints_are_refused(
    tiny_manifest: Manifest, tmp_path: Path
) -> None:
    """Stopped between writing ``state.pt`` and ``progress.json``: the two disagree on the step,
    and resuming says so instead of continuing from a mixture."""
    import torch

    from agl_bench.core.errors import TrainingError

    out = tmp_path / "dit"
    _killed_after("dit", tiny_manifest, out, 2)
    state = torch.load(out / "last" / "state.pt", weights_only=True)
    assert state["step"] == 20
    state["step"] = 10
    torch.save(state, out / "last" / "state.pt")
    with pytest.raises(TrainingError, match=r"from different checkpoints.*--no-resume"):
        _train("dit", tiny_manifest, out)
