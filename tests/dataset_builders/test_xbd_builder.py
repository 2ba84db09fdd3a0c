"""The xBD builder on generated real-format pairs and labels (and the real samples when present)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from dsb_support import no_partial, shared, shared_xbd

from agl_bench.app.cli import main
from agl_bench.core.errors import DatasetNotFoundError, NotFoundError
from agl_bench.data.areas import AreaStore
from agl_bench.data.manifest import load_manifest, verify_manifest
from agl_bench.dataset_builders._images import plan_fit
from agl_bench.dataset_builders.xbd import DAMAGE_CLASSES, XbdBuilder, cell_counts, parse_labels

CELL = 20  # 128 px fixture images resized to 5 x 5 cells of 20 px


def build(source: Path, root: Path, **kw: object) -> Path:
    kw.setdefault("cell_px", CELL)
    path, _ = XbdBuilder(source=str(source), **kw).build(root, progress=False)  # type: ignore[arg-type]
    return path


@pytest.fixture(scope="module")
def both(xbd_data: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("xbd-built")
    return build(xbd_data, root), build(xbd_data, root, observe="pre")


def test_post_and_pre_share_areas_and_episodes(both: tuple[Path, Path]) -> None:
    post, pre = (load_manifest(p) for p in both)
    assert post.id == "xbd_disaster-5x5-v2" and pre.id == "xbd_pre-5x5-v2"
    assert verify_manifest(post.path).ok and verify_manifest(pre.path).ok
    for split in ("train", "val", "test"):
        assert list(post.areas(split)) == list(pre.areas(split))
    assert {s: i.n_areas for s, i in post.splits.items()} == {"train": 3, "val": 1, "test": 2}
    for split in ("val", "test"):
        assert post.episodes(split) == pre.episodes(split)
    assert post.doc["sources"] == pre.doc["sources"]


def test_goals_come_from_the_pre_disaster_image(both: tuple[Path, Path]) -> None:
    post, pre = (load_manifest(p) for p in both)
    area_id = next(iter(post.areas("test")))
    assert post.areas("test")[area_id].goal_image is not None
    assert pre.areas("test")[area_id].goal_image is None
    post_store, pre_store = AreaStore(post), AreaStore(pre)
    assert np.array_equal(post_store.cells(area_id, "goal"), pre_store.cells(area_id, "goal"))
    assert not np.array_equal(post_store.cells(area_id), post_store.cells(area_id, "goal"))
    env = gym.make("agl_bench/AGL-v0", manifest=str(post.path), split="test")
    obs, _ = env.reset(options={"episode_index": 0})
    ep = env.unwrapped.task
    assert np.array_equal(obs["goal"], post_store.cells(ep.area_id, "goal")[ep.goal])


def test_unpaired_image_is_reported(both: tuple[Path, Path]) -> None:
    (item,) = load_manifest(both[0]).doc["builder"]["skipped"]
    assert item["scene"] == "santa-rosa-wildfire_00000007"
    assert "no pre-disaster image" in item["reason"]


def test_building_counts_by_damage_class(both: tuple[Path, Path], xbd_data: Path) -> None:
    area = load_manifest(both[0]).areas("test")["xbd-hurricane-matthew_00000005"]
    label = json.loads(
        (xbd_data / "test/labels/hurricane-matthew_00000005_post_disaster.json").read_text()
    )
    subtypes = [f["properties"]["subtype"] for f in label["features"]["xy"]]
    assert area.meta["buildings"] == len(subtypes) and area.meta["buildings_outside_grid"] == 0
    assert area.meta["damage"] == {k: subtypes.count(k) for k in DAMAGE_CLASSES}
    assert area.meta["damage"]["un-classified"] > 0
    assert sum(c["buildings"] for c in area.meta["cells"]) == len(subtypes)
    assert area.meta["labels"]["post"]["lnglat_bounds"][0] == pytest.approx(-77.9, abs=0.01)


def test_cell_counts_follow_the_size_policy() -> None:
    from agl_bench.dataset_builders.xbd import Building

    fit = plan_fit(1024, 1024, 5, 5, 204, "crop")  # window from (2, 2)
    cells, outside = cell_counts(
        [Building(1.0, 1.0, None), Building(2.0 + 204.5, 2.0 + 1.0, "destroyed")], fit, 5, 204, True
    )
    assert outside == 1 and cells[1]["buildings"] == 1 and cells[1]["damage"]["destroyed"] == 1


def test_malformed_labels_skip_their_pair(xbd_copy: Path, tmp_path: Path) -> None:
    labels = xbd_copy / "train/labels"
    (labels / "hurricane-matthew_00000001_post_disaster.json").write_text("{not json")
    doc = json.loads((labels / "joplin-tornado_00000002_post_disaster.json").read_text())
    doc["features"]["xy"][0]["properties"]["subtype"] = "flattened"
    (labels / "joplin-tornado_00000002_post_disaster.json").write_text(json.dumps(doc))
    doc = json.loads(
        (xbd_copy / "hold/labels/hurricane-matthew_00000004_pre_disaster.json").read_text()
    )
    doc["features"]["xy"][0]["wkt"] = "POLYGON ((1 2, 3"
    (xbd_copy / "hold/labels/hurricane-matthew_00000004_pre_disaster.json").write_text(
        json.dumps(doc)
    )
    path = build(xbd_copy, tmp_path)
    reasons = {s["scene"]: s["reason"] for s in load_manifest(path).doc["builder"]["skipped"]}
    assert "is not valid JSON" in reasons["hurricane-matthew_00000001"]
    assert "'flattened'" in reasons["joplin-tornado_00000002"]
    assert "not a WKT polygon" in reasons["hurricane-matthew_00000004"]
    assert load_manifest(path).splits["test"].n_areas == 2


def test_missing_labels_build_without_counts(xbd_copy: Path, tmp_path: Path) -> None:
    for p in (xbd_copy / "test/labels").glob("joplin-tornado_00000006_*"):
        p.unlink()
    area = load_manifest(build(xbd_copy, tmp_path)).areas("test")["xbd-joplin-tornado_00000006"]
    assert area.meta["labels"] is None and area.meta["cells"] is None


def test_disaster_filter(xbd_data: Path, tmp_path: Path) -> None:
    path = build(xbd_data, tmp_path, disasters=("joplin-tornado",))
    m = load_manifest(path)
    assert all("joplin" in a for s in m.splits for a in m.areas(s))
    assert m.doc["builder"]["skipped"] == []
    with pytest.raises(NotFoundError, match="Did you mean 'joplin-tornado'"):
        build(xbd_data, tmp_path, disasters=("joplin-tornato",))


def test_layout_error(tmp_path: Path) -> None:
    (tmp_path / "src" / "pictures").mkdir(parents=True)
    with pytest.raises(DatasetNotFoundError, match="tier3"):
        build(tmp_path / "src", tmp_path)
    no_partial(tmp_path)


def test_cli(xbd_data: Path, tmp_path: Path, capsys) -> None:
    argv = ["build", "xbd", "--source", str(xbd_data), "--cell-px", str(CELL), "--quiet"]
    assert main([*argv, "--observe", "pre", "--out", str(tmp_path)]) == 0
    assert "xbd_pre-5x5-v2: built" in capsys.readouterr().out


def test_real_labels() -> None:
    raw = shared("xbd/joplin-tornado_00000050_post_disaster.json").read_bytes()
    buildings, facts = parse_labels(raw, "joplin.json")
    doc = json.loads(raw)
    subtypes = [f["properties"]["subtype"] for f in doc["features"]["xy"]]
    assert [b.subtype for b in buildings] == subtypes and "un-classified" in subtypes
    assert facts["disaster"] == "joplin-tornado"
    assert facts["lnglat_bounds"][0] == pytest.approx(-94.47, abs=0.01)
    pre, _ = parse_labels(
        shared("xbd/joplin-tornado_00000050_pre_disaster.json").read_bytes(), "pre.json"
    )
    assert len(pre) == len(buildings) and all(b.subtype is None for b in pre)


def test_real_pair_and_unpaired_image(tmp_path: Path) -> None:
    names = (
        "hurricane-matthew_00000351_pre_disaster.png",
        "hurricane-matthew_00000351_post_disaster.png",
        "santa-rosa-wildfire_00000007_post_disaster.png",
    )
    m = load_manifest(build(shared_xbd(tmp_path / "src", names), tmp_path / "out", cell_px=300))
    (area,) = m.areas("test").values()
    assert area.cell_px == (300, 300) and area.meta["fit"]["resized_px"] == [1500, 1500]
    assert area.meta["labels"] is None  # the sample pair ships without labels
    assert [s["scene"] for s in m.doc["builder"]["skipped"]] == ["santa-rosa-wildfire_00000007"]


def test_png_pairs_do_not_ask_for_rasterio(xbd_data: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Only the images decide: the pairs' .json labels are not GeoTIFFs."""
    import agl_bench.dataset_builders.xbd as xbd

    asked: list[str] = []
    monkeypatch.setattr(xbd, "require", lambda name, *a, **k: asked.append(name))
    found = XbdBuilder(source=str(xbd_data)).discover(xbd_data)
    assert found.scenes and all(
        Path(p.files[r]).suffix == ".png" for p in found.scenes for r in ("pre", "post")
    )
    assert "rasterio" not in asked
