"""Hostile manifests: paths leaving the folder, links, deep nesting, huge or fractional numbers.

Each case starts from a real built manifest, edits it the way an attacker would and *reseals* it
(recomputes the sha256 of the edited files and of ``manifest.json``), so that only the checks on
paths, structure and bounds stand between the edit and a run.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from agl_bench.app.cli import main
from agl_bench.core.errors import ManifestError
from agl_bench.data.areas import AreaStore
from agl_bench.data.io import sha256_file
from agl_bench.data.manifest import MANIFEST_FILE, _content_hash, load_manifest, verify_manifest
from agl_bench.run.env import AGLEnv


def copy_manifest(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "m" / src.name
    shutil.copytree(src, dst)
    return dst


def reseal(folder: Path, edit: Callable[[dict[str, Any]], None] | None = None) -> None:
    """Apply ``edit`` to manifest.json, rehash every listed file that exists, reseal."""
    path = folder / MANIFEST_FILE
    doc = json.loads(path.read_text())
    if edit is not None:
        edit(doc)
    if isinstance(doc.get("files"), dict):
        for rel in list(doc["files"]):
            if isinstance(rel, str) and (folder / rel).is_file():
                doc["files"][rel] = sha256_file(folder / rel)
    doc["sha256"] = _content_hash(doc)
    path.write_text(json.dumps(doc, indent=2))


def edit_first_record(folder: Path, relpath: str, change: Callable[[dict[str, Any]], None]) -> None:
    lines = (folder / relpath).read_text().splitlines()
    record = json.loads(lines[0])
    change(record)
    lines[0] = json.dumps(record)
    (folder / relpath).write_text("\n".join(lines) + "\n")


def refused_everywhere(folder: Path, capsys: pytest.CaptureFixture[str], match: str) -> None:
    """verify fails, loading (or the first read) raises ManifestError, run exits 1 cleanly."""
    report = verify_manifest(folder)
    assert not report.ok and any(match in p for p in report.problems), report.problems
    with pytest.raises(ManifestError, match=match):
        m = load_manifest(folder)
        AGLEnv(m, split="test").reset(options={"episode_index": 0})
    capsys.readouterr()
    assert main(["verify", str(folder)]) == 1
    argv = ["run", "--agent", "random", "--manifest", str(folder), "--quiet", "--trials", "1"]
    assert main([*argv, "--out", str(folder.parent / "r.json")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error:" in err
    assert not (folder.parent / "r.json").exists()


@pytest.fixture()
def m(manifest_path: Path, tmp_path: Path) -> Path:
    return copy_manifest(manifest_path, tmp_path)


@pytest.mark.parametrize("bad", ["../../../../etc/passwd", "/etc/passwd", "../outside.png"])
def test_files_table_outside_the_folder(m: Path, capsys: Any, bad: str) -> None:
    (m.parent / "outside.png").write_bytes(b"not part of the manifest")

    def edit(doc: dict[str, Any]) -> None:
        doc["files"][bad] = "0" * 64

    reseal(m, edit)
    refused_everywhere(m, capsys, "outside the manifest folder" if bad[0] == "." else "absolute")


def test_split_path_outside(m: Path, capsys: Any) -> None:
    shutil.copy(m / "areas" / "test.jsonl", m.parent / "outside.jsonl")

    def edit(doc: dict[str, Any]) -> None:
        doc["splits"]["test"]["areas"] = "../outside.jsonl"
        doc["files"]["../outside.jsonl"] = doc["files"]["areas/test.jsonl"]

    reseal(m, edit)
    refused_everywhere(m, capsys, "outside the manifest folder")


def test_area_image_outside_with_resealed_sha(m: Path, capsys: Any) -> None:
    first = json.loads((m / "areas" / "test.jsonl").read_text().splitlines()[0])
    shutil.copy(m / first["image"], m.parent / "outside.png")
    edit_first_record(m, "areas/test.jsonl", lambda r: r.update(image="../outside.png"))
    reseal(m)
    refused_everywhere(m, capsys, "outside the manifest folder")


def test_area_image_not_in_the_files_table(m: Path, capsys: Any) -> None:
    first = json.loads((m / "areas" / "test.jsonl").read_text().splitlines()[0])
    shutil.copy(m / first["image"], m / "unlisted.png")
    edit_first_record(m, "areas/test.jsonl", lambda r: r.update(image="unlisted.png"))
    reseal(m)
    refused_everywhere(m, capsys, "does not list")


def test_a_symlink_leaving_the_folder(m: Path, capsys: Any) -> None:
    first = json.loads((m / "areas" / "test.jsonl").read_text().splitlines()[0])
    image = m / first["image"]
    shutil.copy(image, m.parent / "outside.png")  # same bytes: the sha256 alone cannot tell
    image.unlink()
    image.symlink_to(m.parent / "outside.png")
    refused_everywhere(m, capsys, "outside the manifest folder")


def test_a_symlinked_folder_leaving(m: Path, capsys: Any) -> None:
    shutil.move(m / "images" / "test", m.parent / "images-test")
    (m / "images" / "test").symlink_to(m.parent / "images-test")
    refused_everywhere(m, capsys, "outside the manifest folder")


def nested(depth: int) -> Any:
    value: Any = 0
    for _ in range(depth):
        value = [value]
    return value


def test_deeply_nested_manifest_json(m: Path, capsys: Any) -> None:
    text = (m / MANIFEST_FILE).read_text()
    (m / MANIFEST_FILE).write_text(
        text.rstrip()[:-1] + ', "x": ' + "[" * 100_000 + "]" * 100_000 + "}"
    )
    # the message itself, not the test's folder name (it holds "nested" too)
    deep = r"manifest\.json (nests .* too deeply|must hold .* nested at most)"
    with pytest.raises(ManifestError, match=deep):
        load_manifest(m)
    with pytest.raises(ManifestError, match=deep):
        verify_manifest(m)
    assert main(["verify", str(m)]) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_deeply_nested_record(m: Path, capsys: Any) -> None:
    path = m / "areas" / "test.jsonl"
    lines = path.read_text().splitlines()
    lines[0] = lines[0][:-1] + ', "deep": ' + "[" * 100_000 + "]" * 100_000 + "}"
    path.write_text("\n".join(lines) + "\n")
    reseal(m)
    refused_everywhere(m, capsys, "JSON")


def test_huge_grid_resealed(m: Path, capsys: Any) -> None:
    reseal(m, lambda doc: doc.update(grid={"rows": 100_000, "cols": 100_000}))
    with pytest.raises(ManifestError, match=r"2\.\.32"):
        load_manifest(m)
    assert main(["run", "--agent", "random", "--manifest", str(m), "--quiet"]) == 1
    assert "2..32" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("relpath", "change", "match"),
    [
        ("areas/test.jsonl", lambda r: r.update(cells=[5.5, 5]), "area cells"),
        ("areas/test.jsonl", lambda r: r.update(cells=[100_000, 100_000]), "area cells"),
        ("areas/test.jsonl", lambda r: r.update(cell_px=[1e9, 64]), "area cell_px"),
        ("episodes/test.jsonl", lambda r: r.update(start=[2.9, 0.0]), "episode start"),
        ("episodes/test.jsonl", lambda r: r.update(goal=[True, 2]), "episode goal"),
        ("episodes/test.jsonl", lambda r: r.update(ground="../../x.png"), "outside"),
    ],
)
def test_fractional_or_huge_record_numbers(
    m: Path, capsys: Any, relpath: str, change: Any, match: str
) -> None:
    edit_first_record(m, relpath, change)
    reseal(m)
    refused_everywhere(m, capsys, match)


def test_malformed_splits_table(m: Path, capsys: Any) -> None:
    reseal(m, lambda doc: doc["splits"].update(test=5))
    with pytest.raises(ManifestError, match="split 'test'"):
        load_manifest(m)
    assert main(["verify", str(m)]) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_a_clean_manifest_still_verifies_and_reads(m: Path) -> None:
    assert verify_manifest(m).ok
    store = AreaStore(load_manifest(m))
    assert store.cells(next(iter(load_manifest(m).areas("test")))).ndim == 5
