"""Output for scripts: ``--json`` on the listing commands, ``--force`` before overwriting a
results file, "did you mean" for mistyped flags, and what ``--help`` / ``agents`` import."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agl_bench.app.cli import main


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_agents_json(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "agents", "--json")
    doc = json.loads(out)
    assert code == 0 and set(doc) == {"agents", "warnings"}
    by_name = {a["name"]: a for a in doc["agents"]}
    assert {"random", "blind", "oracle", "gomaa"} <= set(by_name)
    assert set(by_name["random"]) == {"name", "origin", "target", "summary"}
    assert by_name["random"]["origin"] == "built-in"
    assert by_name["random"]["target"] == "agl_bench.agents.random_agent:RandomAgent"


def test_reference_json_paper_and_search(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "reference", "random", "--grid", "5", "--budget", "10", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["reference"] == "random" and doc["exact"] is True
    assert doc["grid"] == [5, 5] and doc["budget"] == 10 and doc["by"] == "distance"
    assert round(doc["sr"]["4"], 4) == 0.1446 and round(doc["sr"]["8"], 4) == 0.0177
    assert doc["pairs"]["8"] == 4 and doc["aggregation"] == "mean-over-C"

    code, out, _ = run(capsys, "reference", "blind", "--grid", "5", "--budget", "10", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["exact"] is True and round(doc["mean"], 4) == 0.7967
    assert doc["upper"] is None and doc["method"].startswith("exact")

    code, out, _ = run(capsys, "reference", "blind", "--track", "search", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["by"] == "bin" and doc["aggregation"] == "pooled"
    assert abs(doc["mean"] - 14 / 63) < 1e-9 and set(doc["sr"]) == {"1-3", "4-6", "7-9", "10-14"}


def test_verify_and_datasets_json(
    capsys: pytest.CaptureFixture[str], manifest_path: Path, tmp_path: Path
) -> None:
    code, out, _ = run(capsys, "verify", str(manifest_path), "--json")
    doc = json.loads(out)
    assert code == 0 and doc["ok"] is True and doc["problems"] == []
    assert len(doc["sha256"]) == 64 and doc["n_files"] > 0

    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(manifest_path, broken)
    (broken / "episodes" / "test.jsonl").write_text("{}\n")
    code, out, _ = run(capsys, "verify", str(broken), "--json")
    doc = json.loads(out)
    assert code == 1 and doc["ok"] is False and "episodes/test.jsonl" in doc["problems"][0]

    code, out, _ = run(capsys, "datasets", "--json")
    doc = json.loads(out)
    assert code == 0 and {d["name"] for d in doc["datasets"]} >= {"synthetic", "masa"}
    assert doc["manifests"] == [] and doc["manifests_dir"].endswith("manifests")


def test_an_existing_results_file_needs_force(
    capsys: pytest.CaptureFixture[str], manifest_path: Path, tmp_path: Path
) -> None:
    out_file = tmp_path / "r.json"
    out_file.write_text("keep me")
    args = ["run", "--agent", "random", "--manifest", str(manifest_path), "--quiet"]
    code, out, err = run(capsys, *args, "--out", str(out_file))
    assert code == 1 and "exists; pass --force" in err and "nothing was evaluated" in err
    assert out == "" and out_file.read_text() == "keep me"
    code, out, _ = run(capsys, *args, "--out", str(out_file), "--force")
    assert code == 0 and json.loads(out_file.read_text())["agent"]["name"] == "random"


def test_the_default_results_file_needs_force_too(
    capsys: pytest.CaptureFixture[str],
    manifest_path: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results.json").write_text("old")
    args = ["run", "--agent", "random", "--manifest", str(manifest_path), "--quiet"]
    code, _, err = run(capsys, *args)
    assert code == 1 and "results.json exists" in err
    assert (tmp_path / "results.json").read_text() == "old"


def test_sweep_out_needs_force(
    capsys: pytest.CaptureFixture[str], manifest_path: Path, tmp_path: Path
) -> None:
    out_file = tmp_path / "sweep.json"
    out_file.write_text("old")
    args = ["sweep", "--agent", "random", "--distance", "5", "--manifest", str(manifest_path)]
    code, out, err = run(capsys, *args, "--out", str(out_file))
    assert code == 1 and "--force" in err and "budget sweep" not in out
    assert out_file.read_text() == "old"
    code, _, _ = run(capsys, *args, "--trials", "1", "--out", str(out_file), "--force")
    assert code == 0 and json.loads(out_file.read_text())["distance"] == 5


@pytest.mark.parametrize(
    ("argv", "hint"),
    [
        (["run", "--agent", "random", "--budjet", "5"], "did you mean --budget?"),
        (["reference", "random", "--gird", "5"], "did you mean --grid?"),
        (["build", "synthetic", "--cell-pix", "16"], "did you mean --cell-px?"),
        (["rn", "--agent", "random"], "did you mean 'run'?"),
    ],
)
def test_mistyped_flags_get_a_suggestion(
    capsys: pytest.CaptureFixture[str], argv: list[str], hint: str
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and hint in err


def test_a_far_off_flag_gets_no_suggestion(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--agent", "random", "--xyzzy"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "unrecognized arguments: --xyzzy" in err
    assert "did you mean" not in err


HEAVY = ("torch", "transformers", "agl_bench.worlds", "agl_bench.dataset_builders.")


@pytest.mark.parametrize("argv", [["--help"], ["agents"], ["build", "--help"]])
def test_help_and_listing_import_no_builder_world_or_torch(argv: list[str]) -> None:
    code = (
        "import sys\n"
        "from agl_bench.app.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        f"heavy = {HEAVY!r}\n"
        "bad = sorted(m for m in sys.modules if m.startswith(heavy) and "
        "m != 'agl_bench.app.build_commands')\n"
        "print('LOADED', bad, file=sys.stderr)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "LOADED []" in out.stderr, out.stderr[-2000:]


def test_build_with_a_builder_loads_that_builder_only() -> None:
    code = (
        "import sys\n"
        "from agl_bench.app.cli import main\n"
        "try:\n"
        "    main(['build', 'synthetic', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('LOADED', sorted(m for m in sys.modules if m.startswith("
        "'agl_bench.dataset_builders.') and m.split('.')[-1] in "
        "('synthetic', 'masa', 'xbd', 'mmgag')), file=sys.stderr)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "LOADED ['agl_bench.dataset_builders.synthetic']" in out.stderr
    assert "--grid" in out.stdout and "examples:" in out.stdout
