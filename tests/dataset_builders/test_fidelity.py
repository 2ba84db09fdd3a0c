"""Real-data fidelity: every quirk real downloads have is built right or reported with its reason.

Fixtures are GeoTIFFs and PNGs written through rasterio and Pillow: paletted, uint16, 0/1 maps,
no CRS, xView2's GeoTIFF pairs, junk files, the same bytes in several layouts.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from dsb_support import load_generator, no_partial

from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid
from agl_bench.data.areas import AreaStore
from agl_bench.data.manifest import ManifestWriter, load_manifest, verify_manifest
from agl_bench.dataset_builders.masa import MasaBuilder
from agl_bench.dataset_builders.mmgag import MmgagBuilder
from agl_bench.dataset_builders.xbd import XbdBuilder

CELL = 20
MASA = load_generator("masa")


def masa(source: Path, root: Path, **kw: object) -> Path:
    kw.setdefault("cell_px", CELL)
    kw.setdefault("workers", 1)
    path, _ = MasaBuilder(source=str(source), **kw).build(root, progress=False)  # type: ignore[arg-type]
    return path


def splits(path: Path) -> dict[str, str]:
    m = load_manifest(path)
    return {a.scene: s for s in m.splits for a in m.areas(s).values()}


def records(path: Path) -> dict[str, dict]:
    out = {}
    for file in sorted((path / "areas").glob("*.jsonl")):
        for line in file.read_text().splitlines():
            rec = json.loads(line)
            out[rec["scene"]] = rec
    return out


# -- splits ----------------------------------------------------------------------------------------
def test_restoring_a_skipped_scene_moves_no_other(masa_copy: Path, tmp_path: Path) -> None:
    full = splits(masa(masa_copy, tmp_path / "full"))
    map_file = masa_copy / "train/map/10000012_15.tif"
    saved = map_file.read_bytes()
    map_file.unlink()
    without = splits(masa(masa_copy, tmp_path / "without"))
    assert "10000012_15" not in without
    assert without == {s: v for s, v in full.items() if s != "10000012_15"}
    map_file.write_bytes(saved)
    assert splits(masa(masa_copy, tmp_path / "restored")) == full


def test_junk_files_neither_build_nor_move_scenes(masa_copy: Path, tmp_path: Path) -> None:
    clean = masa(masa_copy, tmp_path / "clean", ignore_maps=True)
    for folder in ("train/sat", "train/map", "test/sat"):
        (masa_copy / folder / "._10000011_15.tiff").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
        (masa_copy / folder / ".DS_Store").write_bytes(b"\x00\x00\x00\x01Bud1")
        (masa_copy / folder / "Thumbs.db").write_bytes(b"\xd0\xcf\x11\xe0")
    junk = masa(masa_copy, tmp_path / "junk", ignore_maps=True)
    assert load_manifest(junk).sha256 == load_manifest(clean).sha256
    assert load_manifest(junk).doc["builder"]["skipped"] == []
    with_maps = masa(masa_copy, tmp_path / "maps")
    assert load_manifest(with_maps).doc["builder"]["skipped"] == []


def test_strict_names_the_real_offender_not_junk(masa_copy: Path, tmp_path: Path) -> None:
    (masa_copy / "train/sat/._10000011_15.tiff").write_bytes(b"\x00\x05\x16\x07")
    (masa_copy / "test/sat/10000016_15.tiff").write_text("not an image\n")
    with pytest.raises(AglError, match=r"first 10000016_15: 10000016_15\.tiff is not a readable"):
        masa(masa_copy, tmp_path, strict=True)
    no_partial(tmp_path)


# -- layouts and paths -----------------------------------------------------------------------------
def test_every_layout_of_the_same_bytes_gives_one_hash(
    masa_data: dict[str, Path], tmp_path: Path
) -> None:
    official = tmp_path / "official"
    mirror = tmp_path / "deep/er/mirror"
    shutil.copytree(masa_data["official"], official)
    shutil.copytree(masa_data["mirror"], mirror)
    for root, rel in ((official, "train/map"), (mirror, "tiff/train_labels")):
        (root / rel / "10000014_15.tif").unlink()  # a skip: its reason must name no folder
        (root / rel / "._10000011_15.tif").write_bytes(b"\x00\x05\x16\x07")
    copies = (  # one scene in two split folders, with its map
        (official, "test/sat", "valid/sat", ".tiff"),
        (official, "test/map", "valid/map", ".tif"),
        (mirror, "tiff/test", "tiff/val", ".tiff"),
        (mirror, "tiff/test_labels", "tiff/val_labels", ".tif"),
    )
    for root, src, dst, ext in copies:
        shutil.copyfile(root / src / f"10000016_15{ext}", root / dst / f"10000016_15{ext}")
    hashes = {
        load_manifest(masa(source, tmp_path / f"out{i}")).sha256
        for i, source in enumerate((official, mirror, mirror / "tiff"))
    }
    assert len(hashes) == 1
    doc = load_manifest(masa(official, tmp_path / "again")).doc
    reasons = {s["scene"]: s["reason"] for s in doc["builder"]["skipped"]}
    assert set(reasons) == {"10000014_15", "10000016_15"}
    assert "repeats the scene of the val folder" in reasons["10000016_15"]
    for reason in reasons.values():
        assert "/" not in reason.replace("0/1", "")  # file names only, no folder of one layout


# -- pixels ----------------------------------------------------------------------------------------
def _scene(root: Path, name: str, pixels: np.ndarray, **profile: object) -> Path:
    path = root / "test/sat" / f"{name}.tiff"
    MASA.write_geotiff(path, pixels, **profile)  # type: ignore[arg-type]
    return path


def test_paletted_geotiff_is_expanded_through_its_colour_map(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    index = (rng.integers(0, 4, size=(1, 5, 5)).repeat(20, axis=1).repeat(20, axis=2)).astype(
        np.uint8
    )
    colours = {
        0: (200, 30, 30, 255),
        1: (30, 180, 40, 255),
        2: (40, 60, 210, 255),
        3: (220, 210, 90, 255),
    }
    path = tmp_path / "src/test/sat/30000001_15.tiff"
    path.parent.mkdir(parents=True)
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=100,
        height=100,
        count=1,
        dtype="uint8",
        crs="EPSG:26986",
        transform=Affine(1, 0, 229018, 0, -1, 894870),
        photometric="palette",
    ) as dst:
        dst.write(index)
        dst.write_colormap(1, colours)
    out = masa(tmp_path / "src", tmp_path / "out", split_policy="official")
    m = load_manifest(out)
    (area,) = m.areas("test").values()
    assert area.meta["source"]["band_rule"] == "palette"
    cells = AreaStore(m).cells(area.area_id).astype(float)  # (5, 5, 20, 20, 3)
    truth = np.array([colours[int(i)][:3] for i in index[0].ravel()], dtype=float).reshape(
        100, 100, 3
    )
    stored = cells.transpose(0, 2, 1, 3, 4).reshape(100, 100, 3)
    assert np.abs(stored - truth).mean() < 4.0  # JPEG q95 of flat colours; grey indexes: ~150


def test_uint16_pixels_saturated_by_the_stretch_are_valid(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    pixels = (MASA.smooth_image(rng, 100, 100, 3) * 16 + 100).astype(np.uint16)
    pixels[:, 40:50, :] = 60000  # bright roofs: above p98, stretched to 255 in every band
    pixels[:, :10, :] = 65535  # the dtype's maximum everywhere: no-data (10 % of the area)
    _scene(tmp_path / "src", "30000002_15", pixels)
    meta = records(masa(tmp_path / "src", tmp_path / "out", split_policy="official"))[
        "30000002_15"
    ]["meta"]
    assert meta["source"]["dtype"] == "uint16"
    assert meta["nodata_fraction"] == pytest.approx(0.10)


def test_zero_one_building_map_is_detected_and_recorded(masa_copy: Path, tmp_path: Path) -> None:
    map_path = masa_copy / "train/map/10000011_15.tif"
    with rasterio.open(map_path) as src:
        values = src.read(1)
        profile = src.profile
    truth = values > 127
    with rasterio.open(map_path, "w", **profile) as dst:
        dst.write((truth).astype(np.uint8)[None])  # the same map stored as 0/1
    rec = records(masa(masa_copy, tmp_path))
    meta = rec["10000011_15"]["meta"]
    assert meta["source"]["map_encoding"] == "0/1"
    assert meta["building_fraction"] == pytest.approx(truth.mean(), abs=1e-6) and truth.mean() > 0
    assert rec["10000012_15"]["meta"]["source"]["map_encoding"] == "0/255"


def test_scene_without_crs_has_no_footprints_and_a_warning(tmp_path: Path) -> None:
    import warnings

    from rasterio.errors import NotGeoreferencedWarning

    rng = np.random.default_rng(5)
    path = tmp_path / "src/test/sat/30000003_15.tiff"
    path.parent.mkdir(parents=True)
    pixels = MASA.smooth_image(rng, 100, 100, 3).astype(np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(
            path, "w", driver="GTiff", width=100, height=100, count=3, dtype="uint8"
        ) as dst:
            dst.write(pixels)
    doc = load_manifest(masa(tmp_path / "src", tmp_path / "out", split_policy="official")).doc
    (warning,) = [w for w in doc["builder"]["warnings"] if w["scene"] != "(all)"]
    assert warning["scene"] == "30000003_15" and "has no CRS" in warning["warning"]
    meta = records(tmp_path / "out/masa-5x5-v3")["30000003_15"]["meta"]
    assert meta["crs"] is None and meta["footprint_lonlat"] is None
    assert all(c["footprint"] is None and c["footprint_lonlat"] is None for c in meta["cells"])


# -- interruptions ---------------------------------------------------------------------------------
def test_next_build_removes_a_killed_builds_partial(
    masa_data: dict[str, Path], tmp_path: Path
) -> None:
    writer = ManifestWriter(tmp_path, "masa", 3, Grid.square(5), [4], 5, 0, ["aerial"], {})
    writer.__enter__()  # a build killed with SIGKILL: its folder stays, __exit__ never runs
    writer.add_file("images/train/x.jpg", b"\xff" * 4096)
    assert list(tmp_path.glob(".masa-5x5-v3.*.partial"))
    path = masa(masa_data["official"], tmp_path)
    no_partial(tmp_path)
    assert verify_manifest(path).ok and not (tmp_path / ".masa-5x5-v3.lock").exists()


# -- xBD -------------------------------------------------------------------------------------------
def _xbd_tif(path: Path, pixels: np.ndarray, crs: str, transform: Affine) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=pixels.shape[2],
        height=pixels.shape[1],
        count=3,
        dtype="uint8",
        crs=crs,
        transform=transform,
    ) as dst:
        dst.write(pixels)


def test_xbd_geotiff_pairs_are_built(xbd_copy: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    images = xbd_copy / "test/images"
    utm = Affine(0.3, 0, 363000.0, 0, -0.3, 4104000.0)  # Joplin, EPSG:26915
    lonlat = Affine(3e-6, 0, -94.5, 0, -3e-6, 37.08)
    for name, crs, t in (
        ("joplin-tornado_00000100", "EPSG:26915", utm),
        ("joplin-tornado_00000101", "EPSG:4326", lonlat),
    ):
        for phase in ("pre", "post"):
            pixels = rng.integers(20, 230, size=(3, 128, 128)).astype(np.uint8)
            _xbd_tif(images / f"{name}_{phase}_disaster.tif", pixels, crs, t)
    path, _ = XbdBuilder(source=str(xbd_copy), cell_px=CELL, workers=1).build(
        tmp_path, progress=False
    )
    m = load_manifest(path)
    test = m.areas("test")
    assert {"xbd-joplin-tornado_00000100", "xbd-joplin-tornado_00000101"} <= set(test)
    utm_area = test["xbd-joplin-tornado_00000100"]
    assert utm_area.meta["crs"] == "EPSG:26915"
    import shapely

    lon, lat = shapely.from_wkt(utm_area.meta["footprint_lonlat"]).centroid.coords[0]
    assert lon == pytest.approx(-94.5, abs=0.1) and lat == pytest.approx(37.07, abs=0.1)
    assert test["xbd-joplin-tornado_00000101"].meta["crs"] == "EPSG:4326"
    assert test["xbd-hurricane-matthew_00000005"].meta.get("crs") is None  # PNG pairs as before


def test_xbd_with_only_geotiffs(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    t = Affine(0.3, 0, 363000.0, 0, -0.3, 4104000.0)
    for folder, number in (("train", 1), ("hold", 2), ("test", 3)):
        for phase in ("pre", "post"):
            pixels = rng.integers(20, 230, size=(3, 128, 128)).astype(np.uint8)
            name = f"joplin-tornado_{number:08d}_{phase}_disaster.tif"
            _xbd_tif(tmp_path / "src" / folder / "images" / name, pixels, "EPSG:26915", t)
    (tmp_path / "src/test/images/.DS_Store").write_bytes(b"\x00\x00\x00\x01Bud1")
    path, _ = XbdBuilder(source=str(tmp_path / "src"), cell_px=CELL, workers=1).build(
        tmp_path / "out", progress=False
    )
    m = load_manifest(path)
    assert {s: i.n_areas for s, i in m.splits.items()} == {"train": 1, "val": 1, "test": 1}
    assert m.doc["builder"]["skipped"] == []


def test_xbd_image_in_two_formats_is_read_once(xbd_copy: Path, tmp_path: Path) -> None:
    from PIL import Image

    png = xbd_copy / "test/images/joplin-tornado_00000006_pre_disaster.png"
    pixels = np.asarray(Image.open(png).convert("RGB")).transpose(2, 0, 1)
    _xbd_tif(
        png.with_suffix(".tif"), pixels, "EPSG:26915", Affine(0.3, 0, 363000, 0, -0.3, 4104000)
    )
    path, _ = XbdBuilder(source=str(xbd_copy), cell_px=CELL, workers=1).build(
        tmp_path, progress=False
    )
    reasons = {s["scene"]: s["reason"] for s in load_manifest(path).doc["builder"]["skipped"]}
    assert (
        "repeats joplin-tornado_00000006_pre_disaster.png" in reasons["joplin-tornado_00000006_pre"]
    )
    assert "xbd-joplin-tornado_00000006" in load_manifest(path).areas("test")


# -- MM-GAG ----------------------------------------------------------------------------------------
def test_mmgag_patches_of_another_size_are_skipped(mmgag_copy: Path, tmp_path: Path) -> None:
    from PIL import Image

    folder = mmgag_copy / "sat_images_patches/IMG_2001.HEIC"
    Image.new("RGB", (40, 40), (90, 90, 90)).save(folder / "sat_2_7.jpg", quality=90)
    (folder / "._sat_0_0.jpg").write_bytes(b"\x00\x05\x16\x07")
    path, _ = MmgagBuilder(source=str(mmgag_copy), cell_px=32, workers=1).build(
        tmp_path, progress=False
    )
    m = load_manifest(path)
    (item,) = m.doc["builder"]["skipped"]
    assert item["scene"] == "IMG_2001"
    assert "sat_2_7.jpg is 40x40 px, not --cell-px 32 square" in item["reason"]
    assert set(m.areas("test")) == {"mmgag-IMG_1704", "mmgag-IMG_2002"}


def test_xbd_geotiff_areas_record_their_bands_and_pairs_must_cover_one_place(
    tmp_path: Path,
) -> None:
    """A GeoTIFF pair's area records each image's dtype, bands, band rule and stretch (as Masa
    areas do; they recorded none); a pair whose footprints barely overlap (pre in UTM, post in
    lon/lat a few hundred metres off) is a skip naming both and the overlap; one slightly off
    builds with a warning."""
    rng = np.random.default_rng(8)
    utm = Affine(0.3, 0, 363000.0, 0, -0.3, 4104000.0)  # Joplin, EPSG:26915
    src = tmp_path / "src" / "test" / "images"

    def pair(number: int, post_crs: str, post_t: Affine) -> None:
        for phase, crs, t in (("pre", "EPSG:26915", utm), ("post", post_crs, post_t)):
            pixels = rng.integers(20, 230, size=(3, 128, 128)).astype(np.uint8)
            _xbd_tif(src / f"joplin-tornado_{number:08d}_{phase}_disaster.tif", pixels, crs, t)

    pair(1, "EPSG:26915", utm)  # co-registered
    pair(2, "EPSG:4326", Affine(3e-6, 0, -94.5, 0, -3e-6, 37.08))  # elsewhere
    pair(3, "EPSG:26915", Affine(0.3, 0, 363000.0 + 1.5, 0, -0.3, 4104000.0))  # 5 px off
    path, _ = XbdBuilder(source=str(tmp_path / "src"), cell_px=CELL, workers=1).build(
        tmp_path / "out", progress=False
    )
    m = load_manifest(path)
    test = m.areas("test")
    source = test["xbd-joplin-tornado_00000001"].meta["source"]
    assert source["pre"]["dtype"] == "uint8" and source["pre"]["band_rule"] == "rgb tags"
    assert "rescale" in source["pre"] and source["post"]["bands"] == 3
    reasons = {s["scene"]: s["reason"] for s in m.doc["builder"]["skipped"]}
    assert "cover different ground" in reasons["joplin-tornado_00000002"]
    assert "EPSG:26915" in reasons["joplin-tornado_00000002"]
    assert "xbd-joplin-tornado_00000003" in test
    said = [w["warning"] for w in m.doc["builder"]["warnings"] if w["scene"] != "(all)"]
    assert any("not exactly co-registered" in w for w in said), said
