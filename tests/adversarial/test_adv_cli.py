"""The command line under hostile numbers and failures: bounded options, one-line errors for
anything unexpected (``--debug`` for the traceback), Ctrl-C, a closed pipe, a full disk."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from agl_bench.app import cli
from agl_bench.app.cli import main


def one_error_line(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["run", "--agent", "random", "--budget", "1000000"], "--budget"),
        (["run", "--agent", "random", "--trials", "100000"], "--trials"),
        (["run", "--agent", "random", "--trials", "0"], "--trials"),
        (["run", "--agent", "random", "--grid", "1000"], "--grid"),
        (["run", "--agent", "random", "--seed", "-1"], "--seed"),
        (["run", "--agent", "random", "--seed", str(2**70)], "--seed"),
        (["run", "--agent", "random", "--distances", "1-1000000000"], "--distances"),
        (["run", "--agent", "random", "--distances", "9" * 40], "--distances"),
        (["build", "synthetic", "--grid", "1000"], "--grid"),
        (["build", "synthetic", "--cell-px", "100000"], "--cell-px"),
        (["build", "synthetic", "--areas", "1000000000,1,1"], "--areas"),
        (["build", "synthetic", "--workers", "100000"], "--workers"),
        (["reference", "random", "--grid", "1000"], "--grid"),
        (["reference", "random", "--budget", "10000000"], "--budget"),
        (["reference", "blind", "--max-states", str(10**12)], "--max-states"),
        (["sweep", "--agent", "random", "--distance", "500"], "--distance"),
        (["sweep", "--agent", "random", "--distance", "4", "--offsets", "0,99999"], "--offsets"),
        (["sweep", "--agent", "random", "--distance", "4", "--offsets", "a,b"], "--offsets"),
        (["render", "r.json", "--episode", "x", "--trial", "-5", "--out", "x.png"], "--trial"),
        (["download", "masa", "--to", "d", "--retries", "1000000"], "--retries"),
        (["download", "masa", "--to", "d", "--timeout", "nan"], "--timeout"),
        (["download", "masa", "--to", "d", "--backoff", "inf"], "--backoff"),
    ],
)
def test_out_of_bound_numbers_are_refused_first(
    argv: list[str], needle: str, tmp_path: Path, capsys: Any, monkeypatch: Any
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    one_error_line(capsys, needle)
    assert not any(tmp_path.iterdir())  # nothing built, downloaded or written


def test_a_run_too_large_for_memory_is_refused(
    manifest_path: Path, tmp_path: Path, capsys: Any, monkeypatch: Any
) -> None:
    import agl_bench.core.limits

    monkeypatch.setattr(agl_bench.core.limits, "MAX_STEP_SLOTS", 1000)
    argv = ["run", "--agent", "random", "--manifest", str(manifest_path), "--trials", "5"]
    assert main([*argv, "--out", str(tmp_path / "r.json"), "--quiet"]) == 1
    one_error_line(capsys, "step slots", "--trials")
    assert not (tmp_path / "r.json").exists()


def boom(exc: BaseException) -> Any:
    def handler(args: Any) -> int:
        raise exc

    return handler


def test_an_unexpected_error_is_one_line_and_debug_shows_the_traceback(
    capsys: Any, monkeypatch: Any
) -> None:
    monkeypatch.setattr(cli, "cmd_agents", boom(ZeroDivisionError("division by zero")))
    assert main(["agents"]) == 1
    one_error_line(capsys, "unexpected ZeroDivisionError", "division by zero", "--debug")
    with pytest.raises(ZeroDivisionError):
        main(["--debug", "agents"])
    with pytest.raises(ZeroDivisionError):
        main(["agents", "--debug"])


def test_an_os_error_names_its_file(capsys: Any, monkeypatch: Any) -> None:
    exc = PermissionError(errno.EACCES, "Permission denied", "/some/where/file.json")
    monkeypatch.setattr(cli, "cmd_agents", boom(exc))
    assert main(["agents"]) == 1
    one_error_line(capsys, "Permission denied", "/some/where/file.json")


@pytest.mark.parametrize(
    ("exc", "needle"),
    [(MemoryError(), "out of memory"), (RecursionError(), "nested too deeply")],
)
def test_memory_and_recursion_errors_say_what_to_do(
    capsys: Any, monkeypatch: Any, exc: BaseException, needle: str
) -> None:
    monkeypatch.setattr(cli, "cmd_agents", boom(exc))
    assert main(["agents"]) == 1
    one_error_line(capsys, needle)


def test_ctrl_c_exits_130_with_a_short_message(capsys: Any, monkeypatch: Any) -> None:
    monkeypatch.setattr(cli, "cmd_agents", boom(KeyboardInterrupt()))
    assert main(["agents"]) == 130
    one_error_line(capsys, "interrupted")


def test_a_full_disk_during_build_says_the_data_stayed_safe(
    tmp_path: Path, capsys: Any, monkeypatch: Any
) -> None:
    from agl_bench.data.manifest import ManifestWriter

    argv = ["build", "synthetic", "--out", str(tmp_path), "--areas", "2,1,1", "--workers", "1"]
    argv += ["--cell-px", "16", "--quiet"]
    assert main(argv) == 0
    capsys.readouterr()
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    real = ManifestWriter.add_file
    calls = {"n": 0}

    def full(self: Any, relpath: str, data: bytes) -> str:
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(self.tmp / relpath))
        return real(self, relpath, data)

    monkeypatch.setattr(ManifestWriter, "add_file", full)
    assert main([*argv, "--version", "4"]) == 1
    one_error_line(capsys, "no space left", "stayed safe")
    after = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert after == before  # the old version untouched, nothing half-written left
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def closed_stdout_run(argv: list[str]) -> subprocess.CompletedProcess[bytes]:
    """Run the CLI with a stdout pipe whose reader has already gone."""
    read, write = os.pipe()
    os.close(read)
    try:
        code = "import sys; from agl_bench.app.cli import main; sys.exit(main())"
        return subprocess.run(
            [sys.executable, "-c", code, *argv],
            stdout=write,
            stderr=subprocess.PIPE,
            timeout=300,
            env=os.environ.copy(),
        )
    finally:
        os.close(write)


def test_a_closed_pipe_is_quiet() -> None:
    done = closed_stdout_run(["reference", "random", "--grid", "10"])
    assert done.returncode == 0, done.stderr
    assert b"Traceback" not in done.stderr and b"Exception ignored" not in done.stderr


def test_run_into_a_closed_pipe_loses_nothing(manifest_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    argv = ["run", "--agent", "random", "--manifest", str(manifest_path), "--trials", "1"]
    done = closed_stdout_run([*argv, "--out", str(out), "--quiet"])
    assert done.returncode == 0, done.stderr
    assert b"Traceback" not in done.stderr
    assert out.is_file() and out.stat().st_size > 0


def numeric_options() -> list[tuple[str, Any]]:
    import argparse

    def walk(parser: argparse.ArgumentParser, path: str) -> Any:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name in list(action.choices):
                    if hasattr(action, "load"):  # builders' flags are added on first use
                        action.load(name)
                for name, sub in action.choices.items():
                    yield from walk(sub, f"{path} {name}".strip())
            elif action.type in (int, float):
                yield path, action

    return list(walk(cli.build_parser(), ""))


def test_every_numeric_option_is_bounded_and_its_default_inside() -> None:
    from agl_bench.core.limits import CLI_BOUNDS

    options = numeric_options()
    assert len(options) > 40
    for command, action in options:
        assert action.dest in CLI_BOUNDS, f"`agl-bench {command} {action.option_strings[0]}`"
        low, high = CLI_BOUNDS[action.dest]
        assert action.default is None or low <= action.default <= high, (command, action.dest)
