"""Outputs that must not lose data (hardening, second round): ``--out`` through a symbolic link,
two commands writing the same ``--out``, and ``render`` of records no agent could have made."""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import Any

import pytest

from agl_bench.cli import main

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
