"""Hostile mirrors and file lists for ``agl-bench download masa``: nothing is ever written
outside ``--to``, and no file the downloader did not write is replaced.

A local HTTP server on 127.0.0.1 serves a malicious index page (quoted ``../`` in the links,
backslashes) and the bytes of any name asked for.
"""

from __future__ import annotations

import hashlib
import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from agl_bench.app.cli import main
from agl_bench.core.errors import DownloadError
from agl_bench.dataset_builders.download import Downloader, MasaDownload, RemoteFile, index_links

PAYLOAD = b"II*\x00 not really a tiff, but bytes the mirror chose"
EVIL_LINKS = (
    "..%2F..%2F..%2F..%2Fvictim.tif",
    "..%5C..%5C..%5Cvictim2.tif",
    "%2E%2E%2Fvictim3.tif",
    "ok_1.tif",
)


class EvilServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), EvilHandler)
        self.asked: list[str] = []

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/m/"


class EvilHandler(BaseHTTPRequestHandler):
    server: EvilServer

    def log_message(self, *args: object) -> None:
        pass

    def do_GET(self) -> None:
        self.server.asked.append(self.path)
        if self.path.endswith("index.html"):
            body = "".join(f'<a href="{h}">{h}</a>\n' for h in EVIL_LINKS).encode()
        else:
            body = PAYLOAD
        self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)


@pytest.fixture()
def evil() -> Iterator[EvilServer]:
    srv = EvilServer()
    thread = threading.Thread(target=srv.serve_forever, args=(0.02,), daemon=True)
    thread.start()
    try:
        yield srv
    finally:
        srv.shutdown()
        srv.server_close()


def tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


@pytest.fixture()
def site(tmp_path: Path) -> tuple[Path, Path]:
    """``(top, to)``: ``to`` four levels below ``top``, which holds victims to overwrite."""
    top = tmp_path / "top"
    to = top / "a" / "b" / "c" / "to"
    to.mkdir(parents=True)
    for name in ("victim.tif", "victim2.tif", "victim3.tif"):
        (top / name).write_bytes(b"precious " + name.encode())
        (to.parent / name).write_bytes(b"precious " + name.encode())
    return top, to


def test_quoted_dot_dot_in_an_index_page_stays_inside(evil: EvilServer, site: tuple) -> None:
    top, to = site
    before = {k: v for k, v in tree(top).items() if not k.startswith("a/b/c/to/")}
    MasaDownload(to=str(to), base_url=evil.base_url, splits=("test",), maps=False).run(
        backoff=0, progress=False
    )
    after = {k: v for k, v in tree(top).items() if not k.startswith("a/b/c/to/")}
    assert after == before  # nothing outside --to changed
    assert sorted(tree(to)) == [
        "files.json",
        "test/sat/ok_1.tif",
        "test/sat/victim.tif",
        "test/sat/victim2.tif",
        "test/sat/victim3.tif",
    ]


def test_index_links_unquote_before_taking_the_name() -> None:
    assert index_links('<a href="..%2F..%2Fx.tif">', (".tif",)) == ["x.tif"]
    assert index_links('<a href="..%5C..%5Cx.tif">', (".tif",)) == ["x.tif"]
    assert index_links('<a href="%2E%2E">', (".tif",)) == []


def checksum_list(tmp_path: Path, path: str) -> Path:
    doc = {
        "files": [
            {"path": path, "size": len(PAYLOAD), "sha256": hashlib.sha256(PAYLOAD).hexdigest()}
        ]
    }
    out = tmp_path / "list.json"
    out.write_text(json.dumps(doc))
    return out


@pytest.mark.parametrize(
    "path",
    [
        "test/sat/../../../victim.tif",
        "test/sat/../../../../../../../victim.tif",
        "test/sat/..\\..\\victim.tif",
        "test/sat//victim.tif",
    ],
)
def test_a_file_list_naming_a_path_outside_is_refused(
    evil: EvilServer, site: tuple, tmp_path: Path, capsys: pytest.CaptureFixture[str], path: str
) -> None:
    top, to = site
    before = tree(top)
    listing = checksum_list(tmp_path, path)
    argv = ["download", "masa", "--to", str(to), "--base-url", evil.base_url, "--quiet"]
    assert main([*argv, "--checksums", str(listing), "--splits", "test", "--backoff", "0"]) == 1
    err = capsys.readouterr().err
    assert "refused" in err and "Traceback" not in err
    assert tree(top) == before


def test_an_absolute_path_is_refused(evil: EvilServer, site: tuple) -> None:
    top, to = site
    downloader = Downloader(evil.base_url, to, retries=0, backoff=0, progress=False)
    with pytest.raises(DownloadError, match="refused"):
        downloader.fetch(RemoteFile(str(top / "victim.tif")))
    assert (top / "victim.tif").read_bytes() == b"precious victim.tif"


def test_a_symlink_inside_to_leading_out_is_refused(evil: EvilServer, site: tuple) -> None:
    top, to = site
    (to / "test").mkdir()
    (to / "test" / "sat").symlink_to(top)
    downloader = Downloader(evil.base_url, to, retries=0, backoff=0, progress=False)
    with pytest.raises(DownloadError, match="outside --to"):
        downloader.fetch(RemoteFile("test/sat/victim.tif"))
    assert (top / "victim.tif").read_bytes() == b"precious victim.tif"


def test_a_symlinked_target_or_part_file_is_refused(evil: EvilServer, site: tuple) -> None:
    top, to = site
    (to / "test" / "sat").mkdir(parents=True)
    (to / "test" / "sat" / "ok_1.tif.part").symlink_to(top / "victim.tif")
    downloader = Downloader(evil.base_url, to, retries=0, backoff=0, progress=False)
    with pytest.raises(DownloadError, match="not a plain file"):
        downloader.fetch(RemoteFile("test/sat/ok_1.tif"))
    (to / "test" / "sat" / "ok_1.tif.part").unlink()
    (to / "test" / "sat" / "ok_1.tif").symlink_to(top / "victim2.tif")
    with pytest.raises(DownloadError, match=r"outside --to|not a plain file"):
        downloader.fetch(RemoteFile("test/sat/ok_1.tif"))
    assert (top / "victim.tif").read_bytes() == b"precious victim.tif"
    assert (top / "victim2.tif").read_bytes() == b"precious victim2.tif"


def test_a_file_the_downloader_did_not_write_is_never_replaced(
    evil: EvilServer, tmp_path: Path
) -> None:
    to = tmp_path / "to"
    mine = to / "test" / "sat" / "ok_1.tif"
    mine.parent.mkdir(parents=True)
    mine.write_bytes(b"the user's own file")
    item = RemoteFile("test/sat/ok_1.tif", len(PAYLOAD), hashlib.sha256(PAYLOAD).hexdigest())
    downloader = Downloader(evil.base_url, to, retries=0, backoff=0, progress=False)
    with pytest.raises(DownloadError, match="did not write it"):
        downloader.fetch(item)
    assert mine.read_bytes() == b"the user's own file"
    # A file the downloader wrote (listed in files.json) that went bad is fetched again.
    (to / "files.json").write_text(json.dumps({"files": [{"path": item.path}]}))
    again = Downloader(evil.base_url, to, retries=0, backoff=0, progress=False)
    assert again.fetch(item) == "downloaded"
    assert mine.read_bytes() == PAYLOAD
