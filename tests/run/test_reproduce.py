"""``agl-bench reproduce``: a genuine results file re-runs to identical records; a rewritten one,
another package version, another checkpoint or another manifest are named."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from agl_bench.app.cli import main
from agl_bench.core.errors import AglError, ResultsError
from agl_bench.data.manifest import Manifest
from agl_bench.run.agent_record import checkpoint_sha256, json_kwargs
from agl_bench.run.reproduce import compare_records, reproduce
from agl_bench.run.runner import run_agent
from agl_bench.score.results import rescore

Doc = dict[str, Any]


@pytest.fixture(scope="module")
def genuine(manifest_path: Path) -> Doc:
    from agl_bench.data.manifest import load_manifest

    return dict(run_agent("random", load_manifest(manifest_path), trials=2, seed=3))


@pytest.fixture()
def doc(genuine: Doc) -> Doc:
    return copy.deepcopy(genuine)


def _write(path: Path, doc: Doc) -> Path:
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def _shortest(start: list[int], goal: list[int], cols: int) -> list[int]:
    (r, c), (gr, gc) = start, goal
    cells = [r * cols + c]
    while r != gr:
        r += 1 if gr > r else -1
        cells.append(r * cols + c)
    while c != gc:
        c += 1 if gc > c else -1
        cells.append(r * cols + c)
    return cells


def _forge(doc: Doc) -> Doc:
    """Every path rewritten as a shortest path to the recorded goal, metrics recomputed."""
    cols = doc["protocol"]["grid"]["cols"]
    for rec in doc["episodes"]:
        rec["path"] = _shortest(rec["start"], rec["goal"], cols)
        rec["steps"], rec["success"], rec["final_distance"] = rec["distance"], True, 0
    doc["metrics"] = rescore(doc)
    return doc


# -- what results record --------------------------------------------------------------------------
def test_results_record_what_a_rerun_needs(genuine: Doc) -> None:
    from agl_bench import __version__

    agent = genuine["agent"]
    assert agent["origin"] == "built-in"
    assert agent["package"] == {"name": "agl-bench", "version": __version__}
    assert agent["kwargs"] == {} and "checkpoint_sha256" not in agent
    assert {"name", "privileged", "stochastic", "config"} <= set(agent)


def test_kwargs_are_recorded_as_json() -> None:
    assert json_kwargs({"checkpoint": Path("runs") / "ppo"}) == {"checkpoint": "runs/ppo"}
    assert json_kwargs({"model": object()}) is None
    assert json_kwargs(None) == {}


# -- a genuine file -------------------------------------------------------------------------------
def test_a_genuine_file_reproduces(
    tmp_path: Path, manifest_path: Path, genuine: Doc, capsys: pytest.CaptureFixture[str]
) -> None:
    results = _write(tmp_path / "r.json", genuine)
    assert main(["reproduce", str(results), "--manifest", str(manifest_path), "--quiet"]) == 0
    n = len(genuine["episodes"])
    assert f"reproduced: {n} records identical" in capsys.readouterr().out


def test_record_order_does_not_matter(doc: Doc, manifest: Manifest) -> None:
    doc["episodes"].reverse()
    report = reproduce(doc, manifest)
    assert report.ok and report.n_records == report.n_rerun == len(doc["episodes"])
    assert report.summary() == f"reproduced: {len(doc['episodes'])} records identical"


# -- records that the agent did not produce -------------------------------------------------------
def test_shortest_paths_to_the_goal_are_not_reproduced(
    tmp_path: Path, manifest_path: Path, doc: Doc, capsys: pytest.CaptureFixture[str]
) -> None:
    original = copy.deepcopy(doc["episodes"])
    forged = _forge(doc)
    assert forged["metrics"]["sr"] == 1.0
    results = _write(tmp_path / "forged.json", forged)
    assert main(["reproduce", str(results), "--manifest", str(manifest_path), "--quiet"]) == 1
    err = capsys.readouterr().err
    pairs = sorted(
        zip(original, forged["episodes"], strict=True),
        key=lambda p: (p[0]["trial"], p[0]["episode_id"]),
    )
    first = next(f for o, f in pairs if o != f)
    assert "not reproduced" in err
    assert f"first difference: episode {first['episode_id']!r}, trial {first['trial']}: " in err
    assert "the results file states" in err and "the re-run gives" in err


def test_every_key_is_compared(doc: Doc, manifest: Manifest) -> None:
    doc["episodes"][7]["note"] = "hand-written"
    report = reproduce(doc, manifest)
    assert not report.ok and report.n_differing == 1
    assert report.difference is not None and report.difference.key == "note"
    assert report.difference.episode_id == doc["episodes"][7]["episode_id"]


def test_a_missing_or_doubled_record_is_a_difference(genuine: Doc) -> None:
    records = genuine["episodes"]
    diff, count = compare_records(records[1:], records)
    assert diff is not None and diff.key is None and "the re-run has this record" in diff.reason
    assert count == 1
    diff, _ = compare_records([*records, records[0]], records)
    assert diff is not None and "twice" in diff.reason
    flipped = dict(records[0], success=int(records[0]["success"]))  # 1 is not true, 0 not false
    diff, _ = compare_records([flipped], [records[0]])
    assert diff is not None and diff.key == "success"


# -- what cannot be re-run here -------------------------------------------------------------------
def test_another_package_version_names_what_to_install(doc: Doc, manifest: Manifest) -> None:
    doc["agent"]["package"]["version"] = "0.0.0"
    with pytest.raises(AglError, match=r"agent\.package\.version='0\.0\.0'.*agl-bench==0\.0\.0"):
        reproduce(doc, manifest)


def test_a_plugin_that_is_not_installed(doc: Doc, manifest: Manifest) -> None:
    doc["agent"].update(name="their-agent", origin="their-dist")
    doc["agent"]["package"] = {"name": "their-dist", "version": "2.0"}
    with pytest.raises(AglError, match=r"not installed here; pip install 'their-dist==2\.0'"):
        reproduce(doc, manifest)


def test_a_file_from_before_reproduction_was_recorded(doc: Doc, manifest: Manifest) -> None:
    for key in ("origin", "package", "kwargs"):
        del doc["agent"][key]
    with pytest.raises(ResultsError, match=r"agent\.origin is missing"):
        reproduce(doc, manifest)


def test_another_manifest_is_refused(doc: Doc, manifest: Manifest) -> None:
    doc["dataset"]["manifest_sha256"] = "0" * 64
    with pytest.raises(AglError, match=r"pass --manifest PATH"):
        reproduce(doc, manifest)


def test_seeds_that_one_run_cannot_have(doc: Doc, manifest: Manifest) -> None:
    doc["protocol"]["seeds"] = [3, 7]
    with pytest.raises(ResultsError, match="not consecutive"):
        reproduce(doc, manifest)


def test_a_learned_agent_records_and_checks_its_checkpoint(doc: Doc, manifest: Manifest) -> None:
    from agl_bench.agents import make_agent
    from agl_bench.agents.checkpoint import shipped_checkpoint
    from agl_bench.run.agent_record import agent_block

    agent = make_agent("ppo")
    block = agent_block(agent, {}, "ppo")
    real = checkpoint_sha256(shipped_checkpoint("ppo"))
    assert block["checkpoint_sha256"] == real and set(real) == {"config.json", "model.safetensors"}
    doc["agent"] = {**block, "checkpoint_sha256": {**real, "model.safetensors": "0" * 64}}
    with pytest.raises(AglError, match=r"checkpoint_sha256\['model\.safetensors'\].*--checkpoint"):
        reproduce(doc, manifest)  # refused before anything runs


# -- a plug-in, installed for real -----------------------------------------------------------------
PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "agl-repro-plugin"
version = "0.3.1"

[project.entry-points."agl_bench.agents"]
zigzag = "zigzag_agent:Zigzag"

[tool.setuptools]
py-modules = ["zigzag_agent"]
"""

MODULE = '''
import numpy as np

class Zigzag:
    """Seeded: a random valid action, from its own stream."""
    name = "zigzag"
    privileged = False
    stochastic = True

    def setup(self, spec):
        pass

    def reset(self, observation, info, seed):
        self.rng = np.random.default_rng(seed)

    def act(self, observation, info):
        valid = np.flatnonzero(info["action_mask"])
        return int(valid[self.rng.integers(len(valid))])
'''


@pytest.mark.slow
def test_a_plugin_run_reproduces_and_names_its_distribution(
    tmp_path: Path, manifest_path: Path, _data_home: Path, install_plugin: Any
) -> None:
    site = install_plugin("zigzag", {"pyproject.toml": PYPROJECT, "zigzag_agent.py": MODULE})
    env = dict(os.environ, PYTHONPATH=str(site), AGL_BENCH_HOME=str(_data_home))
    exe = shutil.which("agl-bench")
    cmd = [exe] if exe else [sys.executable, "-m", "agl_bench.app.cli"]

    def cli(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*cmd, *argv], capture_output=True, text=True, env=env, check=False)

    results = tmp_path / "zigzag.json"
    ran = cli(
        *("run", "--agent", "zigzag", "--manifest", str(manifest_path), "--trials", "2"),
        *("--out", str(results), "--quiet"),
    )
    assert ran.returncode == 0, ran.stderr
    doc = json.loads(results.read_text())
    assert doc["agent"]["origin"] == "agl-repro-plugin"
    assert doc["agent"]["package"] == {"name": "agl-repro-plugin", "version": "0.3.1"}
    again = cli("reproduce", str(results), "--manifest", str(manifest_path), "--quiet")
    assert again.returncode == 0, again.stderr
    assert "reproduced:" in again.stdout
    doc["agent"]["package"]["version"] = "0.4.0"
    other = _write(tmp_path / "other.json", doc)
    refused = cli("reproduce", str(other), "--manifest", str(manifest_path), "--quiet")
    assert refused.returncode == 1
    assert "agl-repro-plugin 0.3.1 is installed here" in refused.stderr
    assert "pip install 'agl-repro-plugin==0.4.0'" in refused.stderr


# -- another machine: floats that differ ---------------------------------------------------------
def _other_numerics(doc: Doc) -> Doc:
    """As if the run had been made elsewhere: another thread count and kernel level, and one
    record that took another path there."""
    numerics = doc["provenance"]["numerics"]
    numerics["torch"] = {"version": "0.0-elsewhere", "threads": 97, "cpu_capability": "AVX512"}
    # Another kernel level than this machine's, whatever it is (an AVX-512 machine is X86_V4).
    numerics["numpy_simd"] = "X86_V4" if numerics.get("numpy_simd") != "X86_V4" else "X86_V3"
    rec = doc["episodes"][3]
    rec["path"] = [*rec["path"], rec["path"][-1]]
    return doc


def test_results_record_what_their_floats_depend_on(genuine: Doc) -> None:
    numerics = genuine["provenance"]["numerics"]
    assert numerics["machine"] and numerics["numpy_simd"]
    assert "cpu" in numerics


def test_a_learned_agent_elsewhere_is_consistent_not_identical(
    tmp_path: Path, manifest_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from agl_bench.data.manifest import load_manifest

    doc = _other_numerics(dict(run_agent("ppo", load_manifest(manifest_path), trials=2)))
    report = reproduce(doc, load_manifest(manifest_path))
    assert not report.ok and report.consistent and report.float_agent
    n = len(doc["episodes"])
    assert report.n_same_outcome == n and report.n_same_path == n - 1
    assert report.numerics["torch.threads"][0] == 97
    summary = report.summary()
    assert summary.startswith("consistent, not identical: SR ")
    assert "inside the re-run's 95% interval" in summary
    assert f"{n} of {n} episode outcomes and {n - 1} paths identical" in summary
    other = doc["provenance"]["numerics"]["numpy_simd"]
    assert "torch.threads (97 there" in summary and f"numpy_simd ({other} there" in summary
    results = _write(tmp_path / "elsewhere.json", doc)
    assert main(["reproduce", str(results), "--manifest", str(manifest_path), "--quiet"]) == 3
    assert "consistent, not identical" in capsys.readouterr().err


def test_an_agent_without_floats_is_never_merely_consistent(doc: Doc, manifest: Manifest) -> None:
    report = reproduce(_other_numerics(doc), manifest)
    assert not report.ok and not report.float_agent and not report.consistent
    assert report.summary().startswith("not reproduced: 1 of ")


def test_a_learned_agent_with_the_same_numerics_is_not_consistent(manifest_path: Path) -> None:
    from agl_bench.data.manifest import load_manifest

    doc = dict(run_agent("ppo", load_manifest(manifest_path), trials=2))
    doc["episodes"][3]["path"] = [*doc["episodes"][3]["path"], 0]
    report = reproduce(doc, load_manifest(manifest_path))
    assert not report.consistent and report.summary().startswith("not reproduced")


def test_a_forged_interval_does_not_make_a_run_consistent(manifest_path: Path) -> None:
    """The interval that decides "consistent" is the re-run's: a file that states a far-off SR
    with an interval of [0, 1] is not reproduced."""
    from agl_bench.data.manifest import load_manifest

    doc = _other_numerics(dict(run_agent("ppo", load_manifest(manifest_path), trials=2)))
    doc["metrics"].update(sr=1.0, sr_ci_low=0.0, sr_ci_high=1.0)
    report = reproduce(doc, load_manifest(manifest_path))
    assert not report.consistent and report.summary().startswith("not reproduced")


@pytest.mark.parametrize(
    ("block", "key", "value"),
    [
        ("metrics", "sr", 0.99),
        ("metrics", "sr_ci_high", 1.0),
        ("reference", "blind_sr_mean", 0.5),
    ],
)
def test_identical_records_with_an_edited_number_are_not_reproduced(
    doc: Doc,
    manifest: Manifest,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    block: str,
    key: str,
    value: float,
) -> None:
    """Before, a file whose metrics or reference were edited after the run still read
    "reproduced: N records identical": only the records were compared."""
    if key not in doc[block]:
        pytest.skip(f"{block} has no {key} here")
    doc[block][key] = value
    report = reproduce(doc, manifest)
    assert not report.ok and not report.consistent and report.difference is None
    assert report.edited is not None and report.edited[0] == f"{block}.{key}"
    assert "records are identical, but the file's" in report.summary()
    results = _write(tmp_path / "edited.json", doc)
    assert main(["reproduce", str(results), "--manifest", str(manifest.path), "--quiet"]) == 1
    assert "was edited after the run" in capsys.readouterr().err


def test_a_renamed_built_in_agent_is_named_as_such(doc: Doc, manifest: Manifest) -> None:
    """Before: "a built-in agent of agl-bench 0.1.0, but not of the agl-bench 0.1.0 installed
    here; pip install 'agl-bench==0.1.0'", advice that cannot help."""
    doc["agent"]["name"] = doc["agent"]["registry_name"] = "randon"
    with pytest.raises(AglError) as caught:
        reproduce(doc, manifest)
    message = str(caught.value)
    assert "no built-in agent of agl-bench" in message and "was the name edited?" in message
    assert "Did you mean 'random'?" in message and "pip install" not in message
