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
* A board given as a symbolic link is written through: the file it points to changes, the link
  stays, and the lock is the target's (two links to one board share one lock).
* Temporary files a killed writer left beside the board (``.<board>.<8 characters>.tmp``) are
  removed by the next change, under the lock (:func:`agl_bench.data.io.clean_stale_temps`).
* Every board read keeps within :func:`board_limits` (size, nesting, strings, integers).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, TypeVar

from agl_bench.core.errors import LeaderboardError
from agl_bench.data.datasets import data_home
from agl_bench.data.io import (
    JsonLimits,
    atomic_write_bytes,
    check_json_bounds,
    clean_stale_temps,
    read_json,
    write_target,
)
from agl_bench.leaderboard.schema import (
    HERE,
    LEADERBOARD_SCHEMA_VERSION,
    leaderboard_schema,
    validate,
)

PACKAGED_BOARD = HERE / "leaderboard.json"
BOARD_FILE = "leaderboard.json"
#: The largest board file read (documented in docs/leaderboard.md, "Limits").
BOARD_MAX_BYTES = 64 << 20
#: Nesting, string, key and integer bounds of a board.
BOARD_DEPTH, BOARD_STRING, BOARD_KEY = 32, 4096, 256

T = TypeVar("T")


def default_board_path() -> Path:
    """``$AGL_BENCH_HOME/leaderboard.json`` (the writable board)."""
    return data_home() / BOARD_FILE


def board_limits() -> JsonLimits:
    """The bounds every board read by agl-bench keeps within."""
    return JsonLimits(BOARD_MAX_BYTES, BOARD_DEPTH, BOARD_STRING, BOARD_KEY)


def lock_path(board: Path) -> Path:
    """The sidecar file that serialises changes to ``board``."""
    return board.with_name(board.name + ".lock")


def board_lock_path(board: str | os.PathLike[str]) -> Path:
    """The lock file of the board ``board`` is or links to (beside the file that is written)."""
    return lock_path(write_target(board))


def check_board(doc: Any, where: str) -> dict[str, Any]:
    """Check a parsed board: a JSON object of this schema version that follows the schema."""
    if not isinstance(doc, dict):
        raise LeaderboardError(f"{where} must hold a JSON object (an agl-bench leaderboard)")
    check_json_bounds(doc, board_limits(), where, LeaderboardError)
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
    doc = read_json(p, "leaderboard", LeaderboardError, board_limits())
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
    path = board_lock_path(board)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path, "ab")  # noqa: SIM115 - closed below, after the lock is let go
    except IsADirectoryError:
        raise LeaderboardError(
            f"cannot lock {board}: the lock file {path} is a folder; remove or rename that "
            f"folder (agl-bench creates the lock file itself) and run the command again"
        ) from None
    except OSError as exc:
        raise LeaderboardError(
            f"cannot lock {board}: cannot open the lock file {path} ({exc.strerror or exc}); "
            f"use a --leaderboard PATH in a folder you may write to"
        ) from None
    with handle:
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
    p = write_target(path)
    with board_lock(p):
        clean_stale_temps(p)  # under the lock, a temporary file is a killed writer's
        doc = read_board(p) if p.exists() else packaged_board()
        out, changed = change(doc)
        if changed:
            check_board(doc, f"{p} (after the change)")
            atomic_write_bytes(p, serialise(doc))
    return out
