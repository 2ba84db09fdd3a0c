"""A model zip whose payload would run code is refused without running it.

stable-baselines3's own loader unpickles every ``data`` entry of a model zip and ``torch.load``s
its weights with full pickle, so a zip can run anything when it is loaded. Each hostile zip here
carries a payload that, if unpickled, writes a marker file; every surface that loads a zip
(``run``, ``check-agent``, ``reproduce``, ``submit --reproduce``) must refuse it with a message and
leave no marker. On the loader before this change the first test wrote the marker.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

pytest.importorskip("sb3_contrib")

from sb3_contrib import MaskablePPO

import agl_bench
from agl_bench.app.cli import main
from agl_bench.dataset_builders.synthetic import SyntheticBuilder


class Payload:
    """Unpickling this runs ``exec``, which writes ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("sb3-zips")
    builder = SyntheticBuilder(grid=5, n_train=2, n_val=1, n_test=2, cell_px=40, version=9)
    manifest, _ = builder.build(root / "m", progress=False)
    env = gym.make(agl_bench.ENV_ID, manifest=str(manifest), split="train")
    model = MaskablePPO("MultiInputPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0)
    model.save(root / "genuine.zip")
    return {"root": root, "manifest": manifest, "genuine": root / "genuine.zip"}


def _rewrite(src: Path, dst: Path, **entries: bytes) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, entries.get(item.filename, zin.read(item.filename)))
    return dst


def _evil_data(src: Path, dst: Path, marker: Path, key: str = "policy_kwargs") -> Path:
    with zipfile.ZipFile(src) as z:
        data = json.loads(z.read("data"))
    blob = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data[key] = {":type:": "<class 'dict'>", ":serialized:": blob}
    return _rewrite(src, dst, data=json.dumps(data).encode())


def _evil_weights(src: Path, dst: Path, marker: Path) -> Path:
    import torch

    buffer = io.BytesIO()
    torch.save({"policy": Payload(marker)}, buffer)
    return _rewrite(src, dst, **{"policy.pth": buffer.getvalue()})


def _run(zip_path: Path, manifest: Path, out: Path, *more: str) -> int:
    args = json.dumps({"path": str(zip_path)})
    run = ["run", "--agent", "sb3", "--agent-args", args, "--manifest", str(manifest), "--quiet"]
    return main([*run, "--trials", "1", "--out", str(out), *more])


@pytest.mark.parametrize("kind", ["data", "weights"])
def test_run_and_check_agent_refuse_a_zip_that_would_run_code(
    setup: dict[str, Path], tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    marker = tmp_path / "marker"
    make = _evil_data if kind == "data" else _evil_weights
    evil = make(setup["genuine"], tmp_path / "evil.zip", marker)
    assert _run(evil, setup["manifest"], tmp_path / "r.json", "--distances", "4") == 1
    err = capsys.readouterr().err
    assert "evil.zip" in err and "nothing in it was run" in err, err
    assert "builtins.exec" in err or kind == "weights"
    assert not marker.exists() and not (tmp_path / "r.json").exists()
    args = json.dumps({"path": str(evil)})
    check = ["check-agent", "sb3", "--agent-args", args, "--manifest", str(setup["manifest"])]
    assert main(check) == 1
    assert "nothing in it was run" in capsys.readouterr().err
    assert not marker.exists()


def test_an_entry_a_policy_does_not_need_is_never_decoded(
    setup: dict[str, Path], tmp_path: Path
) -> None:
    marker = tmp_path / "marker"
    zip_path = _evil_data(setup["genuine"], tmp_path / "m.zip", marker, key="lr_schedule")
    assert _run(zip_path, setup["manifest"], tmp_path / "r.json", "--distances", "4") == 0
    assert not marker.exists()


def test_reproduce_and_submit_refuse_a_swapped_zip_before_opening_it(
    setup: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    marker = tmp_path / "marker"
    zip_path = tmp_path / "model.zip"
    zip_path.write_bytes(setup["genuine"].read_bytes())
    results = tmp_path / "r.json"
    assert _run(zip_path, setup["manifest"], results) == 0
    manifest = ["--manifest", str(setup["manifest"])]
    assert main(["reproduce", str(results), *manifest, "--quiet"]) == 0
    capsys.readouterr()
    # The zip is swapped for a hostile one after the run: the recorded sha256 no longer fits.
    _evil_data(setup["genuine"], zip_path, marker)
    assert main(["reproduce", str(results), *manifest, "--quiet"]) == 1
    assert "was not opened" in capsys.readouterr().err
    board = ["--leaderboard", str(tmp_path / "board.json")]
    assert main(["submit", "--register-manifest", str(setup["manifest"]), *board]) == 0
    submit = ["submit", str(results), *manifest, *board, "--reproduce", "--dry-run"]
    assert main(submit) == 1
    assert "was not opened" in capsys.readouterr().err
    assert not marker.exists()
    # The results file is edited to name the hostile zip's sha256: it is opened, and refused.
    doc = json.loads(results.read_text())
    doc["agent"]["config"]["sha256"] = hashlib.sha256(zip_path.read_bytes()).hexdigest()
    results.write_text(json.dumps(doc))
    assert main(["reproduce", str(results), *manifest, "--quiet"]) == 1
    assert "nothing in it was run" in capsys.readouterr().err
    assert main(submit) == 1
    assert "nothing in it was run" in capsys.readouterr().err
    assert not marker.exists()
    # A path that is not a string is a message, not a traceback.
    doc["agent"]["kwargs"]["path"] = 7
    results.write_text(json.dumps(doc))
    assert main(["reproduce", str(results), *manifest, "--quiet"]) == 1
    assert "not the path of a model zip" in capsys.readouterr().err
    doc["agent"]["kwargs"]["path"] = str(zip_path)
    # A file that records no sha256 at all cannot name a zip to load.
    doc["agent"]["config"]["sha256"] = None
    results.write_text(json.dumps(doc))
    assert main(["reproduce", str(results), *manifest, "--quiet"]) == 1
    assert "cannot be checked before it is loaded" in capsys.readouterr().err


def test_a_zip_bomb_entry_is_refused_by_its_size(setup: dict[str, Path], tmp_path: Path) -> None:
    from agl_bench.agents import sb3
    from agl_bench.core.errors import AglError

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sb3, "MAX_WEIGHTS_BYTES", 1000)
        with pytest.raises(AglError, match=r"'policy.pth' entry unpacks to \d+ bytes"):
            sb3.load_policy(setup["genuine"])
