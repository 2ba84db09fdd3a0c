"""What a learned agent loaded is typed, not spelt: ``loads_checkpoint`` and
``checkpoint_folder`` (a path, None in memory) decide what results record, for every built-in
learned agent through the one :class:`~agl_bench.agents.checkpoint.LearnedAgent` base."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from agl_bench.agents import make_agent
from agl_bench.agents.checkpoint import SHIPPED, LearnedAgent
from agl_bench.core.errors import CheckpointError
from agl_bench.run.agent_record import agent_block, checkpoint_sha256, loaded_checkpoint


@pytest.mark.parametrize("name", ["ppo", "airloc", "dit", "belief", "gomaa", "mask-gomaa"])
def test_a_shipped_checkpoint_is_recorded_by_its_folder(name: str) -> None:
    agent = make_agent(name)
    assert isinstance(agent, LearnedAgent) and agent.loads_checkpoint
    folder = agent.checkpoint_folder
    assert folder is not None and folder.parent == SHIPPED and agent.where == str(folder)
    assert loaded_checkpoint(agent) == (True, folder)
    assert agent_block(agent, None, name)["checkpoint_sha256"] == checkpoint_sha256(folder)


@pytest.mark.parametrize("name", ["ppo", "gomaa"])
def test_an_in_memory_model_is_recorded_as_such(name: str) -> None:
    shipped = make_agent(name)
    agent = type(shipped)(model=shipped.model, config=shipped.ckpt_config)
    assert agent.checkpoint_folder is None and agent.where == "(in memory)"
    assert agent.model is shipped.model  # adopted as it is (a training model stays put)
    assert loaded_checkpoint(agent) == (True, None)
    assert agent_block(agent, None, name)["checkpoint_sha256"] is None
    assert agent.config()["checkpoint"] == "(in memory)"


def test_an_in_memory_model_of_another_agent_is_refused() -> None:
    ppo = make_agent("ppo")
    airloc_cls = type(make_agent("airloc"))
    with pytest.raises(CheckpointError, match="is for agent 'ppo', not a airloc agent"):
        airloc_cls(model=ppo.model, config=ppo.ckpt_config)


def test_a_variant_without_a_model_records_no_checkpoint() -> None:
    agent = make_agent("belief-nolikelihood")
    assert loaded_checkpoint(agent) == (False, None)
    assert "checkpoint_sha256" not in agent_block(agent, None, "belief-nolikelihood")


def test_a_plugin_may_declare_its_checkpoint(tmp_path: Path) -> None:
    class Plugin:
        name = "mine"
        privileged = False
        stochastic = False
        loads_checkpoint = True
        checkpoint_folder: Any = str(tmp_path)

    assert loaded_checkpoint(Plugin()) == (True, tmp_path)
    Plugin.checkpoint_folder = 3
    with pytest.raises(CheckpointError, match="checkpoint_folder must be a path or None"):
        loaded_checkpoint(Plugin())
    Plugin.loads_checkpoint = "yes"  # type: ignore[assignment]
    assert loaded_checkpoint(Plugin()) == (False, None)  # only True itself declares it
