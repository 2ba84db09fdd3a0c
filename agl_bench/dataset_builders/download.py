"""Per-file HTTP(S) downloads with resume, size and sha256 checks, and bounded retries.

A file is fetched into ``<name>.part``; an interrupted transfer resumes with an HTTP ``Range``
request; the ``.part`` file is renamed to its final name only after its size and sha256 match.
So a final file on disk is always complete: running the same command again resumes the rest.

Masa's official distribution (Mnih 2013) is one file per scene and map under
:attr:`MasaDownload.base_url`, listed by an ``index.html`` per folder. Checksums come from a file
list (``--checksums``: JSON ``{"files": [{"path", "size", "sha256"}]}`` or ``sha256sum`` lines);
without one, sizes are checked against ``Content-Length`` and the sha256 of every file is
recorded in ``files.json`` beside the data, to pass as ``--checksums`` on later downloads.
"""

from __future__ import annotations

import http.client
import json
import re
import socket
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from agl_bench.core.errors import AglError, DownloadError
from agl_bench.data.io import atomic_write_json, sha256_file

USER_AGENT = "agl-bench-downloader"
#: The list of files a download wrote (paths, sizes, sha256), beside the data.
WRITTEN_LIST = "files.json"
CHUNK = 1 << 20
#: The most an index page may hold (a listing is kilobytes; a server that streams more is not one).
MAX_INDEX_BYTES = 16 << 20
#: The most one file may hold (a file list's or ``Content-Length``'s size, when given, is the
#: bound; this is the bound when the server names none).
MAX_FILE_BYTES = 1 << 40


@dataclass(frozen=True)
class RemoteFile:
    """One file to fetch: ``path`` relative to the base URL and to the target folder."""

    path: str
    size: int | None = None
    sha256: str | None = None


class _Retry(Exception):
    """A failure worth another attempt; ``restart`` drops the partial file first."""

    def __init__(self, message: str, restart: bool = False) -> None:
        super().__init__(message)
        self.restart = restart


def load_file_list(path: str | Path) -> list[RemoteFile]:
    """Read a checksum list: JSON ``{"files": [...]}`` or ``sha256sum`` lines (``HASH  PATH``)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise AglError(f"cannot read the checksum list {p}: {exc}") from None
    if text.lstrip().startswith("{"):
        try:
            rows = json.loads(text)["files"]
            if not isinstance(rows, list):
                raise TypeError("files is not a list")
            return [_remote_file(p, i, r) for i, r in enumerate(rows)]
        except (ValueError, KeyError, TypeError) as exc:
            raise AglError(
                f'{p} is not a file list: expected JSON {{"files": [{{"path", "size", '
                f'"sha256"}}]}} ({exc})'
            ) from None
    files = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        match = re.fullmatch(r"([0-9a-fA-F]{64})\s+\*?(\S.*)", line.strip())
        if not match:
            raise AglError(f"{p}:{number} is not a sha256sum line (HASH  PATH): {line!r}")
        files.append(RemoteFile(match[2].strip(), None, match[1].lower()))
    return files


def _remote_file(where: Path, i: int, row: Any) -> RemoteFile:
    """One entry of a JSON file list, checked: a path, a size in bytes, a sha256."""
    if not isinstance(row, dict):
        raise TypeError(f"files[{i}] is not an object")
    path, size, digest = row.get("path"), row.get("size"), row.get("sha256")
    if not isinstance(path, str) or not path.strip():
        raise ValueError(f"files[{i}].path must be a file path, got {path!r:.60}")
    if size is not None and (
        isinstance(size, bool) or not isinstance(size, int) or not 0 <= size <= MAX_FILE_BYTES
    ):
        raise ValueError(
            f"files[{i}].size must be a byte count in 0..{MAX_FILE_BYTES}, got {size!r:.60}"
        )
    if digest is not None and (
        not isinstance(digest, str) or not re.fullmatch(r"[0-9a-fA-F]{64}", digest)
    ):
        raise ValueError(f"files[{i}].sha256 must be 64 hex digits, got {digest!r:.80}")
    return RemoteFile(path, size, digest.lower() if digest else None)


def _content_length(url: str, header: str | None) -> int | None:
    """The ``Content-Length`` header as a byte count (None when absent); a header that is not one
    is the server's error, said as such."""
    if header is None:
        return None
    text = header.strip()
    if not text.isdigit() or int(text) > MAX_FILE_BYTES:
        raise DownloadError(
            f"{url}: the server sent Content-Length {header!r:.40}, not a byte count in "
            f"0..{MAX_FILE_BYTES}; check --base-url (it should point at the dataset's host)"
        )
    return int(text)


class Downloader:
    """Fetch files from ``base_url`` into ``to``.

    Args:
        base_url: URL the file paths are relative to.
        to: Target folder.
        retries: Extra attempts per file after the first (HTTP 5xx, timeouts, short reads,
            checksum mismatches).
        backoff: Seconds before the first retry; doubles at each retry.
        timeout: Socket timeout per request, in seconds.
        progress: Print one line per file on stderr.
    """

    def __init__(
        self,
        base_url: str,
        to: str | Path,
        retries: int = 3,
        backoff: float = 1.0,
        timeout: float = 60.0,
        progress: bool = True,
    ) -> None:
        if retries < 0:
            raise AglError(f"--retries must be >= 0, got retries={retries}")
        self.base_url = base_url.rstrip("/") + "/"
        self.to = Path(to).expanduser()
        self.retries = retries
        self.backoff = backoff
        self.timeout = timeout
        self.progress = progress
        self._written: set[str] | None = None

    @property
    def written(self) -> set[str]:
        """Paths (relative to ``to``) this downloader wrote, from ``files.json`` of earlier runs
        and from this run."""
        if self._written is None:
            self._written = set()
            try:
                rows = json.loads((self.to / WRITTEN_LIST).read_text(encoding="utf-8"))["files"]
                self._written.update(str(r["path"]) for r in rows)
            except (OSError, ValueError, KeyError, TypeError, RecursionError):
                pass
        return self._written

    def target(self, path: str) -> Path:
        """Where ``path`` goes: inside ``to``, or :class:`DownloadError`.

        Refused: an absolute path, a ``..`` part, a backslash or NUL, and any path whose resolved
        location (symbolic links followed) is not inside ``to``.
        """
        parts = path.split("/")
        if (
            not path
            or path.startswith("/")
            or re.match(r"[A-Za-z]:", path)
            or any(part in ("", ".", "..") for part in parts)
            or "\\" in path
            or "\x00" in path
        ):
            raise DownloadError(
                f"refused to download {path!r}: a file list or index page may name only relative "
                f"paths inside --to ({self.to}), without '..', '\\' or an absolute path; check "
                f"--base-url and --checksums"
            )
        final = self.to / path
        self._confined(final)
        return final

    def _confined(self, path: Path) -> None:
        root = self.to.resolve()
        resolved = path.resolve()
        if resolved != root and root not in resolved.parents:
            raise DownloadError(
                f"refused to download to {path}: it resolves to {resolved}, outside --to "
                f"({root}); a symbolic link inside --to leads out of it: remove it and run again"
            )

    def url(self, path: str) -> str:
        return urllib.parse.urljoin(self.base_url, urllib.parse.quote(path))

    def _log(self, text: str) -> None:
        if self.progress:
            print(text, file=sys.stderr)

    def _open(self, url: str, offset: int = 0) -> Any:
        headers = {"User-Agent": USER_AGENT}
        if offset:
            headers["Range"] = f"bytes={offset}-"
        return urllib.request.urlopen(
            urllib.request.Request(url, headers=headers), timeout=self.timeout
        )

    def get_text(self, path: str) -> str:
        """GET a small text resource (an index page), with the same retries."""
        url = self.url(path)
        last = ""
        for attempt in range(self.retries + 1):
            try:
                with self._open(url) as response:
                    body = response.read(MAX_INDEX_BYTES + 1)
                    if len(body) > MAX_INDEX_BYTES:
                        raise DownloadError(
                            f"{url}: the index page is larger than {MAX_INDEX_BYTES >> 20} MiB; "
                            f"that is not a file listing: check --base-url"
                        )
                    return str(body.decode("utf-8", errors="replace"))
            except urllib.error.HTTPError as exc:
                if not _retryable(exc.code):
                    raise DownloadError(f"{url}: HTTP {exc.code} {exc.reason}") from None
                last = f"HTTP {exc.code}"
            except (urllib.error.URLError, OSError, http.client.HTTPException) as exc:
                last = _describe(exc)
            self._sleep(attempt)
        raise DownloadError(f"{url}: {last} after {self.retries + 1} attempts")

    def _sleep(self, attempt: int) -> None:
        if attempt < self.retries and self.backoff > 0:
            time.sleep(self.backoff * 2**attempt)

    # -- one file ----------------------------------------------------------------------------------
    def fetch(self, item: RemoteFile) -> str:
        """Fetch one file; returns ``"present"``, ``"downloaded"`` or ``"resumed"``.

        Raises:
            DownloadError: It still fails after the retries; a partial ``.part`` file is kept for
                a later resume unless its content was wrong.
        """
        final = self.target(item.path)
        part = final.with_name(final.name + ".part")
        for path in (final, part):
            if path.is_symlink() or (path.exists() and not path.is_file()):
                raise DownloadError(
                    f"{path} exists and is not a plain file (a link or a folder); the downloader "
                    f"writes only plain files inside {self.to}: move it away and run again"
                )
        if final.is_file():
            if self._matches(final, item):
                return "present"
            if item.path not in self.written:
                raise DownloadError(
                    f"{final} exists with other content than {item.path} of the file list, and "
                    f"this downloader did not write it (it is not in {self.to / WRITTEN_LIST}); "
                    f"it is left as it is: move it away (or delete it) and run again"
                )
            self._log(f"{item.path}: the file on disk does not match its checksum; fetching again")
            final.unlink()
        final.parent.mkdir(parents=True, exist_ok=True)
        self._confined(final)  # a folder made just now cannot lead outside either
        resumed = part.is_file() and part.stat().st_size > 0
        last = ""
        for attempt in range(self.retries + 1):
            try:
                self._transfer(item, part)
                self._verify(item, part)
                part.replace(final)
                self.written.add(item.path)
                return "resumed" if resumed else "downloaded"
            except _Retry as exc:
                last = str(exc)
                if exc.restart:
                    part.unlink(missing_ok=True)
                self._log(f"{item.path}: {last} (attempt {attempt + 1} of {self.retries + 1})")
            self._sleep(attempt)
        raise DownloadError(
            f"{item.path}: {last} after {self.retries + 1} attempts from {self.url(item.path)}; "
            f"run the same command again to resume (finished files are kept)"
        )

    def _matches(self, path: Path, item: RemoteFile) -> bool:
        if item.size is not None and path.stat().st_size != item.size:
            return False
        return item.sha256 is None or sha256_file(path) == item.sha256

    def _transfer(self, item: RemoteFile, part: Path) -> None:
        offset = part.stat().st_size if part.is_file() else 0
        if item.size is not None and offset > item.size:
            part.unlink()
            offset = 0
        if item.size is not None and offset == item.size:
            return  # complete already; verified next
        url = self.url(item.path)
        try:
            with self._open(url, offset) as response:
                status = getattr(response, "status", 200)
                if offset and status == 206:
                    start = _range_start(response.headers.get("Content-Range", ""))
                    if start != offset:
                        raise _Retry(f"server resumed at byte {start}, not {offset}", restart=True)
                    mode = "ab"
                else:
                    offset, mode = 0, "wb"
                length = _content_length(url, response.headers.get("Content-Length"))
                expected = offset + length if length is not None else item.size
                most = expected if expected is not None else MAX_FILE_BYTES
                with open(part, mode) as handle:
                    while True:
                        if offset > most:  # a body longer than announced: stop filling the disk
                            raise _Retry(
                                f"the server sent more than the {most} bytes announced",
                                restart=True,
                            )
                        try:
                            block = response.read(CHUNK)
                        except http.client.IncompleteRead as exc:
                            handle.write(exc.partial)
                            raise _Retry(
                                f"connection closed after {offset + len(exc.partial)} bytes"
                            ) from None
                        if not block:
                            break
                        handle.write(block)
                        offset += len(block)
        except urllib.error.HTTPError as exc:
            if exc.code == 416 and offset:
                return  # nothing left to send: verify what we have
            if not _retryable(exc.code):
                raise DownloadError(
                    f"{item.path}: HTTP {exc.code} {exc.reason} from {url}; check --base-url "
                    f"and the file list"
                ) from None
            raise _Retry(f"HTTP {exc.code} {exc.reason}") from None
        except (urllib.error.URLError, OSError, http.client.HTTPException) as exc:
            raise _Retry(_describe(exc)) from None
        got = part.stat().st_size
        if expected is not None and got < expected:
            raise _Retry(f"truncated transfer: {got} of {expected} bytes")

    def _verify(self, item: RemoteFile, part: Path) -> None:
        got = part.stat().st_size
        if item.size is not None and got != item.size:
            if got < item.size:
                raise _Retry(f"truncated: {got} of {item.size} bytes")
            raise _Retry(f"size {got} bytes, expected {item.size}", restart=True)
        if item.sha256 is not None:
            digest = sha256_file(part)
            if digest != item.sha256:
                raise _Retry(
                    f"sha256 {digest[:16]}... does not match the expected {item.sha256[:16]}... "
                    f"(corrupt copy)",
                    restart=True,
                )

    # -- many files --------------------------------------------------------------------------------
    def fetch_all(self, items: Iterable[RemoteFile]) -> dict[str, int]:
        """Fetch every file (going on past failures) and raise one error naming all failures."""
        counts = {"present": 0, "downloaded": 0, "resumed": 0}
        failures: list[str] = []
        items = list(items)
        for number, item in enumerate(items, 1):
            try:
                state = self.fetch(item)
            except DownloadError as exc:
                failures.append(str(exc))
                continue
            counts[state] += 1
            self._log(f"[{number}/{len(items)}] {item.path}: {state}")
        if failures:
            raise DownloadError(
                f"{len(failures)} of {len(items)} files failed: "
                + " | ".join(failures[:5])
                + (" | ..." if len(failures) > 5 else "")
            )
        return counts


def _retryable(code: int) -> bool:
    return code >= 500 or code in (408, 425, 429)


def _range_start(header: str) -> int | None:
    match = re.match(r"bytes\s+(\d+)-", header)
    return int(match[1]) if match else None


def _describe(exc: BaseException) -> str:
    if isinstance(exc, urllib.error.URLError) and not isinstance(exc, urllib.error.HTTPError):
        return f"cannot connect ({exc.reason})"
    if isinstance(exc, socket.timeout | TimeoutError):
        return "timed out"
    return f"{type(exc).__name__}: {exc}"


def index_links(html: str, suffixes: tuple[str, ...]) -> list[str]:
    """File names linked from an index page, by suffix, sorted."""
    names = set()
    for href in re.findall(r"""href\s*=\s*["']([^"'#?]+)["']""", html, flags=re.IGNORECASE):
        # Unquote first, then keep the last part: ``..%2F..%2Fx.tif`` is ``../../x.tif``, so
        # its name is ``x.tif`` (a quoted slash must not smuggle a path into the name).
        name = urllib.parse.unquote(href).replace("\\", "/").rsplit("/", 1)[-1]
        if name in ("", ".", "..") or "\x00" in name:
            continue
        if name.lower().endswith(suffixes):
            names.add(name)
    return sorted(names)


@dataclass(frozen=True)
class MasaDownload:
    """The official Masa distribution: one file per scene and per map.

    Args:
        to: Target folder (it gets the official layout the Masa builder reads).
        base_url: Overrides :attr:`base_url` (tests point it at a local server).
        checksums: A file list with sizes and sha256 (see :func:`load_file_list`).
        splits: Official folders to fetch (``train``, ``valid``, ``test``).
        maps: Also fetch the building maps.
    """

    to: str
    base_url: str | None = None
    checksums: str | None = None
    splits: tuple[str, ...] = ("train", "valid", "test")
    maps: bool = True

    #: Where Mnih's data page serves the files (one ``index.html`` per folder).
    BASE_URL: ClassVar[str] = "https://www.cs.toronto.edu/~vmnih/data/mass_buildings/"
    SPLITS: ClassVar[tuple[str, ...]] = ("train", "valid", "test")
    INDEX: ClassVar[str] = "index.html"
    LIST_NAME: ClassVar[str] = WRITTEN_LIST

    def folders(self) -> list[str]:
        for split in self.splits:
            if split not in self.SPLITS:
                from agl_bench.core.errors import unknown

                raise unknown("Masa split", split, self.SPLITS)
        kinds = ("sat", "map") if self.maps else ("sat",)
        return [f"{split}/{kind}" for split in self.splits for kind in kinds]

    def files(self, downloader: Downloader) -> list[RemoteFile]:
        """The files to fetch: from ``checksums`` when given, else from the index pages."""
        folders = self.folders()
        if self.checksums:
            listed = load_file_list(self.checksums)
            # By prefix, so that a listed ``train/sat/../../x`` is refused below, not skipped.
            return [f for f in listed if any(f.path.startswith(d + "/") for d in folders)]
        files: list[RemoteFile] = []
        for folder in folders:
            html = downloader.get_text(f"{folder}/{self.INDEX}")
            names = index_links(html, (".tif", ".tiff"))
            if not names:
                raise DownloadError(
                    f"{downloader.url(folder + '/' + self.INDEX)} lists no .tif/.tiff file; "
                    f"check --base-url"
                )
            files.extend(RemoteFile(f"{folder}/{name}") for name in names)
        return files

    def run(
        self, retries: int = 3, backoff: float = 1.0, timeout: float = 60.0, progress: bool = True
    ) -> dict[str, int]:
        """Download everything; writes ``files.json`` (sizes and sha256) next to the data."""
        downloader = Downloader(
            self.base_url or self.BASE_URL, self.to, retries, backoff, timeout, progress
        )
        files = self.files(downloader)
        if not files:
            raise DownloadError(
                f"the checksum list {self.checksums} names no file of {self.folders()}"
            )
        counts = downloader.fetch_all(files)
        rows = []
        for item in files:
            path = downloader.to / item.path
            digest = item.sha256 or sha256_file(path)
            rows.append({"path": item.path, "size": path.stat().st_size, "sha256": digest})
        atomic_write_json(downloader.to / self.LIST_NAME, {"files": rows})
        return counts
