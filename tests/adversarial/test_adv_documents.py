"""Malformed user documents get a message naming the key, the value and the fix, never the
catch-all "unexpected" (hardening, second round): results files read by ``show``, ``reproduce``,
``render``, ``plot`` and ``show A B`` (the comparison); the environment's keyword arguments."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

from agl_bench.app.cli import main
from agl_bench.core.errors import ProtocolError
from agl_bench.data.manifest import load_manifest
from agl_bench.run.env import ENV_ID
from agl_bench.run.runner import run_agent

Doc = dict[str, Any]


@pytest.fixture(scope="module")
def results_doc(manifest_path: Path) -> Doc:
    return run_agent("random", load_manifest(manifest_path), trials=1, salt="5eed")


def _set(path: str, value: Any) -> Any:
    def edit(doc: Doc) -> None:
        *head, last = path.split(".")
        node = doc
        for key in head:
            node = node[key]
        node[last] = value

    return edit


CASES = [
    ("dataset.split", None, "dataset.split must be a non-empty string"),
    ("dataset.manifest_sha256", "abc", "dataset.manifest_sha256 must be 64 lower-case hex"),
    ("protocol.distances", "4,5", "protocol.distances must be a non-empty list"),
    ("protocol.distances", [4, "5"], r"protocol.distances\[1\] must be a whole number"),
    ("protocol.budget", "10", "protocol.budget must be a whole number in 1..256"),
    ("protocol.budget", 1e308, "protocol.budget must be a whole number"),
    ("protocol.trials", -1, "protocol.trials must be a whole number"),
    ("protocol.seeds", [0, 1, 2], r"protocol.seeds must be a list of 1 seeds"),
    ("protocol.grid", [5, 5], r"protocol.grid must be \{rows, cols\}"),
    ("protocol.modality", None, "protocol.modality must be a non-empty string"),
    ("agent.name", "x" * 300, "agent.name must be a non-empty string of at most 200"),
    ("agent.kwargs", "path=evil.zip", "agent.kwargs must be a JSON object"),
    ("metrics", [], "metrics must be a JSON object"),
    ("episodes", {}, "episodes must be a list"),
]


@pytest.mark.parametrize(("key", "value", "message"), CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("command", ["show", "reproduce", "render", "compare", "plot"])
def test_a_malformed_results_file_is_refused_with_the_key(
    results_doc: Doc,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    command: str,
    key: str,
    value: Any,
    message: str,
) -> None:
    doc = copy.deepcopy(results_doc)
    _set(key, value)(doc)
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    argv = {
        "show": ["show", str(path)],
        "reproduce": ["reproduce", str(path)],
        "render": ["render", str(path), "--episode", "x", "--out", str(tmp_path / "x.png")],
        "compare": ["show", str(path), str(path)],
        "plot": ["plot", str(path), "--out", str(tmp_path / "x.png")],
    }[command]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "unexpected" not in err, err
    assert re.search(message, err), err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("modality", [None, 3, ["aerial"], {"a": 1}])
def test_the_environment_refuses_a_modality_of_another_type(
    manifest_path: Path, modality: Any
) -> None:
    with pytest.raises(ProtocolError, match="unknown goal modality"):
        gym.make(ENV_ID, manifest=str(manifest_path), modality=modality)


@pytest.mark.parametrize(
    ("agent", "args", "message"),
    [
        (
            "sb3",
            {"path": "x.zip", "deterministic": "no"},
            "argument deterministic='no' must be bool",
        ),
        ("ppo", {"checkpoint": 5}, "argument checkpoint=5 must be str | pathlib.Path | None"),
        ("gomaa", {"checkpoint": ["a"]}, "argument checkpoint=['a'] must be"),
        ("belief", {"beam": "wide"}, "argument beam='wide' must be int | None"),
        ("random", {"name": "x" * 5000}, "cannot be built with ['name']"),
    ],
)
def test_agent_arguments_of_the_wrong_kind_are_refused_before_building(
    manifest_path: Path,
    capsys: pytest.CaptureFixture[str],
    agent: str,
    args: dict[str, Any],
    message: str,
) -> None:
    argv = ["run", "--agent", agent, "--manifest", str(manifest_path), "--quiet"]
    assert main([*argv, "--agent-args", json.dumps(args), "--out", "r.json"]) == 1
    err = capsys.readouterr().err
    assert message in err and "unexpected" not in err, err
    assert len(err) < 1000 and not Path("r.json").exists()
