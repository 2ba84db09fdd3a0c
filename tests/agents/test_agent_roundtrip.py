"""Each learned baseline trains for a few hundred steps, saves, loads and evaluates identically."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from agent_helpers import TinyEncoder, train_tiny

from agl_bench.agents import make_agent
from agl_bench.core.errors import CheckpointError, ProtocolError
from agl_bench.data.manifest import load_manifest
from agl_bench.run.evaluate import evaluate

STEPS = {"ppo": 256, "airloc": 300, "dit": 20}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, tiny_manifest_path: Path) -> dict:
    """Each agent trained once for the module (in its own data home)."""
    root = tmp_path_factory.mktemp("trained")
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AGL_BENCH_HOME", str(root / "home"))
        manifest = load_manifest(tiny_manifest_path)
        for agent, steps in STEPS.items():
            record = train_tiny(agent, manifest, TinyEncoder(), root / agent, steps)
            out[agent] = (root / agent, record)
    return out


def _paths(run) -> list[list[int]]:
    return [r["path"] for r in run.records]


@pytest.mark.parametrize("agent", ["ppo", "airloc", "dit"])
def test_train_save_load_evaluate(agent, trained, tiny_manifest, tiny_encoder) -> None:
    out, record = trained[agent]
    assert record["steps"] >= STEPS[agent]
    assert record["split_selected"] == "val"
    assert (out / "model.safetensors").is_file()
    config = json.loads((out / "config.json").read_text())
    assert config["agent"] == agent
    assert config["encoder_id"] == tiny_encoder.encoder_id
    assert config["manifest_sha256"] == tiny_manifest.sha256
    assert config["grid"] == [5, 5]
    assert (out / "last" / "state.pt").is_file()

    first = make_agent(agent, checkpoint=str(out), encoder=tiny_encoder)
    second = make_agent(agent, checkpoint=str(out), encoder=TinyEncoder())
    a = evaluate(first, tiny_manifest, split="test", trials=1, seed=3, salt="a3")
    b = evaluate(second, tiny_manifest, split="test", trials=1, seed=3, salt="a3")
    assert _paths(a) == _paths(b)
    # The plain gym loop takes valid actions only, and (deterministic DT) the same ones.
    g = evaluate(second, tiny_manifest, split="test", trials=1, seed=3, mode="gym", salt="a3")
    for rec in g.records:
        path = rec["path"]
        assert all(p != q for p, q in itertools.pairwise(path))  # no bumps into walls
    if agent == "dit":
        assert _paths(g) == _paths(a)


def test_training_is_deterministic(trained, tiny_manifest, tiny_encoder, tmp_path: Path) -> None:
    from safetensors.numpy import load_file

    train_tiny("ppo", tiny_manifest, tiny_encoder, tmp_path / "b", STEPS["ppo"])
    wa = load_file(str(trained["ppo"][0] / "model.safetensors"))
    wb = load_file(str(tmp_path / "b" / "model.safetensors"))
    assert wa.keys() == wb.keys()
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)


def test_resume_continues_from_last(tiny_manifest, tiny_encoder, tmp_path: Path) -> None:
    out = tmp_path / "dit"
    train_tiny("dit", tiny_manifest, tiny_encoder, out, 10, eval_every=5)
    record = train_tiny("dit", tiny_manifest, tiny_encoder, out, 20, eval_every=5)
    steps = [h["step"] for h in record["val_history"]]
    assert steps == [5, 10, 15, 20]  # the first two came from the first run


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"step": "ten"}, r"step='ten' is not a whole number"),
        ({"step": -3}, r"step=-3 is not a whole number"),
        ({"best": float("nan")}, r"best=nan is not a success ratio"),
        ({"best": 7}, r"best=7 is not a success ratio"),
        ({"history": "all of it"}, r"history is not a list"),
        ({"history": [{"step": 5}]}, r"history\[0\] is not a validation point"),
        ({"history": [{"step": 99, "sr": 0.5}]}, r"history\[0\].step=99 is not a whole number"),
        ({"seconds": -1}, r"seconds=-1 is not a duration"),
        ({"best_step": None}, r"best_step=None"),
    ],
)
def test_a_damaged_progress_file_is_refused_with_the_fix(
    tiny_manifest, tiny_encoder, tmp_path: Path, edit: dict, message: str
) -> None:
    """``last/progress.json`` edited or damaged: resuming says what is wrong and how to start
    afresh (before, a string step or a NaN best raised the catch-all "unexpected")."""
    from agl_bench.core.errors import TrainingError

    out = tmp_path / "dit"
    train_tiny("dit", tiny_manifest, tiny_encoder, out, 10, eval_every=5)
    progress = out / "last" / "progress.json"
    doc = json.loads(progress.read_text())
    progress.write_text(json.dumps({**doc, **edit}))
    with pytest.raises(TrainingError, match=message) as info:
        train_tiny("dit", tiny_manifest, tiny_encoder, out, 20, eval_every=5)
    assert "--no-resume" in str(info.value)
    doc = json.loads(progress.read_text())
    missing = {k: v for k, v in doc.items() if k != "history"}
    progress.write_text(json.dumps(missing))
    with pytest.raises(TrainingError, match=r"lacks \['history'\]"):
        train_tiny("dit", tiny_manifest, tiny_encoder, out, 20, eval_every=5)
    again = train_tiny("dit", tiny_manifest, tiny_encoder, out, 10, eval_every=5, resume=False)
    assert [h["step"] for h in again["val_history"]] == [5, 10]  # --no-resume trains afresh


@pytest.mark.parametrize("agent", ["dit", "ppo"])
def test_a_resume_state_of_another_network_is_refused(
    agent, tiny_manifest, tiny_encoder, tmp_path: Path
) -> None:
    """``last/state.pt`` holding another network's weights, or no weights at all (a damaged or
    swapped file): resuming names the file and ``--no-resume`` instead of a torch traceback."""
    import torch

    from agl_bench.core.errors import TrainingError

    out = tmp_path / agent
    steps = 10 if agent == "dit" else 256
    train_tiny(agent, tiny_manifest, tiny_encoder, out, steps, eval_every=steps // 2)
    state = out / "last" / "state.pt"
    saved = torch.load(state, weights_only=True)
    wrong = {k: torch.zeros(3, 3) for k in saved["model"]}
    for bad, message in (
        ({**saved, "model": wrong}, "does not fit this network"),
        ({"step": steps}, "holds no model or optimizer state"),
    ):
        torch.save(bad, state)
        with pytest.raises(TrainingError, match=message) as info:
            train_tiny(agent, tiny_manifest, tiny_encoder, out, 2 * steps, eval_every=steps // 2)
        assert "--no-resume" in str(info.value) and "state.pt" in str(info.value)


def test_refuses_other_encoder_and_grid(
    trained, tiny_manifest, tiny_encoder, tmp_path: Path, manifest10_path: Path
) -> None:
    out = trained["ppo"][0]
    other = make_agent("ppo", checkpoint=str(out), encoder=TinyEncoder(seed=1))
    with pytest.raises(CheckpointError, match="encoder"):
        evaluate(other, tiny_manifest, split="test", trials=1)
    agent = make_agent("ppo", checkpoint=str(out), encoder=tiny_encoder)
    with pytest.raises(CheckpointError, match="5x5 grid"):
        evaluate(agent, load_manifest(manifest10_path), split="test", trials=1, budget=20)
    with pytest.raises(CheckpointError, match="for agent 'ppo'"):
        make_agent("dit", checkpoint=str(out), encoder=tiny_encoder)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        make_agent("ppo", checkpoint=str(tmp_path / "nothing"))


def test_airloc_is_aerial_only(trained, tiny_manifest, tiny_encoder) -> None:
    out = trained["airloc"][0]
    agent = make_agent("airloc", checkpoint=str(out), encoder=tiny_encoder)
    with pytest.raises(ProtocolError, match="not applicable"):
        evaluate(agent, tiny_manifest, split="test", modality="text", trials=1)


@pytest.mark.parametrize("agent", ["ppo", "airloc", "dit"])
def test_the_agent_checker_passes(agent, trained, tiny_manifest) -> None:
    """Valid actions, determinism, batched = gym, order and batch independence, no leak."""
    from agl_bench.run.check import check_agent

    built = make_agent(agent, checkpoint=str(trained[agent][0]), encoder=TinyEncoder())
    report = check_agent(built, tiny_manifest, budget=10, episodes=30, gym_episodes=8)
    assert report.ok, report.failures()
    assert {r.name: r.status for r in report.results}["no-leak"] == "pass"
