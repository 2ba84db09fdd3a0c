"""Every wait over a couple of seconds says what is happening before it ends: loading a learned
agent, embedding a split on first use (a bar per split and view), validating inside ``train``."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from agl_bench.app.cli_support import announced


def test_a_slow_block_is_announced_while_it_runs(capsys: pytest.CaptureFixture[str]) -> None:
    during = ""
    with announced("loading agent x", after=0.1):
        deadline = time.monotonic() + 30  # a loaded machine may start the timer late
        while "..." not in during and time.monotonic() < deadline:
            time.sleep(0.05)
            during += capsys.readouterr().err  # the line is there before the work ends
    assert during == "loading agent x...\n"
    assert capsys.readouterr().err.startswith("loading agent x: done in ")


def test_a_quick_block_and_a_quiet_one_say_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    with announced("quick", after=5.0):
        pass
    with announced("quiet", active=False, after=0.0):
        time.sleep(0.2)
    assert capsys.readouterr().err == ""


def test_a_first_run_of_a_learned_agent_shows_its_load_and_its_embedding(
    manifest_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A fresh data home: the default encoder embeds the split under a bar of its own (before,
    the evaluation bar sat at 0 % for as long as the embedding took)."""
    pytest.importorskip("torch")
    from agl_bench.app.cli import main

    assert main(["run", "--agent", "belief", "--manifest", str(manifest_path)]) == 0
    err = capfd.readouterr().err
    assert "embed test (observe)" in err
    assert err.index("embed test (observe)") < err.rindex("belief: 100%")
    capfd.readouterr()
    assert main(["run", "--agent", "belief", "--manifest", str(manifest_path), "--force"]) == 0
    assert "embed test" not in capfd.readouterr().err  # cached: nothing to wait for
