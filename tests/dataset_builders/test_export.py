"""``agl-bench export``: configs ``areas`` / ``episodes`` with standard split names, image
features filled, nested ``meta``, and a dataset card; read back with the ``datasets`` library."""

from __future__ import annotations

import json
from pathlib import Path

import datasets
import numpy as np
import pytest
from huggingface_hub import DatasetCard

from agl_bench.app.cli import main
from agl_bench.core.errors import AglError
from agl_bench.data.areas import AreaStore, read_image
from agl_bench.data.manifest import load_manifest
from agl_bench.dataset_builders.export import export_manifest, meta_feature, push_to_hub
from agl_bench.dataset_builders.mmgag import MmgagBuilder
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.dataset_builders.xbd import XbdBuilder


def _hub_load(folder: Path, config: str) -> datasets.DatasetDict:
    """``load_dataset`` on the export folder, as from the Hub; its cache inside the folder's
    parent (the test's own folder)."""
    return datasets.load_dataset(str(folder), config, cache_dir=str(folder.parent / "hf-cache"))


@pytest.fixture(scope="module")
def mmgag_manifest(mmgag_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path, _ = MmgagBuilder(source=str(mmgag_data), cell_px=32).build(
        tmp_path_factory.mktemp("mm"), progress=False
    )
    return path


def _pixels(image: object) -> np.ndarray:
    return np.asarray(image.convert("RGB"))  # type: ignore[attr-defined]


def test_synthetic_export_has_standard_splits_patches_and_a_card(
    manifest_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "hf"
    tables = export_manifest(manifest_path, out, progress=False)
    m = load_manifest(manifest_path)
    assert set(tables) == {"areas", "episodes"}
    assert sorted(p.name for p in out.iterdir()) == [
        ".agl-bench-export.json",  # the marker --overwrite looks for
        "README.md",
        "agl_manifest.json",
        "areas",
        "episodes",
    ]
    areas = datasets.load_from_disk(str(out / "areas"))
    assert list(areas) == ["train", "validation", "test"]
    assert [areas[s].split for s in areas] == ["train", "validation", "test"]
    assert [areas[s].num_rows for s in areas] == [4, 3, 6]
    feats = areas["test"].features
    assert isinstance(feats["image"], datasets.Image)
    assert isinstance(feats["patches"], datasets.List)
    assert isinstance(feats["patches"].feature, datasets.Image)
    row = areas["test"][0]
    area = m.areas("test")[row["area_id"]]
    assert row["split"] == "test" and len(row["patches"]) == 25
    cells = AreaStore(m).cells(area.area_id)
    for k in (0, 7, 24):  # row-major: patch 7 is row 1, column 2
        assert np.array_equal(_pixels(row["patches"][k]), cells[k // 5, k % 5])
    assert np.array_equal(_pixels(row["image"]), read_image(m, area.image or ""))
    # meta: nested features, not a JSON string
    assert isinstance(feats["meta"], dict) and isinstance(feats["meta"]["seed"], datasets.Value)
    assert row["meta"]["seed"] == area.meta["seed"]
    assert row["meta"]["cells"][3]["dominant"] == area.meta["cells"][3]["dominant"]
    # DatasetInfo: version from the manifest, licence and citation from the builder
    info = areas["test"].info
    assert str(info.version) == "3.0.0" and info.config_name == "areas"
    assert info.license.startswith("mit: ") and "sarkar2024gomaa" in info.citation
    assert m.sha256 in info.description
    assert json.loads((out / "agl_manifest.json").read_text())["sha256"] == m.sha256

    # The Hub's way in: the card's configs, read by load_dataset from the folder.
    episodes = _hub_load(out, "episodes")
    assert list(episodes) == ["validation", "test"] and episodes["test"].split == "test"
    first = m.episodes("test")[0]
    got = episodes["test"][0]
    assert (got["episode_id"], got["goal"], got["distance"]) == (
        first.episode_id,
        list(first.goal),
        first.distance,
    )
    hub_areas = _hub_load(out, "areas")
    assert hub_areas["validation"].split == "validation"
    assert hub_areas["test"].features == feats

    card = DatasetCard.load(out / "README.md")
    assert card.data.license == "mit"
    configs = {c["config_name"]: c for c in card.data.configs}
    assert set(configs) == {"areas", "episodes"}
    assert [f["split"] for f in configs["areas"]["data_files"]] == ["train", "validation", "test"]
    assert {i["config_name"] for i in card.data.dataset_info} == {"areas", "episodes"}
    text = card.text
    assert m.sha256 in text and "| version | 3 (the manifest's" in text
    assert "## Licence" in text and "MIT: the generated images" in text
    assert "@inproceedings{sarkar2024gomaa" in text
    params = json.loads(text.split("## Builder parameters\n\n```json\n")[1].split("```")[0])
    assert params == m.doc["builder"]["params"]
    assert "| `episodes` | `test` | 150 |" in text


def test_the_version_comes_from_the_manifest(tmp_path: Path) -> None:
    builder = SyntheticBuilder(grid=5, n_train=0, n_val=0, n_test=1, cell_px=16, version=9)
    path, _ = builder.build(tmp_path / "m", progress=False)
    tables = export_manifest(path, tmp_path / "hf", progress=False, patches=False)
    assert set(tables["areas"]) == {"test"}
    test = tables["areas"]["test"]
    assert str(test.info.version) == "9.0.0" and test[0]["patches"] is None
    assert (
        "| version | 9 (the manifest's; `datasets` version 9.0.0) |"
        in (tmp_path / "hf" / "README.md").read_text()
    )


def test_export_mmgag_keeps_its_stored_patches_and_ground_photos(
    mmgag_manifest: Path, tmp_path: Path
) -> None:
    export_manifest(mmgag_manifest, tmp_path / "hf", progress=False)
    m = load_manifest(mmgag_manifest)
    areas = datasets.load_from_disk(str(tmp_path / "hf" / "areas"))
    assert list(areas) == ["test"] and areas["test"].split == "test"
    row = areas["test"][0]
    area = m.areas("test")[row["area_id"]]
    assert len(row["patches"]) == 121 and row["image"] is None
    assert np.array_equal(_pixels(row["patches"][60]), read_image(m, area.patches[60]))
    assert row["meta"]["caption"] == area.meta["caption"] and row["meta"]["gsd_m"] == 0.6
    assert row["meta"]["centre"] == [5, 5]
    episodes = _hub_load(tmp_path / "hf", "episodes")
    photos = _hub_load(tmp_path / "hf", "ground_photos")
    ep = episodes["test"][0]
    assert ep["window"] == list(m.episodes("test")[0].window)
    assert ep["ground"] in photos["test"]["path"]
    card = DatasetCard.load(tmp_path / "hf" / "README.md")
    assert card.data.license == "other" and card.data.license_name == "mmgag-terms"
    assert "dataset card of the release" in card.data.license_details
    assert "Gomaa-Geo/MM-GAG" in card.text and "ground_photos" in card.text
    assert "dataset card of the release" in areas["test"].info.license


def test_export_xbd_from_the_command_line(xbd_data: Path, tmp_path: Path, capsys) -> None:
    path, _ = XbdBuilder(source=str(xbd_data), cell_px=20).build(tmp_path / "m", progress=False)
    out = tmp_path / "hf"
    assert main(["export", str(path), "--to", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "exported" in printed and "episodes       validation      25 rows" in printed
    m = load_manifest(path)
    areas = datasets.load_from_disk(str(out / "areas"))
    row = areas["test"][0]
    area = m.areas("test")[row["area_id"]]
    assert np.array_equal(_pixels(row["goal_image"]), read_image(m, area.goal_image or ""))
    assert len(row["patches"]) == 25
    assert row["meta"]["buildings"] == area.meta["buildings"]
    assert (
        row["meta"]["cells"][2]["damage"]["destroyed"]
        == 1
        == area.meta["cells"][2]["damage"]["destroyed"]
    )
    episodes = datasets.load_from_disk(str(out / "episodes"))
    assert list(episodes) == ["validation", "test"]  # no train episodes: tasks drawn at run time
    card = DatasetCard.load(out / "README.md")
    assert card.data.license == "cc-by-nc-sa-4.0" and "gupta2019creating" in card.text
    again = ["export", str(path), "--to", str(out), "--quiet", "--overwrite", "--no-patches"]
    assert main(again) == 0
    capsys.readouterr()
    assert datasets.load_from_disk(str(out / "areas"))["test"][0]["patches"] is None


def test_export_refuses_a_non_empty_folder(mmgag_manifest: Path, tmp_path: Path) -> None:
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "keep.txt").write_text("x")
    with pytest.raises(AglError, match="--overwrite"):
        export_manifest(mmgag_manifest, tmp_path / "busy", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("hf")) == ["busy"]
    with pytest.raises(AglError, match="replaces only an earlier export"):  # a user's folder
        export_manifest(mmgag_manifest, tmp_path / "busy", overwrite=True, progress=False)
    assert (tmp_path / "busy" / "keep.txt").read_text() == "x"
    export_manifest(mmgag_manifest, tmp_path / "done", progress=False)
    (tmp_path / "done" / "stale.txt").write_text("from an older export")
    export_manifest(mmgag_manifest, tmp_path / "done", overwrite=True, progress=False)
    assert not (tmp_path / "done" / "stale.txt").exists()  # an export replaces an export
    assert (tmp_path / "done" / "README.md").exists()
    with pytest.raises(AglError, match="not an agl-bench export"):
        push_to_hub(tmp_path / "hf-nothing", "me/x")  # refused before any network


def test_meta_of_mixed_types_falls_back_to_json_text() -> None:
    feature, note = meta_feature([{"a": 1, "b": {}}, {"a": 2.5, "b": None}])
    assert feature == {"a": datasets.Value("float64"), "b": datasets.Value("null")}
    assert note is None
    feature, note = meta_feature([{"a": 1}, {"a": "one"}])
    assert feature == datasets.Value("string") and note and "mixed types" in note


def test_export_never_replaces_the_manifest_its_parents_or_the_working_directory(
    mmgag_manifest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    manifest_json = mmgag_manifest / "manifest.json"
    before = manifest_json.read_bytes()
    for to in (mmgag_manifest, mmgag_manifest.parent, mmgag_manifest / "images"):
        with pytest.raises(AglError, match="manifest's folder"):
            export_manifest(mmgag_manifest, to, overwrite=True, progress=False)
    work = tmp_path / "work"
    work.mkdir()
    (work / "mine.txt").write_text("keep")
    monkeypatch.chdir(work)
    for to in (Path("."), work, tmp_path):
        with pytest.raises(AglError, match="working directory"):
            export_manifest(mmgag_manifest, to, overwrite=True, progress=False)
    link = tmp_path / "link"
    link.symlink_to(work)
    with pytest.raises(AglError, match="symbolic link"):
        export_manifest(mmgag_manifest, link, overwrite=True, progress=False)
    assert (work / "mine.txt").read_text() == "keep" and manifest_json.read_bytes() == before
