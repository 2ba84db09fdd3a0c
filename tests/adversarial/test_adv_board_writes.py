"""How `submit`, `run --out` and `leaderboard --out` write: through symbolic links, with the modes
the umask gives, without temporary leftovers after a kill -9, with one clear line when the disk is
full (and the old file kept), and with a message when the lock path is a folder."""

from __future__ import annotations

import errno
import multiprocessing
import os
import signal
import stat
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from adv_board_helpers import (
    World,
    accepted,
    cli,
    kept,
    leftovers,
    make_world,
    refused,
    run_cli,
    submit_cli,
    write_json,
)

from agl_bench.leaderboard.board import read_board


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    return make_world(tmp_path_factory.mktemp("adv-writes"))


def _names(board: Path) -> list[str]:
    return [e["name"] for e in read_board(board)["entries"] if e["kind"] == "verified"]


# -- symbolic links -------------------------------------------------------------------------------
def test_submit_through_a_symlink_writes_the_target_and_keeps_the_link(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = world.board(tmp_path / "real")
    link = tmp_path / "mine" / "board.json"
    link.parent.mkdir()
    link.symlink_to(target)
    results = write_json(tmp_path / "r.json", world.doc("random"))
    ran = submit_cli(capsys, world, results, link)
    verdict = accepted(ran)
    if verdict == "clean" and not link.is_symlink():
        verdict = "wrong: the link was replaced by a file"
    elif verdict == "clean" and _names(target) != ["random"]:
        verdict = "wrong: the link's target did not get the entry"
    assert verdict == "clean", verdict
    assert leftovers(link.parent) == [] and leftovers(target.parent) == []


def test_two_links_to_one_board_share_its_lock(world: World, tmp_path: Path) -> None:
    from agl_bench.leaderboard.board import board_lock_path

    target = world.board(tmp_path / "real")
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.symlink_to(target)
    b.symlink_to(a)
    assert board_lock_path(a) == board_lock_path(b) == board_lock_path(target)


@pytest.mark.parametrize("command", ["leaderboard", "run"])
def test_out_through_a_symlink_is_refused_and_its_target_kept(
    command: str, world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An ``--out`` that is a link is refused (second hardening round: a picture written through
    a link had replaced the text file it pointed to); the board file itself may be a link."""
    target = tmp_path / "real" / "out.file"
    target.parent.mkdir()
    target.write_text("old", encoding="utf-8")
    link = tmp_path / "out.link"
    link.symlink_to(target)
    if command == "leaderboard":
        ran = cli(capsys, "leaderboard", "--format", "html", "--out", link)
    else:
        ran = run_cli(capsys, world, link)
    assert ran.rc == 1 and "symbolic link" in ran.err
    assert link.is_symlink() and target.read_text(encoding="utf-8") == "old"


# -- modes ----------------------------------------------------------------------------------------
@pytest.fixture()
def umask() -> Iterator[Any]:
    old = os.umask(0o022)
    try:
        yield os.umask
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o027])
@pytest.mark.parametrize("what", ["results", "html", "board"])
def test_files_get_the_mode_the_umask_gives(
    what: str,
    mask: int,
    world: World,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    umask: Any,
) -> None:
    umask(mask)
    if what == "results":
        out = tmp_path / "results.json"
        ran = run_cli(capsys, world, out)
    elif what == "html":
        out = tmp_path / "board.html"
        ran = cli(capsys, "leaderboard", "--format", "html", "--out", out)
    else:
        out = world.board(tmp_path / "b")  # a new board file, created by the registration
        results = write_json(tmp_path / "r.json", world.doc("random"))
        ran = submit_cli(capsys, world, results, out)
    verdict = accepted(ran)
    if verdict == "clean" and _mode(out) != 0o666 & ~mask:
        verdict = f"wrong: {out.name} has mode {_mode(out):o}, the umask gives {0o666 & ~mask:o}"
    assert verdict == "clean", verdict


def test_rewriting_a_file_keeps_its_mode(tmp_path: Path) -> None:
    from agl_bench.data.io import atomic_write_text

    path = tmp_path / "private.json"
    path.write_text("{}", encoding="utf-8")
    path.chmod(0o600)
    atomic_write_text(path, '{"a": 1}')
    assert _mode(path) == 0o600 and path.read_text(encoding="utf-8") == '{"a": 1}'


# -- kill -9 leftovers ----------------------------------------------------------------------------
def _plant_leftovers(folder: Path, outside: Path) -> dict[str, Path]:
    """A stale temporary file of the board, and look-alikes that are not ours to remove."""
    stale = folder / ".leaderboard.json.k3x_9q2a.tmp"
    stale.write_bytes(b"{" * (1 << 20))
    decoys = {
        "other board's": folder / ".other.json.k3x_9q2a.tmp",
        "no temp suffix": folder / ".leaderboard.json.k3x_9q2a.bak",
        "not the random part": folder / ".leaderboard.json.notes-and-more.tmp",
        "a user's file": folder / "leaderboard.json.tmp",
    }
    for path in decoys.values():
        path.write_text("keep me", encoding="utf-8")
    link = folder / ".leaderboard.json.linkxxxx.tmp"
    link.symlink_to(outside)
    decoys["a link"] = link
    return {"stale": stale, **decoys}


def test_stale_temporary_files_are_cleaned_at_the_next_submit(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    board = world.board(tmp_path / "b")
    outside = tmp_path / "outside.txt"
    outside.write_text("precious", encoding="utf-8")
    planted = _plant_leftovers(board.parent, outside)
    results = write_json(tmp_path / "r.json", world.doc("random"))
    ran = submit_cli(capsys, world, results, board)
    verdict = accepted(ran)
    if verdict == "clean" and planted["stale"].exists():
        verdict = "wrong: the stale temporary file is still there"
    assert verdict == "clean", verdict
    for what, path in planted.items():
        if what != "stale":
            assert path.is_symlink() or path.read_text(encoding="utf-8") == "keep me", what
    assert outside.read_text(encoding="utf-8") == "precious"


def _submit_and_hang(results: str, board: str, manifest: str, ready: str) -> None:
    """Submit, but stop for good between writing the temporary file and renaming it."""
    import agl_bench.data.io
    from agl_bench.leaderboard.submit import submit

    def hang(*args: Any, **kwargs: Any) -> None:
        Path(ready).write_text("written", encoding="utf-8")
        time.sleep(120)

    agl_bench.data.io.os.replace = hang  # type: ignore[assignment]  # the child process only
    submit(results, board, manifest=manifest)


def test_kill_9_during_submit_leaves_nothing_after_the_next_submit(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    board = world.board(tmp_path / "b")
    before = board.read_bytes()
    first = write_json(tmp_path / "r.json", world.doc("random"))
    ready = tmp_path / "ready"
    ctx = multiprocessing.get_context("fork")
    child = ctx.Process(
        target=_submit_and_hang,
        args=(str(first), str(board), str(world.manifest_path), str(ready)),
    )
    child.start()
    deadline = time.monotonic() + 60
    while not ready.exists() and time.monotonic() < deadline and child.is_alive():
        time.sleep(0.05)
    assert ready.exists(), "the child never reached the rename"
    assert child.pid is not None
    os.kill(child.pid, signal.SIGKILL)
    child.join(10)
    assert leftovers(board.parent), "the kill should leave the temporary file behind"
    assert board.read_bytes() == before  # kill -9 never corrupts a board
    second = write_json(tmp_path / "o.json", world.doc("oracle"))
    ran = submit_cli(capsys, world, second, board)
    verdict = accepted(ran)
    if verdict == "clean" and leftovers(board.parent):
        verdict = f"wrong: left behind {leftovers(board.parent)}"
    assert verdict == "clean", verdict
    assert _names(board) == ["oracle"]


# -- disk full ------------------------------------------------------------------------------------
def _disk_full(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every fsync fails as on a full disk (where the data of a write is refused at the latest)."""

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)


@pytest.mark.parametrize("command", ["submit", "run", "leaderboard"])
def test_a_full_disk_gives_one_line_and_keeps_the_old_file(
    command: str,
    world: World,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    if command == "submit":
        out = world.board(tmp_path / "b")
        results = write_json(tmp_path / "r.json", world.doc("random"))
        args: list[Any] = ["submit", results, "--leaderboard", out, "--manifest"]
        args.append(world.manifest_path)
    elif command == "run":
        out = tmp_path / "b" / "results.json"
        out.parent.mkdir()
        out.write_text('{"an": "earlier run"}', encoding="utf-8")
        args = ["run", "--agent", "oracle", "--manifest", world.manifest_path, "--out", out]
        args += ["--quiet", "--force"]  # the earlier file is overwritten on purpose
    else:
        out = tmp_path / "b" / "board.html"
        out.parent.mkdir()
        out.write_text("<p>the old page</p>", encoding="utf-8")
        args = ["leaderboard", "--format", "html", "--out", out]
    before = out.read_bytes()
    _disk_full(monkeypatch)
    ran = cli(capsys, *args)
    monkeypatch.undo()
    match = rf"{out.name}.*[Nn]o space left on device.*{out.name} is unchanged"
    verdict = kept(refused(ran, match), out, before)
    if verdict == "clean" and leftovers(out.parent):
        verdict = f"wrong: left behind {leftovers(out.parent)}"
    assert verdict == "clean", verdict


# -- the lock -------------------------------------------------------------------------------------
def test_a_lock_path_that_is_a_folder_is_a_message(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    board = world.board(tmp_path / "b")
    lock = board.with_name(board.name + ".lock")
    lock.unlink()
    lock.mkdir()
    before = board.read_bytes()
    results = write_json(tmp_path / "r.json", world.doc("random"))
    ran = submit_cli(capsys, world, results, board)
    verdict = kept(refused(ran, r"leaderboard\.json\.lock is a folder"), board, before)
    assert verdict == "clean", verdict
