"""The console script's quick exit: atexit handlers still run, the output is all there, a thread
still working is waited for, and ``AGL_BENCH_FULL_EXIT=1`` gives the ordinary exit."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

CHILD = """
import atexit, sys, threading, time
from pathlib import Path
marker, mode = Path(sys.argv[1]), sys.argv[2]
atexit.register(lambda: marker.with_suffix(".atexit").write_text("ran"))
if mode == "thread":
    def late():
        time.sleep(0.5)
        marker.with_suffix(".thread").write_text("finished")
    threading.Thread(target=late).start()
print("x" * 100000, end="")  # a large buffered write that must reach the pipe
from agl_bench.app.cli import leave
leave(3)
"""


@pytest.mark.parametrize("mode", ["plain", "thread", "full"])
def test_leave_keeps_what_an_exit_must_do(mode: str, tmp_path: Path) -> None:
    env = {**os.environ, "AGL_BENCH_FULL_EXIT": "1" if mode == "full" else "0"}
    marker = tmp_path / "m"
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(marker), mode],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert done.returncode == 3
    assert done.stdout == "x" * 100000
    assert marker.with_suffix(".atexit").read_text() == "ran"
    if mode == "thread":
        assert marker.with_suffix(".thread").read_text() == "finished"


def test_the_console_script_is_the_quick_exit() -> None:
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    root = Path(__file__).resolve().parents[2]
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"agl-bench": "agl_bench.app.cli:entry"}
