"""Every registered agent is run through the agent checker somewhere in the test-suite."""

from __future__ import annotations

from agl_bench.agents import AGENTS

#: Where each built-in agent meets the checker.
CHECKED = {
    "random": "tests/run/test_sealed.py",
    "oracle": "tests/run/test_sealed.py",
    "blind": "tests/run/test_sealed.py",
    "ppo": "tests/agents/test_agent_roundtrip.py",
    "airloc": "tests/agents/test_agent_roundtrip.py",
    "dit": "tests/agents/test_agent_roundtrip.py",
    "sb3": "tests/agents/test_sb3.py",
    "gomaa": "tests/agents/test_agent_gomaa.py",
    "llm-geo": "tests/agents/test_agent_gomaa.py",
    "gomaa-goalblind": "tests/agents/test_agent_gomaa.py",
    "mask-gomaa": "tests/agents/test_agent_gomaa.py",
    "gomaa-sparse": "tests/agents/test_agent_gomaa.py",
    "gomaa-nohistory": "tests/agents/test_agent_gomaa.py",
    "belief": "tests/agents/test_belief.py",
    "belief-noprior": "tests/agents/test_belief.py",
    "belief-nolikelihood": "tests/agents/test_belief.py",
    "belief-greedy": "tests/agents/test_belief.py",
}


def test_every_built_in_agent_is_checked() -> None:
    built_in = {e.name for e in AGENTS.entries() if e.origin == "built-in"}
    assert built_in == set(CHECKED), (
        "register the new agent's checker test here: "
        f"missing {sorted(built_in - set(CHECKED))}, stale {sorted(set(CHECKED) - built_in)}"
    )
