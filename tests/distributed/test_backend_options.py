"""What needs no Ray: flags, address parsing, sharding, matrix files and cell checks."""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path
from typing import Any

import pytest

from agl_bench.app.cli import main
from agl_bench.core.errors import AglError, DependencyError
from agl_bench.data.manifest import Manifest
from agl_bench.distributed.cluster import _host_port, probe, require_ray
from agl_bench.distributed.matrix import load_matrix, run_matrix
from agl_bench.distributed.run import shard_areas


def test_shards_are_contiguous_near_equal_and_cover_every_area() -> None:
    ids = [f"a{i}" for i in range(7)]
    shards = shard_areas(ids, 3)
    assert [len(s) for s in shards] == [3, 2, 2]
    assert [a for s in shards for a in s] == ids
    assert shard_areas(ids[:2], 5) == [["a0"], ["a1"]]  # never an empty shard


def test_addresses_parse_and_a_closed_port_is_named() -> None:
    assert _host_port("10.0.0.5:6379") == ("10.0.0.5", 6379)
    assert _host_port("ray://head:10001") == ("head", 10001)
    assert _host_port("auto") is None
    with pytest.raises(AglError, match="not HOST:PORT"):
        _host_port("justahost")
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(AglError, match=f"cannot reach the Ray cluster at 127.0.0.1:{port}"):
        probe(f"127.0.0.1:{port}")


def test_ray_flags_need_the_ray_backend(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--agent", "random", "--address", "10.0.0.5:6379"]) == 1
    assert "add --backend ray" in capsys.readouterr().err


def test_without_ray_the_message_holds_the_pip_command(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(DependencyError, match=r'pip install "agl-bench\[ray\]"'):
        require_ray()


def test_matrix_files_are_checked_naming_the_key(tmp_path: Path, manifest_path: Path) -> None:
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps({"agents": ["random"], "budget": [10]}))
    with pytest.raises(AglError, match="unknown keys \\['budget'\\]"):
        load_matrix(bad)
    bad.write_text(json.dumps({"agents": "random"}))
    with pytest.raises(AglError, match="'agents' must be a non-empty list"):
        load_matrix(bad)
    bad.write_text(json.dumps({"agents": ["random"], "manifests": [str(manifest_path)]}))
    bad.write_text(json.dumps({**json.loads(bad.read_text()), "tracks": ["search"]}))
    with pytest.raises(AglError, match="paper-track episodes, but 'tracks' lists only"):
        load_matrix(bad)


def test_a_toml_matrix_runs_locally_and_keeps_valid_cells(
    tmp_path: Path, manifest_path: Path
) -> None:
    spec = tmp_path / "m.toml"
    spec.write_text(
        f'agents = ["blind"]\nmanifests = ["{manifest_path}"]\nbudgets = [8, "default"]\n'
        "distances = [4, 5]\n",
        encoding="utf-8",
    )
    cells = load_matrix(spec)
    assert [c.budget for c in cells] == [8, 10]
    first = run_matrix(cells, tmp_path / "out")
    assert [r.status for r in first] == ["ran", "ran"]
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert [c["file"] for c in index["cells"]] == [f"{c.id}.json" for c in cells]
    # A valid file of another cell copied over this one is not taken for it.
    other = tmp_path / "out" / f"{cells[1].id}.json"
    other.write_bytes((tmp_path / "out" / f"{cells[0].id}.json").read_bytes())
    second = run_matrix(cells, tmp_path / "out")
    assert [r.status for r in second] == ["kept", "ran"]
    assert "protocol.budget is 8, not 10" in str(second[1].note)


def test_resume_keeps_nothing_a_broken_index_does_not_vouch_for_nor_a_forged_path(
    tmp_path: Path, manifest_path: Path
) -> None:
    """Before, with index.json missing or broken, a forged cell (random at SR 1.0, teleporting
    paths and re-scored metrics) was kept as complete and valid."""
    from agl_bench.score.results import rescore, results_hash

    spec = tmp_path / "m.toml"
    spec.write_text(
        f'agents = ["random"]\nmanifests = ["{manifest_path}"]\ndistances = [4]\n',
        encoding="utf-8",
    )
    cells = load_matrix(spec)
    out = tmp_path / "out"
    run_matrix(cells, out)
    (out / "index.json").write_text("{broken")
    again = run_matrix(cells, out)  # even a genuine file: nothing vouches for it
    assert [r.status for r in again] == ["ran"]
    assert "index.json does not record it" in str(again[0].note)
    cell_file = out / f"{cells[0].id}.json"
    doc = json.loads(cell_file.read_text())
    cols = doc["protocol"]["grid"]["cols"]
    for r in doc["episodes"]:  # teleport: the start, then the goal cell
        r["path"] = [r["path"][0], r["goal"][0] * cols + r["goal"][1]]
        r["steps"], r["success"], r["final_distance"] = 1, True, 0
    doc["metrics"] = rescore(doc)
    cell_file.write_text(json.dumps(doc))
    index = json.loads((out / "index.json").read_text())
    index["cells"][0]["results_sha256"] = results_hash(doc)  # an index that vouches for it
    (out / "index.json").write_text(json.dumps(index))
    third = run_matrix(cells, out)
    assert [r.status for r in third] == ["ran"]
    assert "a step moves to a neighbouring cell" in str(third[0].note)
    assert third[0].doc["metrics"]["sr"] < 0.5


def test_an_error_raised_in_a_worker_comes_back_as_itself() -> None:
    from agl_bench.core.errors import ProtocolError
    from agl_bench.distributed.cluster import unwrap

    class TaskError(Exception):  # the shape of ray.exceptions.RayTaskError
        def __init__(self, cause: BaseException) -> None:
            super().__init__("task failed")
            self.cause = cause

    original = ProtocolError("manifest M has no 'ground' goals")
    assert unwrap(TaskError(original)) is original
    wrapped = RuntimeError("outer")
    wrapped.__cause__ = TaskError(original)  # Ray Data wraps the task error once more
    assert unwrap(wrapped) is original
    other = unwrap(TaskError(KeyError("x")))
    assert isinstance(other, AglError) and "KeyError" in str(other)


def test_the_local_backend_runs_an_agent_object_that_is_callable(manifest: Manifest) -> None:
    """An agent instance with ``__call__`` is an agent, not a factory to call."""
    from agl_bench.agents.random_agent import RandomAgent
    from agl_bench.distributed.run import run_agent

    class CallableRandom(RandomAgent):
        def __call__(self, *args: object) -> None:
            raise AssertionError("the agent was called as a factory")

    doc = run_agent(CallableRandom(), manifest, trials=1, salt="ab12")
    assert doc["agent"]["name"] == "random" and doc["episodes"]
    factory = run_agent(RandomAgent, manifest, trials=1, salt="ab12")  # a class: a factory
    assert factory["episodes"] == doc["episodes"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"grid": 5.5}, r"'grid' holds 5\.5; it must be a whole number in 2\.\.32"),
        ({"budgets": [257]}, r"'budgets' holds 257; it must be a whole number in 1\.\.256"),
        ({"seeds": [-1]}, r"'seeds' holds -1"),
        ({"seeds": [2**40]}, r"'seeds' holds 1099511627776"),
        ({"trials": 101}, r"'trials' holds 101; it must be a whole number in 1\.\.100"),
        ({"seeds": list(range(5000)), "budgets": [4, 5, 6]}, r"plans 15,000 cells"),
    ],
)
def test_a_matrix_keeps_the_command_lines_bounds(
    tmp_path: Path, manifest_path: Path, extra: dict[str, Any], message: str
) -> None:
    """Before, a matrix took grid 5.5, budget 257, negative and 2^40 seeds, 101 trials and a
    5M-cell plan that `run` refuses."""
    from agl_bench.distributed.matrix import matrix_cells

    raw = {"agents": ["random"], "manifests": [str(manifest_path)], **extra}
    with pytest.raises(AglError, match=message):
        matrix_cells(raw, "m.json")


def test_a_port_that_answers_but_speaks_no_http2_is_named() -> None:
    """A listener that sends nothing, or HTTP/1: not a Ray cluster, said within the timeout."""
    import threading

    for reply in (b"", b"HTTP/1.1 400 Bad Request\r\n\r\n"):
        server = socket.socket()
        server.bind(("127.0.0.1", 0))
        server.listen(4)
        port = server.getsockname()[1]

        def answer(srv: socket.socket = server, text: bytes = reply) -> None:
            conn, _ = srv.accept()
            with conn:
                if text:
                    conn.sendall(text)
                conn.recv(64)

        thread = threading.Thread(target=answer, daemon=True)
        thread.start()
        try:
            with pytest.raises(AglError, match=f"something answers at 127.0.0.1:{port}, but not"):
                probe(f"127.0.0.1:{port}", timeout=0.5)
        finally:
            server.close()
            thread.join(2)
