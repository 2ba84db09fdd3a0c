"""A mirror that lies about sizes, or streams without end, and a file list with impossible
entries: ``agl-bench download`` says what the server or the list got wrong, never "unexpected",
and never fills the disk. A local HTTP server on 127.0.0.1 stands in for the host."""

from __future__ import annotations

import contextlib
import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from agl_bench.core.errors import AglError, DownloadError
from agl_bench.dataset_builders import download as dl
from agl_bench.dataset_builders.download import Downloader, RemoteFile, load_file_list

BODY = b"x" * 1000


class Liar(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), LiarHandler)
        self.length = "1000"  # the Content-Length header it sends
        self.body = BODY

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/"


class LiarHandler(BaseHTTPRequestHandler):
    server: Liar

    def log_message(self, *args: object) -> None:
        pass

    def do_GET(self) -> None:
        self.send_response(200)
        if self.server.length is not None:
            self.send_header("Content-Length", self.server.length)
        self.end_headers()
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            self.wfile.write(self.server.body)


@pytest.fixture()
def liar() -> Iterator[Liar]:
    srv = Liar()
    thread = threading.Thread(target=srv.serve_forever, args=(0.02,), daemon=True)
    thread.start()
    try:
        yield srv
    finally:
        srv.shutdown()
        srv.server_close()


@pytest.mark.parametrize("length", ["abc", "-5", "1e3", str(dl.MAX_FILE_BYTES + 1)])
def test_a_content_length_that_is_not_a_byte_count_is_the_servers_error(
    liar: Liar, tmp_path: Path, length: str
) -> None:
    liar.length = length
    down = Downloader(liar.base_url, tmp_path / "to", retries=0, backoff=0, progress=False)
    with pytest.raises(DownloadError, match=r"the server sent Content-Length .*not a byte count"):
        down.fetch(RemoteFile("a.tif"))
    assert not (tmp_path / "to" / "a.tif").exists()


def test_a_body_longer_than_the_list_says_stops_at_the_bound(
    liar: Liar, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(dl, "CHUNK", 100)
    liar.length, liar.body = None, b"y" * 5000  # no header, and more than the list's 1,000
    down = Downloader(liar.base_url, tmp_path / "to", retries=0, backoff=0, progress=False)
    with pytest.raises(DownloadError, match="more than the 1000 bytes announced"):
        down.fetch(RemoteFile("a.tif", size=1000))
    part = list((tmp_path / "to").rglob("*"))
    assert all(p.stat().st_size <= 1100 for p in part if p.is_file())  # read no further
    assert not (tmp_path / "to" / "a.tif").exists()


def test_an_endless_index_page_is_refused(
    liar: Liar, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(dl, "MAX_INDEX_BYTES", 500)
    liar.length = None
    down = Downloader(liar.base_url, tmp_path / "to", retries=0, backoff=0, progress=False)
    with pytest.raises(DownloadError, match="the index page is larger than"):
        down.get_text("index.html")


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ({"path": "a.tif", "size": "abc"}, r"files\[0\].size must be a byte count"),
        ({"path": "a.tif", "size": -1}, r"files\[0\].size must be a byte count"),
        ({"path": "a.tif", "size": 1.5}, r"files\[0\].size must be a byte count"),
        ({"path": "a.tif", "sha256": "0" * 10}, r"files\[0\].sha256 must be 64 hex digits"),
        ({"path": "", "size": 1}, r"files\[0\].path must be a file path"),
        ({"path": 7}, r"files\[0\].path must be a file path"),
        ("a.tif", r"files\[0\] is not an object"),
    ],
)
def test_impossible_file_list_entries_are_refused(
    tmp_path: Path, row: object, message: str
) -> None:
    path = tmp_path / "files.json"
    path.write_text(json.dumps({"files": [row]}))
    with pytest.raises(AglError, match=message):
        load_file_list(path)
    path.write_text(json.dumps({"files": "all"}))
    with pytest.raises(AglError, match="is not a file list"):
        load_file_list(path)
