"""The Ray backend gives the local backend's files: run, embed, sweep and matrix, byte for byte
(except a results file's provenance timing and command), also when a worker is killed mid-run."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from agl_bench.app.cli import main
from agl_bench.data.manifest import load_manifest

#: What may differ between two runs of the same evaluation: when it ran, its command line, and
#: the process's numerics (a Ray worker has its own threads and imports).
TIMING = ("started", "duration_s", "command", "numerics")


def _same_but_timing(a: dict[str, Any], b: dict[str, Any]) -> None:
    pa, pb = dict(a["provenance"]), dict(b["provenance"])
    for key in TIMING:
        pa.pop(key)
        pb.pop(key)
    assert pa == pb
    assert {k: v for k, v in a.items() if k != "provenance"} == {
        k: v for k, v in b.items() if k != "provenance"
    }


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


@pytest.mark.slow
def test_run_gomaa_on_ray_writes_the_local_results_file(
    ray_cluster: Any, dist_manifest_path: Path, tmp_path: Path
) -> None:
    common = ["run", "--agent", "gomaa", "--manifest", str(dist_manifest_path), "--quiet"]
    common += ["--trials", "2", "--distances", "4-5", "--salt", "ab12"]  # one salt for both
    assert main([*common, "--out", str(tmp_path / "local.json")]) == 0
    assert main([*common, "--backend", "ray", "--out", str(tmp_path / "ray.json")]) == 0
    local = json.loads((tmp_path / "local.json").read_text())
    ray_doc = json.loads((tmp_path / "ray.json").read_text())
    assert len(ray_doc["episodes"]) == 3 * 2 * 5 * 2  # 3 areas, 2 C, 5 episodes, 2 trials
    _same_but_timing(local, ray_doc)


@pytest.mark.slow
def test_a_worker_killed_mid_run_is_retried_and_changes_nothing(
    ray_cluster: Any, dist_manifest_path: Path, tmp_path: Path
) -> None:
    from ray_helpers import KillOnceAgent

    from agl_bench.distributed import run_agent

    manifest = load_manifest(dist_manifest_path)
    marker = tmp_path / "killed"
    factory = functools.partial(KillOnceAgent, str(marker))
    # 3 shards of one area on the cluster's 2 CPUs: one actor runs two shards in turn.
    on_ray = run_agent(factory, manifest, trials=2, backend="ray", workers=3, salt="ab12")
    assert marker.exists()  # a worker did die
    assert int(marker.read_text()) != __import__("os").getpid()  # and it was not this process
    local = run_agent(factory, manifest, trials=2, salt="ab12")  # the marker is there: none dies
    _same_but_timing(local, on_ray)


@pytest.mark.slow
def test_embed_on_ray_writes_the_local_cache_byte_for_byte(
    ray_cluster: Any, dist_manifest_path: Path, tmp_path: Path
) -> None:
    common = ["embed", "--manifest", str(dist_manifest_path), "--quiet", "--device", "cpu"]
    common += ["--batch-size", "16"]  # several forward passes per area and per text slice
    common += ["--split", "val", "--split", "test"]
    assert main([*common, "--cache-dir", str(tmp_path / "local")]) == 0
    assert main([*common, "--cache-dir", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    local, on_ray = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert any(name.endswith("texts/texts.json") for name in local)
    assert sum(name.endswith(".npy") for name in local) == 3  # 2 splits' cells + texts
    assert list(local) == list(on_ray)
    for name in local:
        assert local[name] == on_ray[name], name


def test_sweep_on_ray_prints_and_writes_what_the_local_sweep_does(
    ray_cluster: Any, dist_manifest_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = ["sweep", "--agent", "random", "--distance", "5", "--offsets", "0,2"]
    common += ["--manifest", str(dist_manifest_path), "--trials", "1", "--salt", "ab12"]
    assert main([*common, "--out", str(tmp_path / "local.json")]) == 0
    local_out = capsys.readouterr().out
    args = ["--backend", "ray", "--out-dir", str(tmp_path / "cells")]
    assert main([*common, *args, "--out", str(tmp_path / "ray.json")]) == 0
    ray_out = capsys.readouterr().out
    assert local_out.splitlines()[:4] == ray_out.splitlines()[:4]
    assert (tmp_path / "local.json").read_bytes() == (tmp_path / "ray.json").read_bytes()
    index = json.loads((tmp_path / "cells" / "index.json").read_text())
    assert [c["budget"] for c in index["cells"]] == [5, 7]


def _matrix(tmp_path: Path, manifest: Path) -> Path:
    spec = {
        "agents": ["random", "blind"],
        "manifests": [str(manifest)],
        "budgets": ["default", 12],
        "seeds": [0, 1],
        "trials": 1,
        "distances": "4-6",
        "salt": "ab12",  # local and Ray cells: the same run
    }
    path = tmp_path / "matrix.json"
    path.write_text(json.dumps(spec), encoding="utf-8")
    return path


def test_matrix_on_ray_equals_local_and_resumes_only_what_is_not_done(
    ray_cluster: Any, dist_manifest_path: Path, tmp_path: Path
) -> None:
    from agl_bench.distributed import load_matrix, run_matrix

    spec = _matrix(tmp_path, dist_manifest_path)
    cells = load_matrix(spec)
    assert len(cells) == 2 * 2 * 2  # agents x budgets x seeds (one manifest, one track)
    local = run_matrix(cells, tmp_path / "local", backend="local")
    on_ray = run_matrix(cells, tmp_path / "ray", backend="ray")
    assert [r.status for r in on_ray] == ["ran"] * 8
    for a, b in zip(local, on_ray, strict=True):
        _same_but_timing(a.doc, b.doc)
    index_local = json.loads((tmp_path / "local" / "index.json").read_text())
    index_ray = json.loads((tmp_path / "ray" / "index.json").read_text())
    assert [c["results_sha256"] for c in index_local["cells"]] == [
        c["results_sha256"] for c in index_ray["cells"]
    ]
    # Break three cells in three ways: gone, a record short, metrics that do not re-score.
    out = tmp_path / "ray"
    (out / f"{cells[0].id}.json").unlink()
    short = json.loads((out / f"{cells[1].id}.json").read_text())
    short["episodes"] = short["episodes"][:-1]
    (out / f"{cells[1].id}.json").write_text(json.dumps(short))
    edited = json.loads((out / f"{cells[2].id}.json").read_text())
    edited["metrics"]["sr"] = 1.0
    (out / f"{cells[2].id}.json").write_text(json.dumps(edited))
    again = run_matrix(cells, out, backend="ray")
    assert [r.status for r in again] == ["ran"] * 3 + ["kept"] * 5
    assert "records" in str(again[1].note) and "re-score" in str(again[2].note)
    for a, b in zip(local, again, strict=True):
        _same_but_timing(a.doc, b.doc)


def test_matrix_cli_lists_and_runs_cells(
    ray_cluster: Any, dist_manifest_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = _matrix(tmp_path, dist_manifest_path)
    assert main(["matrix", str(spec), "--dry-run"]) == 0
    assert "8 cells" in capsys.readouterr().out
    out = tmp_path / "m"
    assert main(["matrix", str(spec), "--out-dir", str(out), "--backend", "ray", "--quiet"]) == 0
    assert "8 ran, 0 kept" in capsys.readouterr().out
    assert main(["matrix", str(spec), "--out-dir", str(out), "--quiet"]) == 0  # local: all kept
    assert "0 ran, 8 kept" in capsys.readouterr().out


def test_an_unreachable_address_fails_at_once_naming_it(tmp_path: Path, _data_home: Path) -> None:
    pytest.importorskip("ray", reason='ray is not importable; pip install "agl-bench[ray]"')
    # A fresh process: in this one Ray is already initialised (and would be used as it is).
    command = [sys.executable, "-m", "agl_bench.app.cli", "run", "--agent", "random"]
    command += ["--backend", "ray", "--address", "127.0.0.1:1", "--quiet"]
    command += ["--out", str(tmp_path / "r.json"), "--manifest", "synthetic-5x5-v2"]
    proc = subprocess.run(  # --manifest is not built yet: the address fails first
        command,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 1
    assert "cannot reach the Ray cluster at 127.0.0.1:1" in proc.stderr
    assert not (tmp_path / "r.json").exists()
    assert not (_data_home / "manifests").exists()


def test_an_address_that_answers_but_is_not_ray_fails_quietly(
    tmp_path: Path, _data_home: Path
) -> None:
    """Something answers TCP there (a proxy's HTTP 404), so the probe passes and Ray retries:
    the command fails within its connect timeout, naming the address, and Ray's core retry
    lines (``gcs_client.cc ... Failed to get cluster ID``) stay off the terminal."""
    import socket
    import threading
    import time

    pytest.importorskip("ray", reason='ray is not importable; pip install "agl-bench[ray]"')
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(16)
    port = server.getsockname()[1]
    stop = threading.Event()

    def answer() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            with conn:
                conn.sendall(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n")

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    try:
        command = [sys.executable, "-m", "agl_bench.app.cli", "run", "--agent", "random"]
        command += ["--backend", "ray", "--address", f"127.0.0.1:{port}", "--quiet"]
        command += ["--out", str(tmp_path / "r.json")]
        t0 = time.monotonic()
        proc = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
        took = time.monotonic() - t0
    finally:
        stop.set()
        thread.join(5)
        server.close()
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert f"127.0.0.1:{port}" in proc.stderr and "unexpected" not in proc.stderr
    assert "gcs_client" not in proc.stderr and "Failed to get cluster ID" not in proc.stderr
    assert took < 90  # the connect timeout, not Ray's own minutes of retries
    assert not (tmp_path / "r.json").exists()
