"""``agl-bench show`` with several files: one comparison table per setting; sweep files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agl_bench.app.cli import main
from agl_bench.data.manifest import Manifest
from agl_bench.run.runner import run_agent
from agl_bench.score.compare import group_runs, run_labels, setting_of
from agl_bench.score.results import write_results


@pytest.fixture()
def files(manifest: Manifest, tmp_path: Path) -> dict[str, Path]:
    docs = {
        "random.json": run_agent("random", manifest, trials=2),
        "oracle.json": run_agent("oracle", manifest),
        "b12.json": run_agent("random", manifest, trials=1, budget=12),
    }
    for name, doc in docs.items():
        write_results(tmp_path / name, doc)
    return {n: tmp_path / n for n in docs}


def _lines(out: str, start: str) -> list[str]:
    return [line for line in out.splitlines() if line.startswith(start)]


def test_two_files_give_one_comparison_table(files: dict[str, Path], capsys) -> None:
    assert main(["show", str(files["random.json"]), str(files["oracle.json"])]) == 0
    out = capsys.readouterr().out
    headers = _lines(out, "agent ")
    assert len(headers) == 1  # one table, not one per file
    cols = headers[0].split()
    assert cols[:4] == ["agent", "file", "trials", "n"]
    assert cols[4:9] == ["C=4", "C=5", "C=6", "C=7", "C=8"]
    assert "mean SR [95% CI]" in headers[0] and "norm. [95% CI]" in headers[0]
    doc = json.loads(files["random.json"].read_text())
    m = doc["metrics"]
    row = _lines(out, "random  ")[0]
    c4 = m["per_distance"]["4"]
    assert f"{c4['sr']:.3f} [{c4['ci_low']:.3f}, {c4['ci_high']:.3f}]" in row
    assert f"{m['sr']:.3f} [{m['sr_ci_low']:.3f}, {m['sr_ci_high']:.3f}]" in row
    assert f"{m['normalized']:.3f} [{m['normalized_ci_low']:.3f}," in row
    assert "random.json" in row and " 2 " in row and " 300 " in row  # trials, n = 2 x 150
    oracle = _lines(out, "oracle [privileged]")[0]
    assert "1.000 [" in oracle and "oracle.json" in oracle
    walk = _lines(out, "random walk (exact)")[0].split()
    assert walk[3:9] == ["0.1446", "0.0736", "0.0544", "0.0220", "0.0177", "0.0624"]
    blind = _lines(out, "blind (exact)")[0].split()
    assert blind[2:8] == ["0.4833", "0.6000", "0.9000", "1.0000", "1.0000", "0.7967"]
    assert "[privileged]: the agent reads state" in out and "95% CI:" in out
    assert "synthetic-5x5-v3" in out and "B=10, aerial goals, C=4-8" in out
    assert "provenance" not in out  # the single-file view is not repeated per file


def test_files_of_other_settings_get_a_note_and_a_table_each(
    files: dict[str, Path], capsys
) -> None:
    argv = [str(files[n]) for n in ("random.json", "b12.json", "oracle.json")]
    assert main(["show", *argv]) == 0
    out = capsys.readouterr().out
    assert out.startswith("note: these runs differ in budget;")
    assert "shown as 2 tables" in out
    assert len(_lines(out, "agent ")) == 2
    tables = out.split("\nagent ")
    assert "oracle.json" in tables[1] and "b12.json" not in tables[1]
    assert "b12.json" in tables[2] and "0.8850" in tables[2]  # blind mean at B=12


def test_one_file_keeps_the_detailed_view(files: dict[str, Path], capsys) -> None:
    assert main(["show", str(files["random.json"])]) == 0
    out = capsys.readouterr().out
    assert "SR per trial" in out and "provenance:" in out and "steps|success" in out


def test_show_reads_a_sweep_file(manifest: Manifest, tmp_path: Path, capsys) -> None:
    sweeps = []
    for agent in ("random", "oracle"):
        path = tmp_path / f"{agent}.json"
        argv = ["sweep", "--agent", agent, "--distance", "6", "--manifest", str(manifest.path)]
        assert main([*argv, "--trials", "1", "--offsets", "0,4", "--out", str(path)]) == 0
        sweeps.append(path)
    printed = capsys.readouterr().out
    assert main(["show", str(sweeps[0])]) == 0
    out = capsys.readouterr().out
    assert "Re-run" not in out and "budget sweep: agent random" in out
    table = out[out.index("B  ") :]
    assert table.strip() in printed  # the same table `agl-bench sweep` printed
    assert main(["show", *map(str, sweeps)]) == 0
    out = capsys.readouterr().out
    header = _lines(out, "agent ")[0].split()
    assert header == ["agent", "file", "B=6", "B=10"]
    assert _lines(out, "oracle [privileged]")[0].split()[2:4] == ["oracle.json", "1.000"]
    legacy = tmp_path / "old.json"  # a sweep file as older releases wrote it
    doc = json.loads(sweeps[0].read_text())
    legacy.write_text(json.dumps({k: doc[k] for k in ("agent", "distance", "sweep")}))
    assert main(["show", str(legacy)]) == 0
    assert "setting not recorded" in capsys.readouterr().out


def test_a_broken_sweep_file_is_named(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"agent": "x", "distance": 5, "sweep": [{"budget": 5}]}))
    assert main(["show", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "bad.json: sweep entry 0 lacks budget or metrics.sr" in err


def test_grouping_and_labels(files: dict[str, Path]) -> None:
    docs = [json.loads(files[n].read_text()) for n in ("random.json", "oracle.json", "b12.json")]
    groups = group_runs(docs)
    assert [g.members for g in groups] == [[0, 1], [2]]
    assert setting_of(docs[0]).differences(setting_of(docs[2])) == ["budget"]
    labels = run_labels([docs[0], docs[2], docs[1]], ["a/random.json", "b/b12.json", "o.json"])
    assert labels == ["random (random.json)", "random (b12.json)", "oracle [privileged]"]
    same = run_labels([docs[0], docs[0]], ["a/r.json", "b/r.json"])
    assert same == ["random (r.json)", "random (r.json) #2"]
