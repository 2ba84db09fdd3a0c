"""Defects found on real files no one here wrote (issue "Real data on the search track", N1-N3
and N5), each on a generated real-format fixture that the old code got wrong."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
from dsb_support import load_generator
from PIL import Image

from agl_bench.data.manifest import load_manifest
from agl_bench.dataset_builders._geo import read_mask
from agl_bench.dataset_builders.masa import MasaBuilder
from agl_bench.dataset_builders.mmgag import MmgagBuilder
from agl_bench.dataset_builders.xbd import XbdBuilder


def _areas(path: Path) -> dict[str, dict]:
    out = {}
    for file in sorted((path / "areas").glob("*.jsonl")):
        for line in file.read_text().splitlines():
            record = json.loads(line)
            out[record["scene"]] = record
    return out


def _skipped(path: Path) -> dict[str, str]:
    return {s["scene"]: s["reason"] for s in load_manifest(path).doc["builder"]["skipped"]}


def test_n1_the_geotiff_releases_tier1_folder_is_read_as_train(
    xbd_copy: Path, tmp_path: Path
) -> None:
    """The xView2 GeoTIFF release unpacks as ``geotiffs/{tier1,tier3,hold,test}``: ``tier1`` is
    its train folder (it was ignored without a word); a folder xBD does not have is named."""
    shutil.move(str(xbd_copy / "train"), str(xbd_copy / "tier1"))
    shutil.copytree(xbd_copy / "hold", xbd_copy / "extra")
    path, _ = XbdBuilder(source=str(xbd_copy), cell_px=20).build(tmp_path, progress=False)
    splits = {a["scene"]: a["split"] for a in _areas(path).values()}
    assert splits["hurricane-matthew_00000001"] == "train"
    assert splits["joplin-tornado_00000002"] == "train"
    reasons = _skipped(path)
    assert "extra" in reasons and "not an xBD folder" in reasons["extra"]


def _png(band: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(band.astype(np.uint8)).save(out, format="PNG")
    return out.getvalue()


def test_n2_a_0_1_map_with_an_ignore_border_counts_its_ones() -> None:
    """A 0/1 building map with a 255 ignore border was read as 0/255: only the border counted."""
    band = np.zeros((40, 40), dtype=np.uint8)
    band[10:20, 10:30] = 1  # 200 building pixels
    band[:, :2] = 255  # the ignore border
    mask, encoding = read_mask(_png(band), "map.png")
    assert int(mask.sum()) == 200 and encoding == "0/1, ignore 255"
    plain, kind = read_mask(_png(np.where(band == 1, 255, 0)), "map.png")
    assert int(plain.sum()) == 200 and kind == "0/255"
    ones, kind = read_mask(_png(np.where(band == 255, 0, band)), "map.png")
    assert int(ones.sum()) == 200 and kind == "0/1"


def test_n2_the_build_records_the_ignore_value(masa_copy: Path, tmp_path: Path) -> None:
    gen = load_generator("masa")
    band = np.zeros((100, 100), dtype=np.uint8)
    band[40:60, 20:80] = 1
    band[:5, :] = 255
    gen.write_geotiff(masa_copy / "train/map/10000011_15.tif", band[None], 0)
    path, _ = MasaBuilder(source=str(masa_copy), cell_px=20).build(tmp_path, progress=False)
    area = _areas(path)["10000011_15"]
    assert area["meta"]["source"]["map_encoding"] == "0/1, ignore 255"
    total = sum(c["building_fraction"] for c in area["meta"]["cells"]) * 400
    assert round(total) == 20 * 60  # the ones, not the border


def test_n3_a_map_named_as_its_image_is_told_apart(masa_copy: Path, tmp_path: Path) -> None:
    """Map and image share a file name: the size message named one file twice."""
    gen = load_generator("masa")
    sat = masa_copy / "train/sat/10000011_15.tiff"
    sat.rename(sat.with_suffix(".tif"))
    gen.write_geotiff(
        masa_copy / "train/map/10000011_15.tif", np.zeros((1, 80, 80), dtype=np.uint8), 0
    )
    path, _ = MasaBuilder(source=str(masa_copy), cell_px=20).build(tmp_path, progress=False)
    reason = _skipped(path)["10000011_15"]
    assert "map/10000011_15.tif is 80x80 px" in reason
    assert "sat/10000011_15.tif is 100x100 px" in reason


def test_n5_upper_case_jpg_patches_are_patches(mmgag_copy: Path, tmp_path: Path) -> None:
    """``sat_*.JPG`` patches were reported as "lacks 121 of 121 patches"."""
    folder = next(p for p in sorted((mmgag_copy / "sat_images_patches").iterdir()) if p.is_dir())
    for patch in folder.glob("sat_*.jpg"):
        patch.rename(patch.with_suffix(".JPG"))
    path, _ = MmgagBuilder(source=str(mmgag_copy), cell_px=32).build(tmp_path, progress=False)
    assert not any("lacks" in r for r in _skipped(path).values())
    assert Path(folder.name).stem in {a["scene"] for a in _areas(path).values()}


def test_n4_an_empty_split_is_said_at_build_and_at_run(masa_copy: Path, tmp_path: Path) -> None:
    """The paper split left test empty (train 8 / val 2 / test 0) without a word, and ``run``
    then failed with "unknown split 'test'"."""
    import pytest

    from agl_bench.core.errors import ManifestError

    shutil.rmtree(masa_copy / "test")
    path, _ = MasaBuilder(source=str(masa_copy), cell_px=20, split_policy="official").build(
        tmp_path, progress=False
    )
    said = [w["warning"] for w in load_manifest(path).doc["builder"]["warnings"]]
    assert any("the test split is empty" in w for w in said), said
    with pytest.raises(ManifestError, match=r"has no test split .*--split-policy official"):
        load_manifest(path).episodes("test")
