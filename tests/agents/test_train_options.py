"""Training options are checked before anything trains (``agl_bench/agents/options.py``): a
misspelt key,
a value of the wrong kind, an unbounded number or an unknown device is refused with the key, the
value and the fix, and ``--out`` stays as it was."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from agl_bench.agents.options import check_train_options, checked_options
from agl_bench.agents.ppo import DEFAULTS as PPO_DEFAULTS
from agl_bench.app.cli import main
from agl_bench.core.errors import TrainingError

BAD: list[tuple[str, dict[str, Any], str]] = [
    ("ppo", {"learning_rat": 1e-4}, r"unknown ppo option 'learning_rat'\. Did you mean 'learning_"),
    ("ppo", {"batch_size": 1e9}, r"batch_size must be in 1\.\.65536"),
    ("ppo", {"n_envs": 8.5}, r"n_envs must be a whole number"),
    ("ppo", {"hidden": [64, "wide"]}, r"hidden\[1\] must be a whole number"),
    ("ppo", {"hidden": []}, r"hidden must be a non-empty list"),
    ("dit", {"learning_rate": 1e308}, r"learning_rate must be in 1e-12\.\.10"),
    ("dit", {"learning_rate": "fast"}, r"learning_rate must be a number, got 'fast'"),
    ("dit", {"target_returns": [9, "x"]}, r"target_returns\[1\] must be a number"),
    ("airloc", {"gamma": True}, r"gamma must be a number, got True \(bool\)"),
    ("airloc", {"gamma": 1.5}, r"gamma must be in 0\.\.1"),
    ("belief", {"hidden": "big"}, r"hidden must be a non-empty list"),
    ("belief", {"temperature": 0.5}, r"Did you mean 'temperatures'"),
    ("gomaa", {"gasp_stepz": 3}, r"unknown gomaa option 'gasp_stepz'\. Did you mean 'gasp_steps'"),
    ("gomaa", {"gasp_walks": "everywhere"}, r"gasp_walks must be one of valid-fixed, public"),
    ("gomaa-sparse", {"episode_lengths": 3}, r"episode_lengths must be a non-empty string"),
    ("gomaa", {"backbone_config": [1]}, r"backbone_config must be a JSON object"),
    ("gomaa", {"pretrained": 7}, r"pretrained must be a folder or name"),
    ("gomaa", {"device": "potato"}, r"device must be 'cpu', 'cuda' or 'cuda:N'"),
    ("ppo", {"device": "cuda:x"}, r"device must be 'cpu', 'cuda' or 'cuda:N'"),
]


@pytest.mark.parametrize(("agent", "options", "message"), BAD, ids=[f"{a}-{o}" for a, o, _ in BAD])
def test_bad_options_are_refused_with_the_key_and_the_fix(
    agent: str, options: dict[str, Any], message: str
) -> None:
    with pytest.raises(TrainingError, match=message):
        check_train_options(agent, options)


def test_good_options_pass_and_keep_their_kinds() -> None:
    opts = checked_options("ppo", {"n_envs": 8.0, "hidden": [32, 32], "gamma": 1}, PPO_DEFAULTS)
    assert opts["n_envs"] == 8 and isinstance(opts["n_envs"], int)
    assert opts["gamma"] == 1.0 and isinstance(opts["gamma"], float)
    assert opts["learning_rate"] == PPO_DEFAULTS["learning_rate"]  # defaults filled in
    for agent, options in [
        ("dit", {"hidden": 16, "layers": 1, "target_returns": [9]}),
        ("airloc", {"embed": 16, "pretrain_steps": 0}),
        ("belief", {"hidden": [16], "temperatures": [0.5, 1.0], "device": "cpu"}),
        ("gomaa", {"stage": "gasp", "gasp_walks": "public", "backbone_config": {"n_layer": 1}}),
        ("gomaa-sparse", {"gasp_from": "runs/gomaa/gasp", "episode_lengths": "random"}),
        ("some-plugin", {"anything": object()}),  # a plug-in trainer checks its own
    ]:
        check_train_options(agent, options)


def test_a_cuda_device_without_a_gpu_says_so() -> None:
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA GPU")
    with pytest.raises(TrainingError, match="torch sees no CUDA GPU"):
        check_train_options("dit", {"device": "cuda"})


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--options", '{"learning_rat": 1e-4}'], "Did you mean 'learning_rate'"),
        (["--options", '{"learning_rate": NaN}'], "--options holds NaN"),
        (["--options", '{"learning_rate": Infinity}'], "--options holds Infinity"),
        (["--options", '"fast"'], "--options must be a JSON object"),
        (["--options", '{"batch_size": 1e9}'], "batch_size must be in 1..65536"),
        (["--device", "potato"], "device must be 'cpu', 'cuda' or 'cuda:N'"),
    ],
)
def test_the_cli_refuses_before_writing_anything(
    flags: list[str],
    message: str,
    manifest_path: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "run"
    argv = ["train", "--agent", "ppo", "--manifest", str(manifest_path), "--out", str(out)]
    assert main([*argv, "--steps", "64", *flags]) == 1
    err = capsys.readouterr().err
    assert message in err and "unexpected" not in err
    assert not out.exists()  # nothing written, nothing to clean up


def test_each_trainer_declares_its_options_as_one_typed_dataclass() -> None:
    """The options are frozen dataclasses; a run's are the defaults updated by what was given,
    checked, with attribute access; the module's DEFAULTS dict is the same declaration."""
    import dataclasses

    from agl_bench.agents import airloc, dit, ppo
    from agl_bench.agents.belief import train as belief_train
    from agl_bench.agents.gomaa.options import GomaaOptions
    from agl_bench.agents.options import TrainOptions

    for module, cls in (
        (ppo, ppo.PPOOptions),
        (airloc, airloc.AirLocOptions),
        (dit, dit.DiTOptions),
        (belief_train, belief_train.BeliefOptions),
    ):
        assert issubclass(cls, TrainOptions) and cls.defaults() == module.DEFAULTS
    opts = ppo.PPOOptions.from_options("ppo", {"n_envs": 8.0, "hidden": [32, 32]})
    assert opts.n_envs == 8 and isinstance(opts.n_envs, int) and opts.hidden == [32, 32]
    assert opts.learning_rate == ppo.PPOOptions().learning_rate and opts.device == "cpu"
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.n_envs = 9  # type: ignore[misc]
    with pytest.raises(TrainingError, match="Did you mean 'n_envs'"):
        ppo.PPOOptions.from_options("ppo", {"n_env": 8})
    gomaa = GomaaOptions.from_options("gomaa", {"gasp_steps": 10, "n_envs": 4}, free=("stage",))
    assert (gomaa.gasp_steps, gomaa.n_envs, gomaa.backbone) == (10, 4, "gpt2")
    assert set(ppo.PPOOptions.defaults()) < set(GomaaOptions.defaults())  # the planner's are PPO's
