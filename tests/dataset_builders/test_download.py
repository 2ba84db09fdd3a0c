"""``agl-bench download masa`` against a local HTTP server on 127.0.0.1 serving fixture files.

The server speaks HTTP Range and misbehaves on demand per file: a connection that closes halfway
(truncated), wrong bytes of the right size (corrupt), HTTP 500 (server error), 404.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from agl_bench.app.cli import main
from agl_bench.core.errors import DownloadError
from agl_bench.data.io import sha256_file
from agl_bench.data.manifest import load_manifest
from agl_bench.dataset_builders.download import (
    Downloader,
    MasaDownload,
    RemoteFile,
    index_links,
    load_file_list,
)
from agl_bench.dataset_builders.masa import MasaBuilder

PREFIX = "/mass_buildings/"


class FixtureServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, files: dict[str, bytes]) -> None:
        super().__init__(("127.0.0.1", 0), Handler)
        self.files = files
        self.modes: dict[str, list[str]] = {}
        self.log: list[tuple[str, str | None]] = []

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}{PREFIX}"


class Handler(BaseHTTPRequestHandler):
    server: FixtureServer

    def log_message(self, *args: object) -> None:
        pass

    def do_GET(self) -> None:
        path = self.path.split("?")[0]
        rel = path[len(PREFIX) :] if path.startswith(PREFIX) else ""
        self.server.log.append((rel, self.headers.get("Range")))
        queue = self.server.modes.get(rel, [])
        mode = queue.pop(0) if queue else "ok"
        if rel.endswith("index.html"):
            folder = rel[: -len("index.html")]
            names = sorted(p[len(folder) :] for p in self.server.files if p.startswith(folder))
            body = "".join(f'<a href="{n}">{n}</a><br>\n' for n in names).encode()
            return self._send(200, body, {"Content-Type": "text/html"})
        if mode == "error":
            return self._send(500, b"internal error")
        if rel not in self.server.files or mode == "missing":
            return self._send(404, b"not found")
        data = self.server.files[rel]
        if mode == "corrupt":
            data = bytes(b ^ 0xFF for b in data)
        start = 0
        header = self.headers.get("Range")
        if header and header.startswith("bytes="):
            start = int(header[6:].split("-")[0])
        if start >= len(data) and start:
            return self._send(416, b"")
        body = data[start:]
        self.send_response(206 if start else 200)
        if start:
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Accept-Ranges", "bytes")
        self.end_headers()
        if mode == "truncate":
            self.wfile.write(body[: len(body) // 2])
            self.wfile.flush()
            self.close_connection = True
            return
        self.wfile.write(body)

    def _send(self, code: int, body: bytes, headers: dict[str, str] | None = None) -> None:
        self.send_response(code)
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)


@pytest.fixture()
def server(masa_data: dict[str, Path]) -> Iterator[FixtureServer]:
    root = masa_data["official"]
    files = {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*.tif*")}
    srv = FixtureServer(files)
    thread = threading.Thread(target=srv.serve_forever, args=(0.02,), daemon=True)
    thread.start()
    try:
        yield srv
    finally:
        srv.shutdown()
        srv.server_close()


def listing(masa_data: dict[str, Path]) -> list[RemoteFile]:
    return load_file_list(masa_data["files"])


def test_full_download_then_build(
    server: FixtureServer, masa_data: dict[str, Path], tmp_path: Path
) -> None:
    job = MasaDownload(to=str(tmp_path / "masa"), base_url=server.base_url)
    counts = job.run(backoff=0, progress=False)  # no checksum list: crawls the index pages
    assert counts == {"downloaded": 14, "resumed": 0, "present": 0}
    expected = {f.path: f.sha256 for f in listing(masa_data)}
    got = {
        p.relative_to(tmp_path / "masa").as_posix(): sha256_file(p)
        for p in (tmp_path / "masa").rglob("*.tif*")
    }
    assert got == expected
    written = json.loads((tmp_path / "masa" / "files.json").read_text())["files"]
    assert {r["path"]: r["sha256"] for r in written} == expected
    again = MasaDownload(
        to=str(tmp_path / "masa"),
        base_url=server.base_url,
        checksums=str(tmp_path / "masa" / "files.json"),
    ).run(progress=False)
    assert again["present"] == 14
    path, _ = MasaBuilder(source=str(tmp_path / "masa"), cell_px=20).build(
        tmp_path / "out", progress=False
    )
    assert load_manifest(path).splits["train"].n_areas == 5


def test_truncated_transfer_resumes_with_range(
    server: FixtureServer, masa_data: dict[str, Path], tmp_path: Path
) -> None:
    item = next(f for f in listing(masa_data) if f.path.endswith(".tiff"))
    server.modes[item.path] = ["truncate"]
    state = Downloader(server.base_url, tmp_path, backoff=0, progress=False).fetch(item)
    assert state == "downloaded"
    assert sha256_file(tmp_path / item.path) == item.sha256
    ranges = [r for p, r in server.log if p == item.path]
    assert ranges[0] is None and ranges[1] == f"bytes={item.size // 2}-"  # type: ignore[operator]
    assert not (tmp_path / (item.path + ".part")).exists()


def test_partial_file_from_an_earlier_run_resumes(
    server: FixtureServer, masa_data: dict[str, Path], tmp_path: Path
) -> None:
    item = listing(masa_data)[0]
    part = tmp_path / (item.path + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(server.files[item.path][:100])
    assert Downloader(server.base_url, tmp_path, progress=False).fetch(item) == "resumed"
    assert sha256_file(tmp_path / item.path) == item.sha256
    assert server.log == [(item.path, "bytes=100-")]


def test_corrupt_file_fails_and_leaves_nothing(
    server: FixtureServer, masa_data: dict[str, Path], tmp_path: Path
) -> None:
    item = listing(masa_data)[1]
    server.modes[item.path] = ["corrupt"] * 3
    downloader = Downloader(server.base_url, tmp_path, retries=2, backoff=0, progress=False)
    with pytest.raises(
        DownloadError, match=rf"{item.path}: sha256 .*\(corrupt copy\) after 3 attempts"
    ):
        downloader.fetch(item)
    assert not (tmp_path / item.path).exists()
    assert not (tmp_path / (item.path + ".part")).exists()


def test_corrupt_then_good_copy_succeeds(
    server: FixtureServer, masa_data: dict[str, Path], tmp_path: Path
) -> None:
    item = listing(masa_data)[1]
    server.modes[item.path] = ["corrupt"]
    assert Downloader(server.base_url, tmp_path, backoff=0, progress=False).fetch(item)
    assert sha256_file(tmp_path / item.path) == item.sha256


def test_server_errors_are_retried_then_reported(
    server: FixtureServer, masa_data: dict[str, Path], tmp_path: Path
) -> None:
    first, second = listing(masa_data)[:2]
    server.modes[first.path] = ["error", "error"]
    downloader = Downloader(server.base_url, tmp_path, retries=2, backoff=0, progress=False)
    assert downloader.fetch(first) == "downloaded"
    server.modes[second.path] = ["error"] * 5
    with pytest.raises(DownloadError, match=r"HTTP 500 .* after 3 attempts.*run the same command"):
        downloader.fetch(second)
    server.modes[second.path] = ["missing"]
    with pytest.raises(DownloadError, match="HTTP 404"):
        downloader.fetch(second)
    assert [p for p, _ in server.log].count(second.path) == 4  # 404 is not retried


def test_cli_download(
    server: FixtureServer, masa_data: dict[str, Path], tmp_path: Path, capsys
) -> None:
    argv = ["download", "masa", "--to", str(tmp_path / "d"), "--base-url", server.base_url]
    argv += ["--checksums", str(masa_data["files"]), "--splits", "test", "--backoff", "0"]
    assert main([*argv, "--quiet"]) == 0
    assert "4 downloaded" in capsys.readouterr().out  # 2 scenes + 2 maps
    assert main(["download", "xbd", "--to", str(tmp_path)]) == 1
    assert "xview2.org" in capsys.readouterr().err
    assert main(["download", "masa", "--to", str(tmp_path), "--splits", "tets"]) == 1
    assert "Did you mean 'test'" in capsys.readouterr().err


def test_file_list_formats(tmp_path: Path) -> None:
    digest = "ab" * 32
    (tmp_path / "SHA256SUMS").write_text(f"{digest}  train/sat/1_15.tiff\n")
    assert load_file_list(tmp_path / "SHA256SUMS") == [
        RemoteFile("train/sat/1_15.tiff", None, digest)
    ]
    (tmp_path / "bad.txt").write_text("not a checksum\n")
    with pytest.raises(Exception, match="sha256sum line"):
        load_file_list(tmp_path / "bad.txt")
    html = '<a href="22678915_15.tiff">x</a> <a href="../">up</a> <A HREF="sub/2_15.tif">'
    assert index_links(html, (".tif", ".tiff")) == ["22678915_15.tiff", "2_15.tif"]
