"""The results file's text: readable layout, one episode record per line, same document."""

from __future__ import annotations

import json
from pathlib import Path

from agl_bench.manifest import Manifest
from agl_bench.results import load_results, rescore, results_hash, results_json, write_results
from agl_bench.runner import run_agent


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
