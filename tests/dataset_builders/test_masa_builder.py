"""The Masa builder on generated real-format GeoTIFFs (and the real samples when present)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import rasterio
import shapely
from dsb_support import no_partial, shared

import agl_bench.dataset_builders.base as base_module
import agl_bench.dataset_builders.masa as masa_module
from agl_bench.app.cli import main
from agl_bench.core.errors import AglError, DatasetNotFoundError
from agl_bench.data.areas import AreaStore
from agl_bench.data.manifest import load_manifest, verify_manifest
from agl_bench.dataset_builders._run import SceneJob
from agl_bench.dataset_builders.masa import MasaBuilder, detect_layout

CELL = 20  # fixture scenes are 100 x 100 px: 5 x 5 cells of 20 px


def build(source: Path, root: Path, **kw: object) -> Path:
    kw.setdefault("cell_px", CELL)
    path, _ = MasaBuilder(source=str(source), **kw).build(root, progress=False)  # type: ignore[arg-type]
    return path


def areas(path: Path) -> dict[str, dict]:
    out = {}
    for file in sorted((path / "areas").glob("*.jsonl")):
        for line in file.read_text().splitlines():
            record = json.loads(line)
            out[record["scene"]] = record
    return out


@pytest.fixture(scope="module")
def official_manifest(masa_data: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build(masa_data["official"], tmp_path_factory.mktemp("masa-built"))


def test_official_layout_builds_a_valid_manifest(official_manifest: Path) -> None:
    m = load_manifest(official_manifest)
    assert m.id == "masa-5x5-v3" and m.dataset == "masa"
    assert verify_manifest(official_manifest).ok
    counts = {s: i.n_areas for s, i in m.splits.items()}
    assert counts == {"train": 5, "val": 1, "test": 1}  # 70/15/15 of 7 scenes
    assert m.splits["test"].n_episodes == 25  # K = 5 per C, C in 4..8
    scenes = [a.scene for s in m.splits for a in m.areas(s).values()]
    assert len(scenes) == len(set(scenes)) == 7  # never one scene in two splits
    assert set(m.doc["sources"]) == {f"{s}/{k}" for s in scenes for k in ("sat", "map")}


def test_cells_have_footprints_and_building_fractions(
    official_manifest: Path, masa_data: dict[str, Path]
) -> None:
    record = areas(official_manifest)["10000011_15"]
    meta = record["meta"]
    assert meta["crs"] == "EPSG:26986"
    assert len(meta["cells"]) == 25
    first = meta["cells"][0]
    poly = shapely.from_wkt(first["footprint"])
    assert poly.area == pytest.approx(CELL * CELL)  # 1 m/px
    lon, lat = shapely.from_wkt(first["footprint_lonlat"]).centroid.coords[0]
    assert -73.6 < lon < -69.8 and 41.2 < lat < 42.9  # Massachusetts
    with rasterio.open(masa_data["official"] / "train/map/10000011_15.tif") as src:
        mask = src.read(1) > 127
        x0, y0 = src.transform.c, src.transform.f
    assert poly.bounds == pytest.approx((x0, y0 - CELL, x0 + CELL, y0))
    for k, cell in enumerate(meta["cells"]):
        r, c = divmod(k, 5)
        block = mask[r * CELL : (r + 1) * CELL, c * CELL : (c + 1) * CELL]
        assert cell["building_fraction"] == pytest.approx(block.mean(), abs=1e-6)
    assert meta["building_fraction"] == pytest.approx(mask.mean(), abs=1e-6)


def test_environment_runs_the_manifest_unchanged(official_manifest: Path, tmp_path: Path) -> None:
    env = gym.make("agl_bench/AGL-v0", manifest=str(official_manifest), split="test")
    obs, info = env.reset(seed=0)
    assert obs["patch"].shape == (CELL, CELL, 3) and info["action_mask"].any()
    out = tmp_path / "r.json"
    argv = ["run", "--agent", "random", "--manifest", str(official_manifest), "--trials", "1"]
    assert main([*argv, "--out", str(out), "--quiet"]) == 0
    assert (
        json.loads(out.read_text())["dataset"]["manifest_sha256"]
        == load_manifest(official_manifest).sha256
    )


def test_mirror_layout_gives_the_same_manifest(
    official_manifest: Path, masa_data: dict[str, Path], tmp_path: Path
) -> None:
    assert detect_layout(masa_data["mirror"]).name == "mirror"
    assert detect_layout(masa_data["official"]).name == "official"
    path = build(masa_data["mirror"], tmp_path / "a")
    assert load_manifest(path).sha256 == load_manifest(official_manifest).sha256
    inner = build(masa_data["mirror"] / "tiff", tmp_path / "b")  # --source pointing at tiff/
    assert load_manifest(inner).sha256 == load_manifest(official_manifest).sha256


def test_official_split_policy(masa_data: dict[str, Path], tmp_path: Path) -> None:
    m = load_manifest(build(masa_data["official"], tmp_path, split_policy="official"))
    assert {s: i.n_areas for s, i in m.splits.items()} == {"train": 4, "val": 1, "test": 2}
    assert {a.scene for a in m.areas("val").values()} == {"10000015_15"}


def test_paper_split_is_seeded(masa_data: dict[str, Path], tmp_path: Path) -> None:
    def split_of(seed: int, name: str) -> dict[str, str]:
        recs = areas(build(masa_data["official"], tmp_path / name, split_seed=seed))
        return {scene: r["split"] for scene, r in recs.items()}

    assert split_of(0, "a") == split_of(0, "b")
    assert any(split_of(s, f"s{s}") != split_of(0, "a") for s in (1, 2, 3))


def test_deterministic_across_workers(
    official_manifest: Path, masa_data: dict[str, Path], tmp_path: Path
) -> None:
    path = build(masa_data["official"], tmp_path, workers=2)
    assert load_manifest(path).sha256 == load_manifest(official_manifest).sha256
    for rel, digest in load_manifest(official_manifest).doc["files"].items():
        assert load_manifest(path).doc["files"][rel] == digest
    assert not (tmp_path / ".build-cache").exists() or not any(
        (tmp_path / ".build-cache").iterdir()
    )


def test_uint16_and_band_rules(official_manifest: Path) -> None:
    recs = areas(official_manifest)
    wide = recs["10000016_15"]["meta"]["source"]
    assert wide["dtype"] == "uint16" and wide["bands"] == 4 and wide["used_bands"] == [1, 2, 3]
    assert wide["rescale"]["rule"].startswith("per-band linear stretch p2..p98")
    assert all(
        lo < hi for lo, hi in zip(wide["rescale"]["low"], wide["rescale"]["high"], strict=True)
    )
    grey = recs["10000017_15"]["meta"]["source"]
    assert grey["bands"] == 1 and grey["used_bands"] == [1, 1, 1] and grey["rescale"] is None
    m = load_manifest(official_manifest)
    store = AreaStore(m)
    wide_cells = store.cells("masa-10000016_15")
    assert wide_cells.min() <= 5 and wide_cells.max() >= 250  # stretched to the full range
    grey_cells = store.cells("masa-10000017_15").astype(int)
    assert np.abs(grey_cells[..., 0] - grey_cells[..., 1]).max() <= 3  # grey (JPEG noise only)


def test_crop_and_resize_policies(masa_data: dict[str, Path], tmp_path: Path) -> None:
    src = masa_data["official"] / "valid/sat/10000015_15.tiff"  # 110 x 120 px
    with rasterio.open(src) as ds:
        x0, y0 = ds.transform.c, ds.transform.f
    crop = areas(build(masa_data["official"], tmp_path / "c"))["10000015_15"]["meta"]
    assert crop["fit"] == {
        "policy": "crop",
        "source_px": [120, 110],
        "resized_px": [120, 110],
        "window": [10, 5, 100, 100],
    }
    assert crop["transform"][2] == pytest.approx(x0 + 5) and crop["transform"][5] == pytest.approx(
        y0 - 10
    )
    resized = areas(build(masa_data["official"], tmp_path / "r", size_policy="resize"))
    fit = resized["10000015_15"]["meta"]["fit"]
    assert fit["policy"] == "resize" and fit["resized_px"] == [109, 100]
    assert fit["window"] == [4, 0, 100, 100]
    assert resized["10000015_15"]["meta"]["transform"][0] == pytest.approx(1.1)


def test_nodata_policy(masa_data: dict[str, Path], tmp_path: Path) -> None:
    kept = areas(build(masa_data["official"], tmp_path / "k"))["10000013_15"]["meta"]
    assert kept["nodata_fraction"] == pytest.approx(0.3)
    assert [c["nodata_fraction"] for c in kept["cells"][:5]] == [1.0] * 5
    path = build(masa_data["official"], tmp_path / "s", max_nodata=0.2)
    doc = load_manifest(path).doc
    assert "10000013_15" not in areas(path)
    (item,) = doc["builder"]["skipped"]
    assert item["scene"] == "10000013_15" and "no-data" in item["reason"]
    assert "max_nodata" in doc["builder"]["params"]


def test_grid_larger_than_the_image_fails_without_a_manifest(
    masa_data: dict[str, Path], tmp_path: Path
) -> None:
    with pytest.raises(AglError, match=r"no scene could be built.*too small for a 10x10 grid"):
        build(masa_data["official"], tmp_path, grid=10)
    assert not (tmp_path / "masa-10x10-v3").exists()
    no_partial(tmp_path)


def test_bad_files_are_reported_skips(masa_copy: Path, tmp_path: Path) -> None:
    truncated = masa_copy / "train/sat/10000011_15.tiff"
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    (masa_copy / "train/sat/10000012_15.tiff").write_text("this is not an image\n")
    (masa_copy / "train/map/10000014_15.tif").unlink()
    path = build(masa_copy, tmp_path / "out")
    reasons = {s["scene"]: s["reason"] for s in load_manifest(path).doc["builder"]["skipped"]}
    assert "pixels cannot be read" in reasons["10000011_15"]
    assert "not a readable raster image" in reasons["10000012_15"]
    assert "no building map" in reasons["10000014_15"] and "--ignore-maps" in reasons["10000014_15"]
    assert set(areas(path)) == {"10000013_15", "10000015_15", "10000016_15", "10000017_15"}
    assert verify_manifest(path).ok
    for reason in reasons.values():
        assert str(tmp_path) not in reason  # no machine path in the manifest


def test_strict_fails_and_leaves_nothing(masa_copy: Path, tmp_path: Path) -> None:
    (masa_copy / "train/sat/10000012_15.tiff").write_text("this is not an image\n")
    with pytest.raises(AglError, match="--strict"):
        build(masa_copy, tmp_path, strict=True)
    assert not (tmp_path / "masa-5x5-v3").exists()
    no_partial(tmp_path)


def test_ignore_maps(masa_copy: Path, tmp_path: Path) -> None:
    (masa_copy / "train/map/10000014_15.tif").unlink()
    path = build(masa_copy, tmp_path, ignore_maps=True)
    recs = areas(path)
    assert len(recs) == 7
    assert all(c["building_fraction"] is None for r in recs.values() for c in r["meta"]["cells"])


def test_resume_ends_at_the_same_hash(
    official_manifest: Path, masa_data: dict[str, Path], tmp_path: Path, monkeypatch
) -> None:
    real = base_module.run_job
    calls: list[str] = []

    def interrupted(job: SceneJob) -> object:
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(job.scene.scene)
        return real(job)

    monkeypatch.setattr(base_module, "run_job", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build(masa_data["official"], tmp_path, workers=1)
    assert not (tmp_path / "masa-5x5-v3").exists()
    no_partial(tmp_path)
    cached = list((tmp_path / ".build-cache" / "masa-5x5-v3").glob("*.json"))
    assert len(cached) == 3

    derived: list[str] = []

    def counting(job: SceneJob, blobs: dict[str, bytes]) -> object:
        derived.append(job.scene.scene)
        return masa_module.derive_scene(job, blobs)

    monkeypatch.setattr(base_module, "run_job", real)
    monkeypatch.setattr(MasaBuilder, "derive", staticmethod(counting))
    path = build(masa_data["official"], tmp_path, workers=1)
    assert len(derived) == 4  # the three finished scenes came from the cache
    assert load_manifest(path).sha256 == load_manifest(official_manifest).sha256
    assert not (tmp_path / ".build-cache" / "masa-5x5-v3").exists()


def test_layout_errors(tmp_path: Path) -> None:
    with pytest.raises(DatasetNotFoundError, match="agl-bench download masa"):
        MasaBuilder(source=str(tmp_path / "nowhere")).build(tmp_path, progress=False)
    (tmp_path / "junk" / "images").mkdir(parents=True)
    with pytest.raises(DatasetNotFoundError, match=r"neither Masa layout.*tiff/\{train"):
        MasaBuilder(source=str(tmp_path / "junk")).build(tmp_path, progress=False)


def test_paper_size_scene_is_one_area_of_300px_cells(tmp_path: Path) -> None:
    from dsb_support import load_generator

    src = load_generator("masa").paper_scene(tmp_path / "src")
    path = build(src, tmp_path / "out", cell_px=300, split_policy="official")
    (area,) = load_manifest(path).areas("test").values()
    assert area.cells == (5, 5) and area.cell_px == (300, 300)
    assert area.meta["fit"]["window"] == [0, 0, 1500, 1500]
    assert AreaStore(load_manifest(path)).cells(area.area_id).shape == (5, 5, 300, 300, 3)


def test_cli_build(masa_data: dict[str, Path], tmp_path: Path, capsys) -> None:
    argv = ["build", "masa", "--source", str(masa_data["official"]), "--cell-px", str(CELL)]
    assert main([*argv, "--out", str(tmp_path), "--quiet"]) == 0
    assert "masa-5x5-v3: built" in capsys.readouterr().out
    assert main(["build", "masa", "--source", str(tmp_path / "none"), "--out", str(tmp_path)]) == 1
    assert "agl-bench download masa" in capsys.readouterr().err


def test_real_scene_sample(tmp_path: Path) -> None:
    scene = shared("masa/22978945_15.tif")
    clip = shared("masa/22978945_15_uint8_clipped.tif")
    src = tmp_path / "src"
    (src / "test/sat").mkdir(parents=True)
    (src / "train/sat").mkdir(parents=True)
    (src / "test/sat/22978945_15.tiff").write_bytes(scene.read_bytes())
    (src / "train/sat/22978945_15_clip.tiff").write_bytes(clip.read_bytes())
    with pytest.raises(AglError, match="too small"):  # 1182 x 901 cannot hold 1500 x 1500
        build(src, tmp_path / "crop", cell_px=300, split_policy="official")
    path = build(
        src, tmp_path / "resize", cell_px=300, size_policy="resize", split_policy="official"
    )
    m = load_manifest(path)
    (area,) = m.areas("test").values()
    assert area.meta["crs"] == "EPSG:26986"
    assert area.meta["fit"]["resized_px"] == [1500, 1968]
    lon, lat = shapely.from_wkt(area.meta["footprint_lonlat"]).centroid.coords[0]
    assert lon == pytest.approx(-71.14, abs=0.02) and lat == pytest.approx(42.30, abs=0.02)
    (skipped,) = m.doc["builder"]["skipped"]
    assert skipped["scene"] == "22978945_15_clip" and "too small" in skipped["reason"]


def test_real_png_building_map() -> None:
    from agl_bench.dataset_builders._geo import read_mask

    mask, encoding = read_mask(shared("masa/map_png/22829035_15.png").read_bytes(), "map.png")
    assert mask.shape == (1500, 1500) and 0.0 < mask.mean() < 1.0 and encoding == "0/255"


def test_the_default_workers_follow_the_build_size(
    masa_data: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A small build runs in this process by default (a pool's start-up costs more than it
    saves below POOL_MIN_SCENES scenes, as benchmarks/bench_build.py measured); ``--workers``
    given is kept; the manifest is the same either way."""
    seen: list[int] = []
    real = base_module.stream_results

    def spy(fn, jobs, workers):  # type: ignore[no-untyped-def]
        seen.append(workers)
        return real(fn, jobs, workers)

    monkeypatch.setattr(base_module, "stream_results", spy)
    default = build(masa_data["official"], tmp_path / "a")
    given = build(masa_data["official"], tmp_path / "b", workers=2)
    assert seen == [1, 2]
    assert load_manifest(default).sha256 == load_manifest(given).sha256
    assert base_module.auto_workers(base_module.POOL_MIN_SCENES - 1) == 1
    assert base_module.auto_workers(base_module.POOL_MIN_SCENES) == base_module.default_workers()
