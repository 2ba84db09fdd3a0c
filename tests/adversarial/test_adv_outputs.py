"""Outputs that must not lose data (hardening, second round): ``--out`` through a symbolic link,
two commands writing the same ``--out``, and ``render`` of records no agent could have made."""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import Any

import pytest

from agl_bench.app.cli import main

Capture = pytest.CaptureFixture[str]


def test_run_out_through_a_symbolic_link_is_refused(
    manifest_path: Path, tmp_path: Path, capsys: Capture
) -> None:
    precious = tmp_path / "notes.txt"
    precious.write_text("mine")
    link = tmp_path / "results.json"
    link.symlink_to(precious)
    run = ["run", "--agent", "random", "--manifest", str(manifest_path), "--quiet"]
    assert main([*run, "--out", str(link), "--force"]) == 1
    assert "symbolic link" in capsys.readouterr().err
    assert precious.read_text() == "mine" and link.is_symlink()


def test_a_second_command_on_the_same_out_is_refused_while_the_first_writes(
    manifest_path: Path, tmp_path: Path, capsys: Capture
) -> None:
    """Before, two `run --out same.json` started together both passed the overwrite check and
    the later silently replaced the other. Now the first holds a lock beside the file."""
    out = tmp_path / "same.json"
    lock = tmp_path / ".same.json.lock"
    fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)  # as a running `agl-bench run --out same.json` holds it
    try:
        run = ["run", "--agent", "random", "--manifest", str(manifest_path), "--quiet"]
        assert main([*run, "--out", str(out)]) == 1
        assert "another agl-bench command is writing" in capsys.readouterr().err
        assert not out.exists()
    finally:
        os.close(fd)
    assert main([*run, "--out", str(out)]) == 0  # released (as by the first one's exit)
    assert out.is_file() and not lock.exists()
    assert main([*run, "--out", str(out)]) == 1  # and now it exists: --force to replace it
    assert "exists; pass --force" in capsys.readouterr().err


@pytest.fixture()
def one_run(manifest_path: Path, tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    out = tmp_path / "r.json"
    run = ["run", "--agent", "random", "--manifest", str(manifest_path), "--quiet", "--trials", "1"]
    assert main([*run, "--out", str(out)]) == 0
    return out, json.loads(out.read_text())


def test_render_refuses_links_odd_formats_and_impossible_paths(
    manifest_path: Path, tmp_path: Path, one_run: tuple[Path, dict[str, Any]], capsys: Capture
) -> None:
    results, doc = one_run
    record = doc["episodes"][0]
    base = ["render", str(results), "--episode", record["episode_id"], "--trial", "0"]
    base += ["--manifest", str(manifest_path)]
    precious = tmp_path / "notes.txt"
    precious.write_text("mine")
    link = tmp_path / "link.png"
    link.symlink_to(precious)
    assert main([*base, "--out", str(link)]) == 1
    assert "symbolic link" in capsys.readouterr().err and precious.read_text() == "mine"
    assert main([*base, "--out", str(tmp_path / "x.exe")]) == 1
    assert "must end in .png" in capsys.readouterr().err
    assert not (tmp_path / "x.exe").exists()
    capsys.readouterr()
    teleport = dict(record, path=[record["path"][0], 24, record["path"][-1]])
    forged = dict(doc, episodes=[teleport, *doc["episodes"][1:]])
    bad = tmp_path / "teleport.json"
    bad.write_text(json.dumps(forged))
    picture = tmp_path / "t.png"
    assert main([*base[:1], str(bad), *base[2:], "--out", str(picture)]) == 1
    assert "not a legal episode" in capsys.readouterr().err and not picture.exists()
    assert main([*base, "--out", str(picture)]) == 0  # the real record draws
    assert picture.stat().st_size > 0


def test_train_out_refuses_a_folder_that_holds_anything_but_its_own_run(
    manifest_path: Path, tmp_path: Path, capsys: Capture
) -> None:
    """Before, `train --out DIR` replaced another agent's finished checkpoint (a PPO checkpoint
    by a DiT run) and a user's own config.json there."""
    from agl_bench.agents.training import TrainingError, check_train_out

    theirs = tmp_path / "ppo-done"
    theirs.mkdir()
    (theirs / "config.json").write_text(json.dumps({"agent": "ppo"}))
    (theirs / "model.safetensors").write_bytes(b"weights")
    train = ["train", "--agent", "dit", "--steps", "1", "--manifest", str(manifest_path)]
    assert main([*train, "--out", str(theirs)]) == 1
    assert "a checkpoint of agent 'ppo'" in capsys.readouterr().err
    assert (theirs / "model.safetensors").read_bytes() == b"weights"
    user = tmp_path / "mine"
    user.mkdir()
    (user / "config.json").write_text('{"my": "settings"}')
    with pytest.raises(TrainingError, match=r"holds a config\.json"):
        check_train_out(user, "dit")
    (user / "notes.txt").write_text("x")
    with pytest.raises(TrainingError, match=r"holds 'notes\.txt'"):
        check_train_out(user, "dit")
    link = tmp_path / "link"
    link.symlink_to(theirs)
    with pytest.raises(TrainingError, match="symbolic link"):
        check_train_out(link, "ppo")
    check_train_out(theirs, "ppo")  # its own run: resumed or replaced as --no-resume says
    check_train_out(tmp_path / "new", "dit")
    assert json.loads((user / "config.json").read_text()) == {"my": "settings"}


@pytest.mark.parametrize("what", ["manifest", "results", "matrix", "board"])
def test_a_fifo_in_place_of_a_file_is_refused_not_waited_on(
    what: str, manifest_path: Path, tmp_path: Path, one_run: tuple[Path, dict[str, Any]]
) -> None:
    """Before, a FIFO in place of a manifest.json, a matrix file, a results file or a board hung
    `matrix`, `run`, `reproduce` and `leaderboard` forever (open() waits for a writer)."""
    import shutil
    import subprocess
    import sys

    fifo = tmp_path / "fifo"
    if what == "manifest":
        folder = tmp_path / "m"
        shutil.copytree(manifest_path, folder)
        (folder / "manifest.json").unlink()
        fifo = folder / "manifest.json"
        args = ["run", "--agent", "random", "--manifest", str(folder), "--out", "new.json"]
    elif what == "results":
        args = ["reproduce", str(fifo), "--manifest", str(manifest_path)]
    elif what == "matrix":
        args = ["matrix", str(fifo), "--dry-run"]
    else:
        args = ["leaderboard", "--leaderboard", str(fifo)]
    os.mkfifo(fifo)
    code = "import sys; from agl_bench.app.cli import main; sys.exit(main(sys.argv[1:]))"
    done = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        check=False,
    )
    assert done.returncode == 1, done.stderr
    assert "not a regular file" in done.stderr and "Traceback" not in done.stderr


def test_a_manifest_folder_and_a_checkpoint_get_the_modes_the_umask_gives(tmp_path: Path) -> None:
    """Before, the manifest folder was created 0700 and model.safetensors 0600 under umask 022."""
    import stat

    import torch

    from agl_bench.agents.checkpoint import CheckpointConfig, save_weights
    from agl_bench.dataset_builders.synthetic import SyntheticBuilder

    old = os.umask(0o022)
    try:
        path, _ = SyntheticBuilder(grid=5, n_train=1, n_val=1, n_test=1, cell_px=16).build(
            tmp_path, progress=False
        )
        assert stat.S_IMODE(path.stat().st_mode) == 0o755
        config = CheckpointConfig.from_json(_shipped_config(), Path("config.json"))
        save_weights(tmp_path / "ckpt", {"w": torch.zeros(2)}, config)
        weights = tmp_path / "ckpt" / "model.safetensors"
        assert stat.S_IMODE(weights.stat().st_mode) == 0o644
    finally:
        os.umask(old)


def _shipped_config() -> dict[str, Any]:
    import agl_bench

    root = Path(agl_bench.__file__).resolve().parent / "agents" / "checkpoints" / "ppo"
    return dict(json.loads((root / "config.json").read_text()))
