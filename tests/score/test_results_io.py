"""The results file's text: readable layout, one episode record per line, same document."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agl_bench.data.manifest import Manifest
from agl_bench.run.runner import run_agent
from agl_bench.score.results import load_results, rescore, results_hash, results_json, write_results


def test_results_text_parses_to_the_same_document(manifest: Manifest, tmp_path: Path) -> None:
    doc = run_agent("random", manifest, trials=2)
    path = tmp_path / "r.json"
    write_results(path, doc)
    text = path.read_text(encoding="utf-8")
    back = load_results(path)
    assert back == json.loads(json.dumps(doc)) and results_hash(back) == results_hash(doc)
    lines = text.splitlines()
    # one record per line, right after the opening of the episodes list
    start = lines.index(' "episodes": [')
    records = lines[start + 1 : start + 1 + len(doc["episodes"])]
    assert [json.loads(r.rstrip(",")) for r in records] == doc["episodes"]
    assert lines[start + 1 + len(doc["episodes"])] == " ],"
    # the small sections keep the one-space indentation of the first release
    assert lines[0] == "{" and lines[1] == ' "schema_version": 1,' and text.endswith("}\n")
    assert '  "name": "random",' in lines


def test_a_file_in_the_first_release_layout_still_loads(manifest: Manifest, tmp_path: Path) -> None:
    doc = run_agent("random", manifest, trials=1)
    old = tmp_path / "old.json"
    old.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    back = load_results(old)
    assert results_hash(back) == results_hash(doc) and rescore(back) == back["metrics"]


def test_no_records_and_unicode(tmp_path: Path) -> None:
    doc = {"schema_version": 1, "agent": {"name": "désert"}, "episodes": []}
    text = results_json(doc)
    assert json.loads(text) == doc and "désert" in text and '"episodes": []' in text


def test_a_killed_writers_temporary_file_goes_with_the_next_write(tmp_path: Path) -> None:
    """``kill -9`` in the middle of ``atomic_write_bytes`` leaves ``.NAME.XXXXXXXX.tmp``; the
    next write of the same file removes it (its writer's lock died with it), and never a live
    writer's, which holds its lock."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from agl_bench.data.io import atomic_write_bytes, temp_files_of

    target = tmp_path / "page.html"
    script = (
        "import sys, time\n"
        "from agl_bench import io\n"
        "real = io.os.fsync\n"
        "def slow(fd):\n"
        "    print('writing', flush=True); time.sleep(60)\n"
        "io.os.fsync = slow\n"
        "io.atomic_write_bytes(sys.argv[1], b'x' * 100)\n"
    )
    writers = []
    for _ in range(2):
        proc = subprocess.Popen(
            [sys.executable, "-c", script, str(target)], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout is not None and proc.stdout.readline().strip() == "writing"
        writers.append(proc)
    dead, live = writers
    os.kill(dead.pid, signal.SIGKILL)
    dead.wait(10)
    temps = temp_files_of(target)
    assert len(temps) == 2  # both writers' files
    old = time.time() - 10
    for path in temps:
        os.utime(path, (old, old))  # older than the grace period
    try:
        atomic_write_bytes(target, b"<html>next</html>")
        left = temp_files_of(target)
        assert len(left) == 1  # the dead writer's went; the live one's stays
        assert target.read_bytes() == b"<html>next</html>"
    finally:
        live.kill()
        live.wait(10)
    atomic_write_bytes(target, b"<html>again</html>")
    assert temp_files_of(target) == []


def test_results_round_trip_through_json_and_bad_text_is_refused(
    manifest_path: Path, tmp_path: Path
) -> None:
    """``Results.to_json`` is the file's text; ``Results.from_json`` reads it back with the
    file's checks (schema version, keys), naming what it was given."""
    import agl_bench
    from agl_bench.app.api import Results
    from agl_bench.core.errors import ResultsError

    results = agl_bench.evaluate("random", manifest=str(manifest_path), trials=1)
    again = Results.from_json(results.to_json())
    assert again.doc == results.doc and again.sr == results.sr
    written = results.write(tmp_path / "r.json")
    assert written.read_text(encoding="utf-8") == results.to_json()
    old = {**results.doc, "schema_version": 0}
    with pytest.raises(ResultsError, match="pasted has schema_version=0"):
        Results.from_json(old, where="pasted")
    with pytest.raises(ResultsError, match="pasted is not JSON"):
        Results.from_json("{not json", where="pasted")
    with pytest.raises(ResultsError, match=r"lacks the keys \['episodes'\]"):
        Results.from_json({k: v for k, v in results.doc.items() if k != "episodes"})
