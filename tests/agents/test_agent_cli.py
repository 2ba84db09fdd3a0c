"""The `train` command and the `--checkpoint` option stay light and fail clearly."""

from __future__ import annotations

import subprocess
import sys

from agl_bench.app.cli import main


def test_train_help_lists_examples(capsys) -> None:
    try:
        main(["train", "--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "agl-bench train --agent ppo" in out and "--checkpoint" in out


def test_listing_agents_imports_no_torch() -> None:
    code = (
        "import sys; from agl_bench.app.cli import main; main(['agents']); "
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    for name in ("ppo", "airloc", "dit"):
        assert name in out.stdout


def test_unknown_trainable_agent(capsys) -> None:
    assert main(["train", "--agent", "rnadom", "--steps", "10"]) == 1
    assert "unknown trainable agent 'rnadom'" in capsys.readouterr().err


def test_checkpoint_for_an_agent_without_one(capsys) -> None:
    assert main(["run", "--agent", "random", "--checkpoint", "x"]) == 1
    assert "cannot be built" in capsys.readouterr().err
