"""The command line end to end on the synthetic world, and its error messages."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from agl_bench.app.cli import build_parser, main


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_end_to_end_on_the_default_dataset(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, _data_home: Path
) -> None:
    code, out, _ = run(capsys, "build", "--areas", "3,2,3", "--cell-px", "24", "--quiet")
    assert code == 0 and "synthetic-5x5-v3: built" in out
    assert (_data_home / "manifests" / "synthetic-5x5-v3" / "manifest.json").exists()

    results = tmp_path / "random.json"
    code, out, _ = run(capsys, "run", "--agent", "random", "--out", str(results), "--quiet")
    assert code == 0
    assert "random exact (all pairs)" in out and "0.1446" in out and "SR per trial" in out
    doc = json.loads(results.read_text())
    for key in (
        "schema_version",
        "agent",
        "dataset",
        "protocol",
        "metrics",
        "episodes",
        "provenance",
    ):
        assert key in doc
    assert doc["protocol"]["trials"] == 5 and doc["protocol"]["seeds"] == [0, 1, 2, 3, 4]
    assert len(doc["episodes"]) == 5 * 3 * 25
    assert {"episode_id", "distance", "success", "steps", "path", "trial"} <= set(
        doc["episodes"][0]
    )
    for c in "45678":
        assert {"sr", "n", "ci_low", "ci_high", "spl"} <= set(doc["metrics"]["per_distance"][c])
    prov = doc["provenance"]
    assert prov["agl_bench_version"] and prov["python"] and prov["started"]

    code, out, _ = run(capsys, "show", str(results))
    assert code == 0 and "agent random" in out

    episode = doc["episodes"][0]["episode_id"]
    png = tmp_path / "path.png"
    code, _, _ = run(capsys, "render", str(results), "--episode", episode, "--out", str(png))
    assert code == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    oracle = tmp_path / "oracle.json"
    assert run(capsys, "run", "--agent", "oracle", "--out", str(oracle), "--quiet")[0] == 0
    assert json.loads(oracle.read_text())["agent"]["privileged"] is True
    plot = tmp_path / "sr.png"
    assert run(capsys, "plot", str(results), str(oracle), "--out", str(plot))[0] == 0
    assert plot.stat().st_size > 1000

    code, out, _ = run(capsys, "sweep", "--agent", "oracle", "--distance", "5")
    assert code == 0 and "budget sweep" in out


def test_run_on_a_given_manifest_with_options(
    capsys: pytest.CaptureFixture[str], manifest_path: Path, tmp_path: Path
) -> None:
    out_file = tmp_path / "r.json"
    code, _, _ = run(
        capsys,
        *("run", "--agent", "random", "--manifest", str(manifest_path), "--split", "val"),
        *("--distances", "5-6", "--trials", "2", "--seed", "3", "--modality", "text"),
        *("--out", str(out_file), "--quiet"),
    )
    assert code == 0
    doc = json.loads(out_file.read_text())
    assert doc["protocol"]["distances"] == [5, 6] and doc["protocol"]["seeds"] == [3, 4]
    assert doc["dataset"]["split"] == "val" and doc["protocol"]["modality"] == "text"


def test_reference_prints_the_exact_values(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "reference", "random", "--grid", "5", "--budget", "10")
    assert code == 0
    for value in ("0.1446", "0.0736", "0.0544", "0.0220", "0.0177"):
        assert value in out


def test_agents_lists_the_built_ins(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "agents")
    assert code == 0 and "random" in out and "oracle" in out and "privileged" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("run", "--agent", "randon"), "Did you mean 'random'"),
        (("build", "synthetik"), "Did you mean 'synthetic'"),
        (("run", "--agent", "random", "--trials"), None),  # argparse: usage error, exit 2
        (("run", "--agent", "random", "--distances", "9"), "C=9 is impossible"),
        (("run", "--agent", "random", "--budget", "0"), "budget"),
        (("run", "--agent", "random", "--grid", "7"), "does not match manifest"),
        (("reference", "random", "--grid", "5", "--distances", "12"), "impossible"),
    ],
)
def test_user_errors_are_messages_not_tracebacks(
    capsys: pytest.CaptureFixture[str],
    manifest_path: Path,
    argv: tuple[str, ...],
    message: str | None,
) -> None:
    argv = (*argv, "--manifest", str(manifest_path)) if argv[0] == "run" else argv
    if message is None:
        with pytest.raises(SystemExit) as exc:
            main(list(argv))
        assert exc.value.code == 2
        return
    code, _, err = run(capsys, *argv)
    assert code == 1 and message in err and "Traceback" not in err


def test_unknown_manifest_id(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "run", "--agent", "random", "--manifest", "masa-5x5-v9")
    assert code == 1 and "agl-bench build" in err


def test_tampered_manifest_is_refused_and_nothing_is_written(
    capsys: pytest.CaptureFixture[str], manifest_path: Path, tmp_path: Path
) -> None:
    copy = tmp_path / "m"
    shutil.copytree(manifest_path, copy)
    episodes = copy / "episodes" / "test.jsonl"
    episodes.write_text(episodes.read_text().replace('"distance":4', '"distance":4 ', 1))
    out_file = tmp_path / "r.json"
    out_file.write_text("keep me")
    code, _, err = run(  # --force: even allowed to overwrite, a failed run writes nothing
        capsys,
        "run",
        "--agent",
        "random",
        "--manifest",
        str(copy),
        "--out",
        str(out_file),
        "--force",
    )
    assert code == 1 and "modified after it was built" in err
    assert out_file.read_text() == "keep me"
    code, _, err = run(capsys, "verify", str(copy))
    assert code == 1 and "episodes/test.jsonl: sha256 differs" in err
    assert run(capsys, "verify", str(manifest_path))[0] == 0


def test_results_of_another_schema_are_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    bad = tmp_path / "old.json"
    bad.write_text(json.dumps({"schema_version": 0, "agent": {}}))
    code, _, err = run(capsys, "show", str(bad))
    assert code == 1 and "schema_version=0" in err
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    code, _, err = run(capsys, "show", str(broken))
    assert code == 1 and "not valid JSON" in err


def test_every_command_has_help_with_examples(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in sub.choices:  # type: ignore[union-attr]
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        assert "examples:" in capsys.readouterr().out, name
    with pytest.raises(SystemExit):
        main(["build", "synthetic", "--help"])
    assert "examples:" in capsys.readouterr().out


def test_console_script_runs() -> None:
    exe = shutil.which("agl-bench") or f"{sys.executable} -m agl_bench.app.cli"
    out = subprocess.run([*exe.split(), "--help"], capture_output=True, text=True, check=False)
    assert out.returncode == 0 and "examples:" in out.stdout


def test_a_stale_default_manifest_is_flagged(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from agl_bench.data import datasets

    assert run(capsys, "build", "--areas", "2,1,1", "--cell-px", "16", "--quiet")[0] == 0
    monkeypatch.setattr(datasets, "reference_hashes", lambda: {"synthetic-5x5-v3": "0" * 64})
    datasets._warned.clear()
    code, _, err = run(capsys, "run", "--agent", "oracle", "--quiet", "--out", os.devnull)
    assert code == 0 and "is not the synthetic-5x5-v3 this release builds" in err


def test_the_shipped_reference_hashes_name_the_default_manifests() -> None:
    from agl_bench.data.datasets import reference_hashes

    hashes = reference_hashes()
    assert set(hashes) >= {"synthetic-5x5-v3", "synthetic-10x10-v3", "synthetic-search-8x8-v3"}
    assert set(hashes) >= {"synthetic-5x5-v2", "synthetic-search-8x8-v2"}  # still submittable
    assert all(len(h) == 64 for h in hashes.values())


def test_writing_results_to_a_device_keeps_the_device() -> None:
    from agl_bench.data.io import atomic_write_bytes

    atomic_write_bytes(os.devnull, b"{}")
    assert not Path(os.devnull).is_file()  # still a character device, not a replaced file


def test_default_ids_build_on_first_use_and_other_ids_do_not(
    capsys: pytest.CaptureFixture[str], _data_home: Path
) -> None:
    from agl_bench.core.errors import ManifestError
    from agl_bench.data.datasets import resolve_manifest

    assert run(capsys, "build", "--areas", "1,1,1", "--cell-px", "16", "--quiet")[0] == 0
    assert resolve_manifest("synthetic-5x5-v3", quiet=True).id == "synthetic-5x5-v3"
    for other in ("synthetic-foo-v1", "synthetic-5x6-v1", "synthetic-5x5-v4"):
        with pytest.raises(ManifestError, match="no manifest at"):
            resolve_manifest(other, quiet=True)
    # The first release's default id names its successors.
    with pytest.raises(ManifestError, match=r"synthetic-5x5-v3 .*same bytes on every CPU"):
        resolve_manifest("synthetic-5x5-v1", quiet=True)


def test_a_deterministic_agent_runs_one_trial_and_says_why(
    capsys: pytest.CaptureFixture[str], manifest_path: Path, tmp_path: Path
) -> None:
    argv = ["run", "--manifest", str(manifest_path), "--quiet"]
    code, out, _ = run(capsys, *argv, "--agent", "blind", "--out", str(tmp_path / "b.json"))
    assert code == 0 and "one trial: the agent is deterministic" in out
    assert json.loads((tmp_path / "b.json").read_text())["protocol"]["trials"] == 1
    code, out, _ = run(capsys, *argv, "--agent", "random", "--out", str(tmp_path / "r.json"))
    assert code == 0 and "the agent is deterministic" not in out  # stochastic: 5 trials


def test_a_default_id_of_another_grid_is_not_built_on_a_typo(
    capsys: pytest.CaptureFixture[str], _data_home: Path
) -> None:
    """``--manifest synthetic-7x7-v3`` (a typo for 5x5) used to build a 7x7 world and run on it;
    only the default worlds the release knows are built by id, the others are named."""
    code, _, err = run(capsys, "run", "--agent", "random", "--manifest", "synthetic-7x7-v3")
    assert code == 1
    assert "unknown manifest id 'synthetic-7x7-v3'" in err and "synthetic-5x5-v3" in err
    assert "agl-bench build synthetic --grid 7" in err
    assert not (_data_home / "manifests" / "synthetic-7x7-v3").exists()
    assert not Path("results.json").exists()
