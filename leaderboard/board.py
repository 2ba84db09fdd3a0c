"""The leaderboard file: where it lives, how it is read, and how it is changed safely.

* The packaged ``leaderboard.json`` (beside this module) is the read-only reference board: the
  reported rows of the paper and the known dataset versions (``known_manifests``).
* A writable board lives at ``--leaderboard PATH``, by default ``$AGL_BENCH_HOME/leaderboard.json``.
  It is created from the packaged board on its first successful change; until then reading it
  reads the packaged board.
* Every change holds an exclusive lock on the sidecar file ``<board>.lock`` (``fcntl.flock``), then
  re-reads the board, applies the change, validates the result against the schema and writes it
  through a temporary file and ``os.replace``. A change that raises writes nothing, so a rejected
  submission leaves the board byte-identical, and two changes at once both land.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, TypeVar

from agl_bench.datasets import data_home
from agl_bench.errors import LeaderboardError
from agl_bench.io import atomic_write_bytes, read_json
from agl_bench.leaderboard.schema import (
    HERE,
    LEADERBOARD_SCHEMA_VERSION,
    leaderboard_schema,
    validate,
)

PACKAGED_BOARD = HERE / "leaderboard.json"
BOARD_FILE = "leaderboard.json"

T = TypeVar("T")


def default_board_path() -> Path:
    """``$AGL_BENCH_HOME/leaderboard.json`` (the writable board)."""
    return data_home() / BOARD_FILE


def lock_path(board: Path) -> Path:
    """The sidecar file that serialises changes to ``board``."""
    return board.with_name(board.name + ".lock")


def check_board(doc: Any, where: str) -> dict[str, Any]:
    """Check a parsed board: a JSON object of this schema version that follows the schema."""
    if not isinstance(doc, dict):
        raise LeaderboardError(f"{where} must hold a JSON object (an agl-bench leaderboard)")
    version = doc.get("schema_version")
    if version != LEADERBOARD_SCHEMA_VERSION:
        raise LeaderboardError(
            f"{where} has schema_version={version!r}; this agl-bench reads leaderboard schema "
            f"{LEADERBOARD_SCHEMA_VERSION}. Use the agl-bench release that wrote it, or start a "
            f"new board from the packaged one"
        )
    validate(doc, leaderboard_schema(), where)
    return doc


def read_board(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check the board at ``path`` (which must exist)."""
    p = Path(path)
    doc = read_json(p, "leaderboard", LeaderboardError)
    return check_board(doc, str(p))


def packaged_board() -> dict[str, Any]:
    """The reference board shipped with agl-bench (reported rows, known manifests)."""
    return read_board(PACKAGED_BOARD)


def board_for_reading(path: str | os.PathLike[str] | None) -> tuple[dict[str, Any], Path]:
    """The board to show: ``path`` when given (it must exist), else the writable default board
    when it exists, else the packaged one."""
    if path is not None:
        p = Path(path).expanduser()
        if not p.exists():
            raise LeaderboardError(
                f"no leaderboard at {p}; pass an existing --leaderboard PATH, or leave it out to "
                f"read the default board (created by the first `agl-bench submit`)"
            )
        return read_board(p), p
    default = default_board_path()
    if default.exists():
        return read_board(default), default
    return packaged_board(), PACKAGED_BOARD


def board_for_writing(path: str | os.PathLike[str] | None) -> Path:
    """The writable board: ``path`` or the default one. The packaged board is read-only."""
    p = Path(path).expanduser() if path is not None else default_board_path()
    if p.resolve() == PACKAGED_BOARD.resolve():
        raise LeaderboardError(
            f"{p} is the packaged reference board and is read-only; submit to another "
            f"--leaderboard PATH (default $AGL_BENCH_HOME/{BOARD_FILE}). Maintainers regenerate "
            f"the shipped board with `python -m agl_bench.leaderboard.defaults`"
        )
    if p.is_dir():
        raise LeaderboardError(f"--leaderboard {p} is a folder; give a file such as {BOARD_FILE}")
    return p


def serialise(doc: dict[str, Any]) -> bytes:
    """The bytes a board is stored as (2-space JSON, UTF-8, a final newline)."""
    text = json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False)
    return (text + "\n").encode("utf-8")


def _lock(handle: IO[bytes]) -> None:
    if sys.platform == "win32":  # pragma: no cover - POSIX is where CI runs
        import msvcrt

        handle.seek(0)
        msvcrt.locking(handle.fileno(), msvcrt.LK_LOCK, 1)
    else:
        import fcntl

        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)


def _unlock(handle: IO[bytes]) -> None:
    if sys.platform == "win32":  # pragma: no cover
        import msvcrt

        handle.seek(0)
        msvcrt.locking(handle.fileno(), msvcrt.LK_UNLCK, 1)
    else:
        import fcntl

        fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


@contextlib.contextmanager
def board_lock(board: str | os.PathLike[str]) -> Iterator[None]:
    """Hold the exclusive lock of ``board`` (blocks until every other holder lets go)."""
    path = lock_path(Path(board))
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "ab") as handle:
        _lock(handle)
        try:
            yield
        finally:
            _unlock(handle)


def update_board(
    path: str | os.PathLike[str], change: Callable[[dict[str, Any]], tuple[T, bool]]
) -> T:
    """Apply ``change`` to the board at ``path`` under its lock, and write it atomically.

    ``change`` gets the current board (the packaged one when ``path`` does not exist yet), edits it
    in place and returns ``(value, changed)``; ``value`` is passed on, and the board is written only
    when ``changed`` is true. When ``change`` raises, nothing is written.
    """
    p = Path(path)
    with board_lock(p):
        doc = read_board(p) if p.exists() else packaged_board()
        out, changed = change(doc)
        if changed:
            check_board(doc, f"{p} (after the change)")
            atomic_write_bytes(p, serialise(doc))
    return out
