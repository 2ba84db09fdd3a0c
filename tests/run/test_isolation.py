"""Isolated evaluation: the agent runs in a sandboxed child and gets only its observations.

Each sandbox runs where it works here (bubblewrap, user namespaces through ``unshare``) and is
skipped with the reason elsewhere; the plain child process (``process``) runs everywhere.
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agl_bench.app.cli import main
from agl_bench.data.manifest import Manifest
from agl_bench.run.evaluate import evaluate
from agl_bench.run.isolation import (
    IsolatedAgent,
    IsolationError,
    choose,
    receive,
    send,
    works,
)
from agl_bench.run.runner import run_agent

AVAILABLE = {s: bool(shutil.which(s)) and works(s) for s in ("bwrap", "unshare")}
MODES = [
    pytest.param(
        m,
        marks=pytest.mark.skipif(
            m != "process" and not AVAILABLE[m], reason=f"{m} cannot start a sandbox here"
        ),
    )
    for m in ("bwrap", "unshare", "process")
]


def test_messages_round_trip_without_pickle() -> None:
    buf = io.BytesIO()
    arrays = [
        np.arange(12, dtype=np.int64).reshape(3, 4),
        np.ones((2, 2, 3), dtype=np.uint8),
        np.array([True, False]),
        np.zeros((0, 4), dtype=np.float32),
    ]
    send(buf, {"op": "x", "texts": ["a", "é"]}, arrays)
    buf.seek(0)
    header, got = receive(buf)
    assert header == {"op": "x", "texts": ["a", "é"]}
    assert all(
        a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(arrays, got, strict=True)
    )
    with pytest.raises(IsolationError, match="dtype object"):
        send(io.BytesIO(), {}, [np.array([object()], dtype=object)])


@pytest.mark.parametrize(
    "meta",
    [
        {"dtype": "object", "shape": [1]},  # what np.load(allow_pickle=True) would unpickle
        {"dtype": "V8", "shape": [1]},
        {"dtype": "float32", "shape": [-1]},
        {"dtype": "uint8", "shape": [1 << 40]},  # over the size limit: refused before reading
    ],
)
def test_a_hostile_message_is_refused(meta: dict[str, Any]) -> None:
    head = json.dumps({"h": {}, "a": [meta]}).encode()
    buf = io.BytesIO(len(head).to_bytes(8, "little") + head + b"\0" * 64)
    with pytest.raises(IsolationError):
        receive(buf)


def test_a_malformed_header_is_refused() -> None:
    head = b"not json"
    with pytest.raises(IsolationError, match="malformed"):
        receive(io.BytesIO(len(head).to_bytes(8, "little") + head))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("agent", ["random", "blind"])
def test_isolated_records_equal_in_process_ones(mode: str, agent: str, manifest: Manifest) -> None:
    here = evaluate(__import__("agl_bench").agents.make_agent(agent), manifest, salt="abc1")
    with IsolatedAgent(agent, {}, mode, manifest=manifest) as isolated:
        assert isolated.isolation == mode
        there = evaluate(isolated, manifest, salt="abc1")
    assert there.records == here.records and there.trials == here.trials


@pytest.mark.parametrize("mode", MODES)
def test_results_record_the_isolation_and_the_agent(mode: str, manifest: Manifest) -> None:
    doc = run_agent("random", manifest, trials=2, salt="ab", isolate=mode)
    assert doc["protocol"]["isolation"] == mode
    assert doc["agent"]["name"] == "random" and doc["agent"]["stochastic"] is True
    assert doc["agent"]["config"]["isolation"] == mode
    plain = run_agent("random", manifest, trials=2, salt="ab")
    assert plain["protocol"]["isolation"] == "none"
    assert plain["episodes"] == doc["episodes"] and plain["metrics"] == doc["metrics"]


def test_an_agent_object_is_refused_with_the_reason(manifest: Manifest) -> None:
    from agl_bench.agents import make_agent

    with pytest.raises(IsolationError, match="registry name"):
        run_agent(make_agent("random"), manifest, isolate="process")


def test_a_privileged_agent_is_not_isolated(manifest: Manifest) -> None:
    with pytest.raises(IsolationError, match="privileged"):
        run_agent("oracle", manifest, isolate="process")


@pytest.mark.parametrize("mode", [m for m in ("bwrap", "unshare") if AVAILABLE[m]])
def test_an_argument_cannot_bind_the_data_home_back_in(
    mode: str, manifest: Manifest, _data_home: Path
) -> None:
    _data_home.mkdir(parents=True, exist_ok=True)
    with pytest.raises(IsolationError, match="hides from the agent"):
        IsolatedAgent("random", {"checkpoint": str(_data_home)}, mode, manifest=manifest)
    with pytest.raises(IsolationError, match="hides from the agent"):
        IsolatedAgent("random", {"checkpoint": str(manifest.path)}, mode, manifest=manifest)


def test_no_sandbox_is_refused_naming_both(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("agl_bench.run.isolation.shutil.which", lambda name: None)
    with pytest.raises(IsolationError) as info:
        choose("auto")
    text = str(info.value)
    assert "bubblewrap" in text and "unshare" in text and "--isolate process" in text
    assert choose("process") == "process" and choose(None) == "none" and choose(False) == "none"
    with pytest.raises(IsolationError, match="one of"):
        choose("chroot")


def test_an_unknown_agent_fails_before_any_child(
    manifest_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.json"
    argv = ["run", "--agent", "no-such-agent", "--isolate", "process", "--quiet"]
    assert main([*argv, "--manifest", str(manifest_path), "--out", str(out)]) != 0
    assert "unknown agent 'no-such-agent'" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("mode", MODES)
def test_the_cli_runs_isolated(
    mode: str, manifest_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.json"
    argv = ["run", "--agent", "random", "--isolate", mode, "--quiet", "--trials", "1"]
    assert main([*argv, "--manifest", str(manifest_path), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["protocol"]["isolation"] == mode and doc["protocol"]["evaluator"] == "batched"
    assert "wrote" in capsys.readouterr().out
