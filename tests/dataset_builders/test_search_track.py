"""``--track search`` on the real builders (Masa, xBD, MM-GAG), on generated real-format fixtures
and on the shared real samples when present."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from dsb_support import no_partial, shared, shared_xbd

from agl_bench.app.cli import main
from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid
from agl_bench.core.tracks import SEARCH
from agl_bench.data.areas import AreaStore
from agl_bench.data.episodes import pair_counts
from agl_bench.data.manifest import Manifest, load_manifest, verify_manifest
from agl_bench.dataset_builders.base import SEARCH_K_REAL
from agl_bench.dataset_builders.masa import MasaBuilder
from agl_bench.dataset_builders.mmgag import MmgagBuilder
from agl_bench.dataset_builders.xbd import XbdBuilder

ALL_DISTANCES = list(range(1, 15))


def check_search_manifest(m: Manifest) -> None:
    """What every search-track manifest holds: the track, its distances, K = 25 uniform-pair
    episodes per evaluation area, each ordered pair at most once per split (balanced)."""
    assert m.track == SEARCH and m.doc["protocol"]["track"] == {"name": "search", "version": 1}
    assert m.grid == Grid.square(8) and m.doc["protocol"]["distances"] == ALL_DISTANCES
    assert m.doc["protocol"]["k"] == SEARCH_K_REAL == 25
    assert m.doc["builder"]["params"]["track"] == "search"
    for split, info in m.splits.items():
        if split == "train":
            continue
        episodes = m.episodes(split)
        assert len(episodes) == SEARCH_K_REAL * info.n_areas
        for e in episodes:
            assert e.start != e.goal and e.distance == Grid.manhattan(e.start, e.goal)
        _pairs, _fewest, most = pair_counts(episodes, m.grid)[None]
        assert most == 1  # fewer slots than the 4,032 pairs: each pair at most once


def test_defaults_follow_the_track() -> None:
    masa = MasaBuilder(source="x", track="search")
    assert (masa.grid, masa.cell_px, masa.k) == (8, 187, 25)  # 8 x 187 of a 1500 px scene
    xbd = XbdBuilder(source="x", track="search")
    assert (xbd.grid, xbd.cell_px, xbd.k) == (8, 128, 25)  # 8 x 128 = 1024 px
    mmgag = MmgagBuilder(source="x", track="search")
    assert (mmgag.grid, mmgag.cell_px, mmgag.fixed_window()) == (8, 256, (1, 1))
    assert mmgag.manifest_modalities() == ("aerial",)
    # The paper track's defaults are those of before tracks: the same params, so the same hash.
    paper = MasaBuilder(source="x")
    assert (paper.grid, paper.cell_px, paper.k) == (5, 300, 5)
    assert "track" not in paper.params() and paper.params()["grid"] == 5
    assert MmgagBuilder(source="x").grid == 5
    assert MasaBuilder(source="x", track="search", grid=6, cell_px=250).cell_px == 250


def test_masa_search_build_from_the_official_layout(
    masa_data: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["build", "masa", "--source", str(masa_data["official"]), "--track", "search"]
    assert main([*argv, "--cell-px", "12", "--out", str(tmp_path), "--quiet"]) == 0
    assert "masa-search-8x8-v3: built" in capsys.readouterr().out
    path = tmp_path / "masa-search-8x8-v3"
    assert verify_manifest(path).ok
    m = load_manifest(path)
    check_search_manifest(m)
    assert {s: i.n_areas for s, i in m.splits.items()} == {"train": 5, "val": 1, "test": 1}
    store = AreaStore(m)
    area_id = next(iter(m.areas("test")))
    assert store.cells(area_id).shape == (8, 8, 12, 12, 3)
    assert len(m.areas("test")[area_id].meta["cells"]) == 64  # footprints per cell
    # The mirror layout builds the same episodes.
    path2, _ = MasaBuilder(source=str(masa_data["mirror"]), track="search", cell_px=12).build(
        tmp_path / "mirror", progress=False
    )
    assert load_manifest(path2).episodes("test") == m.episodes("test")


def test_xbd_and_mmgag_search_builds(
    xbd_data: Path, mmgag_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["build", "xbd", "--source", str(xbd_data), "--track", "search", "--cell-px", "12"]
    assert main([*argv, "--out", str(tmp_path), "--quiet"]) == 0
    m = load_manifest(tmp_path / "xbd_disaster-search-8x8-v2")
    check_search_manifest(m)
    area = next(iter(m.areas("test").values()))
    assert area.goal_image is not None  # goals stay pre-disaster
    argv = ["build", "mmgag", "--source", str(mmgag_data), "--track", "search"]
    assert main([*argv, "--cell-px", "32", "--out", str(tmp_path), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "split is empty" not in err  # evaluation-only: no train/val split is expected
    m = load_manifest(tmp_path / "mmgag-search-8x8-v2")
    check_search_manifest(m)
    assert m.modalities == ("aerial",) and list(m.splits) == ["test"]
    assert all(e.window == (1, 1) and e.ground is None and not e.text for e in m.episodes("test"))
    assert "aerial only" in m.doc["builder"]["policies"]["window"]
    # Ground and text goals are refused on it, naming what the manifest holds.
    out = tmp_path / "r.json"
    run = ["run", "--agent", "random", "--manifest", str(tmp_path / "mmgag-search-8x8-v2")]
    assert main([*run, "--modality", "text", "--out", str(out)]) != 0
    assert "text" in capsys.readouterr().err and not out.exists()


def test_run_prints_the_exact_blind_reference(
    masa_data: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = MasaBuilder(source=str(masa_data["official"]), track="search", cell_px=12).build(
        tmp_path, progress=False
    )
    out = tmp_path / "random.json"
    argv = ["run", "--agent", "random", "--manifest", str(path), "--trials", "2"]
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "track search v1" in text and "B=14" in text and "0.2222" in text
    doc = json.loads(out.read_text())
    assert doc["reference"]["blind_sr_pooled"] == pytest.approx(14 / 63, abs=1e-6)
    assert doc["reference"]["blind_exact"] is True
    assert doc["protocol"]["budget"] == 14


def test_search_track_refuses_what_cannot_work(mmgag_data: Path, tmp_path: Path) -> None:
    with pytest.raises(AglError, match="--grid 12 is larger than the 11x11"):
        MmgagBuilder(source=str(mmgag_data), track="search", grid=12, cell_px=32).build(
            tmp_path, progress=False
        )
    with pytest.raises(AglError, match="--track must be one of"):
        MasaBuilder(source="x", track="serch").check()
    no_partial(tmp_path)


def test_real_samples_on_the_search_track(tmp_path: Path) -> None:
    """The real xBD pair (1024 px) cuts into 8 x 128 px cells untouched; the real Masa crop
    (1182 x 901) is too small for 8 x 187 and says so, and builds at a cell size that fits."""
    names = (
        "hurricane-matthew_00000351_pre_disaster.png",
        "hurricane-matthew_00000351_post_disaster.png",
    )
    source = shared_xbd(tmp_path / "xbd", names)
    path, _ = XbdBuilder(source=str(source), track="search").build(tmp_path / "out", progress=False)
    m = load_manifest(path)
    check_search_manifest(m)
    (area,) = m.areas("test").values()
    assert area.cell_px == (128, 128) and area.meta["fit"]["resized_px"] == [1024, 1024]

    sat = tmp_path / "masa/test/sat"
    sat.mkdir(parents=True)
    (sat / "22978945_15.tiff").write_bytes(shared("masa/22978945_15.tif").read_bytes())
    source = str(tmp_path / "masa")
    with pytest.raises(AglError, match="too small"):
        MasaBuilder(source=source, track="search", split_policy="official").build(
            tmp_path / "m1", progress=False
        )
    path, _ = MasaBuilder(
        source=source, track="search", split_policy="official", cell_px=112
    ).build(tmp_path / "m2", progress=False)
    m = load_manifest(path)
    check_search_manifest(m)
    assert AreaStore(m).cells(next(iter(m.areas("test")))).shape == (8, 8, 112, 112, 3)
