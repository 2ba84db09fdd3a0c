"""Small file helpers: canonical JSON, hashing, atomic writes (temp file, then rename), and JSON
reads with bounded sizes (:class:`JsonLimits`)."""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import re
import secrets
import stat
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agl_bench.core.errors import AglError


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: the form every hash is taken over."""
    return json.dumps(
        obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    )


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


class WriteError(AglError):
    """A file that could not be written (a full disk, no permission); the old file is intact."""


#: Temporary files of :func:`atomic_write_bytes`: ``.<target name>.<8 characters>.tmp``.
TEMP_SUFFIX = ".tmp"
_TEMP_RANDOM = re.compile(r"[A-Za-z0-9_]{8}")


def temp_files_of(target: str | os.PathLike[str]) -> list[Path]:
    """The temporary files an interrupted :func:`atomic_write_bytes` of ``target`` can leave:
    regular files (not links) named ``.<name>.<8 letters, digits or _>.tmp`` beside it, owned by
    this user. Nothing else matches, so nothing else is ever removed."""
    target = Path(target)
    prefix = f".{target.name}."
    out = []
    try:
        names = os.listdir(target.parent)
    except OSError:
        return []
    for name in names:
        middle = name[len(prefix) : -len(TEMP_SUFFIX)]
        if not (name.startswith(prefix) and name.endswith(TEMP_SUFFIX)):
            continue
        if len(name) != len(prefix) + 8 + len(TEMP_SUFFIX) or not _TEMP_RANDOM.fullmatch(middle):
            continue
        path = target.parent / name
        try:
            info = path.lstat()
        except OSError:
            continue
        if stat.S_ISREG(info.st_mode) and info.st_uid == _uid():
            out.append(path)
    return sorted(out)


def _uid() -> int:
    getuid = getattr(os, "getuid", None)
    return int(getuid()) if getuid is not None else 0


def clean_stale_temps(target: str | os.PathLike[str], older_than_s: float = 0.0) -> list[Path]:
    """Remove the leftover temporary files of ``target`` (:func:`temp_files_of`) last changed
    more than ``older_than_s`` seconds ago; return those removed. Callers that hold the lock of
    every writer of ``target`` (the leaderboard) pass 0: any temporary file is then a dead
    writer's."""
    now = time.time()
    removed = []
    for path in temp_files_of(target):
        try:
            if now - path.lstat().st_mtime >= older_than_s:
                path.unlink()
                removed.append(path)
        except OSError:
            continue
    return removed


def _lock_temp(fd: int) -> None:
    """Hold an exclusive lock on a temporary file while it is written: a killed writer's lock
    goes with its process, so the next writer can tell a dead writer's file from a live one's."""
    try:
        import fcntl
    except ImportError:  # no flock here: leftovers are only removed under the board's lock
        return
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


def remove_dead_temps(target: str | os.PathLike[str], older_than_s: float = 2.0) -> list[Path]:
    """Remove the temporary files of ``target`` (:func:`temp_files_of`) whose writer is gone:
    older than ``older_than_s`` and locked by no one (a live writer holds its lock from the
    moment it opens the file). What a ``kill -9`` in the middle of a write leaves is cleaned by
    the next write of the same file."""
    try:
        import fcntl
    except ImportError:
        return []
    now = time.time()
    removed = []
    for path in temp_files_of(target):
        try:
            if now - path.lstat().st_mtime < older_than_s:
                continue
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # a live writer holds it
            os.close(fd)
            continue
        try:
            path.unlink()
            removed.append(path)
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed


def write_target(path: str | os.PathLike[str]) -> Path:
    """Where a write to ``path`` lands: the file a symbolic link points to (followed through
    every link, even a dangling one), else ``path`` itself."""
    p = Path(path)
    return Path(os.path.realpath(p)) if p.is_symlink() else p


def _write_failure(target: Path, existed: bool, exc: OSError) -> WriteError:
    reason = exc.strerror or str(exc)
    kept = (
        f"{target} is unchanged" if existed else f"{target} was not created"
    ) + " and no partial file was kept"
    if exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
        fix = "free some disk space (or write to another disk) and run the command again"
    elif exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        fix = "write to a folder you may write to, or fix its permissions"
    else:
        fix = "check the path and the disk, and run the command again"
    return WriteError(f"cannot write {target}: {reason}; {kept}: {fix}")


def _open_temp(target: Path) -> tuple[int, Path]:
    """A new temporary file beside ``target`` with the mode a new file gets (0o666 less the
    umask), opened for writing."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    flags |= getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = target.parent / f".{target.name}.{secrets.token_hex(4)}{TEMP_SUFFIX}"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, f"no free temporary name beside {target}")


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    * A symbolic link is written through: its target gets the data and the link stays a link.
    * A new file gets the mode the umask gives (0644 under umask 022); a file that exists keeps
      its mode.
    * A target that exists and is not a regular file (``/dev/null``, a FIFO, a terminal) is
      written to directly: renaming over it would replace the device itself.
    * Any failure to write (a full disk, no permission) raises :class:`WriteError` saying that
      the old file is unchanged; the temporary file is removed.
    """
    target = write_target(path)
    existed = target.exists()
    try:
        if existed and not target.is_file():
            if target.is_dir():
                raise AglError(f"{target} is a folder; give a file name")
            with open(target, "wb") as handle:
                handle.write(data)
            return
        target.parent.mkdir(parents=True, exist_ok=True)
        mode = stat.S_IMODE(target.stat().st_mode) if existed else None
        fd, tmp = _open_temp(target)
        try:
            _lock_temp(fd)
            if mode is not None and hasattr(os, "fchmod"):
                os.fchmod(fd, mode)
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
                handle.flush()
                os.fsync(handle.fileno())
                os.replace(tmp, target)  # still locked: no one takes it for a dead writer's
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except OSError as exc:
        raise _write_failure(target, existed, exc) from None
    remove_dead_temps(target)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 2) -> None:
    text = json.dumps(obj, indent=indent, ensure_ascii=False, allow_nan=False)
    atomic_write_text(path, text + "\n")


@dataclass(frozen=True)
class JsonLimits:
    """Bounds on a JSON file a user hands agl-bench (a results file, a leaderboard).

    Attributes:
        max_bytes: The largest file read; a larger one is refused before it is parsed.
        max_depth: The deepest nesting of arrays and objects (the top level is 1).
        max_string: The longest string value, in characters.
        max_key: The longest object key, in characters.
        max_int: The largest magnitude of an integer.
    """

    max_bytes: int
    max_depth: int = 32
    max_string: int = 4096
    max_key: int = 256
    max_int: int = 2**63 - 1


def size_label(n: int) -> str:
    """``128 MiB``, ``1 MiB``, ``512 KiB``, ``100 bytes``."""
    for unit, shift in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift and n % (1 << shift) == 0:
            return f"{n >> shift} {unit}"
    return f"{n} bytes"


def json_location(path: Any) -> str:
    """``metrics.per_distance["4"].sr`` for the path ``("metrics", "per_distance", "4", "sr")``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(part, str) and part.isidentifier():
            out += f".{part}" if out else part
        else:
            text = part if len(part) <= 40 else part[:40] + "..."
            out += f"[{json.dumps(text)}]"
    return out or "(top level)"


def check_json_bounds(
    doc: Any, limits: JsonLimits, where: str, error: type[AglError] = AglError
) -> None:
    """Raise ``error`` naming the first place where ``doc`` (parsed JSON) passes ``limits``:
    nesting depth, string and key length, integer magnitude, or a number that is not finite."""
    stack: list[tuple[Any, tuple[Any, ...]]] = [(doc, ())]
    while stack:
        value, path = stack.pop()
        if isinstance(value, dict | list):
            if len(path) + 1 > limits.max_depth:
                raise error(
                    f"{where} nests arrays or objects more than {limits.max_depth} levels deep "
                    f"(at {json_location(path)}); no agl-bench file nests that deep: restore or "
                    f"regenerate it"
                )
            if isinstance(value, dict):
                for key, item in value.items():
                    if len(key) > limits.max_key:
                        raise error(
                            f"{where}: a key of {len(key)} characters at {json_location(path)}; "
                            f"the most is {limits.max_key}: shorten it or regenerate the file"
                        )
                    stack.append((item, (*path, key)))
            else:
                stack.extend((item, (*path, i)) for i, item in enumerate(value))
        elif isinstance(value, str):
            if len(value) > limits.max_string:
                raise error(
                    f"{where}: {json_location(path)} is a string of {len(value)} characters; the "
                    f"most is {limits.max_string}: shorten it or regenerate the file"
                )
        elif isinstance(value, bool) or value is None:
            continue
        elif isinstance(value, int):
            if abs(value) > limits.max_int:
                raise error(
                    f"{where}: {json_location(path)} is an integer of {len(str(abs(value)))} "
                    f"digits; the most is 2**63 - 1 in magnitude: fix that value"
                )
        elif isinstance(value, float) and not math.isfinite(value):
            raise error(
                f"{where}: {json_location(path)} is {value}; agl-bench JSON holds finite numbers "
                f"only: fix that value"
            )


class _OutOfRange(ValueError):
    """A JSON number that reads as an infinite float (``1e999``)."""


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _OutOfRange(text if len(text) <= 40 else text[:40] + "...")
    return value


def check_regular_file(
    path: str | os.PathLike[str], what: str = "file", error: type[AglError] = AglError
) -> None:
    """Refuse a path that exists and is not a regular file (a FIFO, a socket, a device, a
    folder): opening a FIFO blocks until someone writes to it, so a read would hang forever.
    A missing path is left to the reader's own message."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror}") from None
    if stat.S_ISDIR(mode):
        raise error(f"{what} {path} is a folder; give the file")
    if not stat.S_ISREG(mode):
        raise error(
            f"{what} {path} is not a regular file (a pipe, socket or device); agl-bench reads "
            f"{what}s from ordinary files only"
        )


def read_json(
    path: str | os.PathLike[str],
    what: str = "JSON file",
    error: type[AglError] = AglError,
    limits: JsonLimits | None = None,
) -> Any:
    """Read JSON, turning every failure into ``error`` (an :class:`AglError`) naming the file.

    ``NaN``, ``Infinity`` and numbers out of the range of a float (``1e999``) are refused, and
    so is nesting too deep to parse. With ``limits``, a file larger than ``limits.max_bytes`` is
    refused before it is parsed, and the parsed document must keep within the other limits.
    """
    p = Path(path)
    check_regular_file(p, what, error)
    try:
        with open(p, "rb") as handle:
            raw = handle.read() if limits is None else handle.read(limits.max_bytes + 1)
    except FileNotFoundError:
        raise error(f"{what} not found: {p}") from None
    except OSError as exc:
        raise error(f"cannot read {what} {p}: {exc}") from None
    if limits is not None and len(raw) > limits.max_bytes:
        raise error(
            f"{what} {p} is larger than {size_label(limits.max_bytes)}, the most agl-bench reads "
            f"as a {what}; it was not written by agl-bench as it is: restore or regenerate it"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"cannot read {what} {p}: {exc}") from None
    try:
        doc = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except RecursionError:
        raise error(
            f"{what} {p} nests arrays or objects too deeply to read; no agl-bench file nests "
            f"that deep: restore or regenerate it"
        ) from None
    except _OutOfRange as exc:
        raise error(
            f"{what} {p} holds the number {exc}, which reads as infinity; agl-bench JSON holds "
            f"finite numbers only: fix that value or regenerate the file"
        ) from None
    except (json.JSONDecodeError, ValueError) as exc:
        raise error(f"{what} {p} is not valid JSON ({exc}); restore or regenerate it") from None
    if limits is not None:
        check_json_bounds(doc, limits, f"{what} {p}", error)
    return doc


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed in agl-bench JSON")
