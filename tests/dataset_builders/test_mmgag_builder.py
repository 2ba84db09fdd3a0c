"""The MM-GAG builder on a generated copy of the public release layout."""

from __future__ import annotations

import csv
import json
from collections import Counter
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from dsb_support import no_partial, shared

from agl_bench.app.cli import main
from agl_bench.core.errors import AglError, DatasetFormatError, DatasetNotFoundError
from agl_bench.data.areas import AreaStore, read_image
from agl_bench.data.manifest import load_manifest, verify_manifest
from agl_bench.dataset_builders.mmgag import MmgagBuilder, window_for_goal

CELL = 32  # fixture patches are 32 x 32 px


def build(source: Path | str, root: Path, **kw: object) -> Path:
    kw.setdefault("cell_px", CELL)
    path, _ = MmgagBuilder(source=str(source), **kw).build(root, progress=False)  # type: ignore[arg-type]
    return path


@pytest.fixture(scope="module")
def manifest_path(mmgag_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build(mmgag_data, tmp_path_factory.mktemp("mmgag-built"))


def test_manifest_has_all_three_modalities(manifest_path: Path) -> None:
    m = load_manifest(manifest_path)
    assert verify_manifest(manifest_path).ok
    assert m.id == "mmgag-5x5-v2" and m.modalities == ("aerial", "ground", "text")
    assert list(m.splits) == ["test"]
    areas = m.areas("test")
    assert len(areas) == 3
    for area in areas.values():
        assert area.cells == (11, 11) and len(area.patches or ()) == 121


def test_k_episodes_per_distance(manifest_path: Path) -> None:
    m = load_manifest(manifest_path)
    per_c = Counter(e.distance for e in m.episodes("test"))
    assert per_c == {c: 5 * 3 for c in (4, 5, 6, 7, 8)}  # 73 areas would give 365 per C


def test_window_puts_the_centre_on_the_goal(manifest_path: Path) -> None:
    m = load_manifest(manifest_path)
    for ep in m.episodes("test"):
        assert (ep.goal[0] + ep.window[0], ep.goal[1] + ep.window[1]) == (5, 5)
        assert 0 <= ep.window[0] <= 6 and 0 <= ep.window[1] <= 6
        assert ep.ground == f"ground/{ep.area_id}.jpg" and ep.text
    assert window_for_goal((0, 0), 5) == (5, 5) and window_for_goal((4, 4), 5) == (1, 1)


def test_a_balanced_design_keeps_the_window_on_the_goal(mmgag_data: Path, tmp_path: Path) -> None:
    """A real builder's balanced design (every pair at each C as equally often as the split's
    slots allow) still gets the dataset's own decoration: the window around the goal."""
    path = build(mmgag_data, tmp_path, design="balanced", version=2)
    m = load_manifest(path)
    assert m.design == "balanced" and verify_manifest(path).ok
    episodes = m.episodes("test")
    assert Counter(e.distance for e in episodes) == {c: 5 * 3 for c in (4, 5, 6, 7, 8)}
    for ep in episodes:
        assert (ep.goal[0] + ep.window[0], ep.goal[1] + ep.window[1]) == (5, 5)
        assert ep.ground == f"ground/{ep.area_id}.jpg" and ep.text
    for c in (7, 8):  # 15 slots: 16 pairs at C = 7 appear at most once, 4 at C = 8 three or four
        at_c = Counter((e.start, e.goal) for e in episodes if e.distance == c)
        assert max(at_c.values()) - min(at_c.values()) <= 1


@pytest.mark.parametrize("modality", ["aerial", "ground", "text"])
def test_environment_serves_each_modality(manifest_path: Path, modality: str) -> None:
    m = load_manifest(manifest_path)
    env = gym.make("agl_bench/AGL-v0", manifest=str(manifest_path), split="test", modality=modality)
    obs, _ = env.reset(options={"episode_index": 3})
    ep = env.unwrapped.task
    area = m.areas("test")[ep.area_id]
    if modality == "aerial":
        assert np.array_equal(obs["goal"], read_image(m, area.patches[5 * 11 + 5]))
    elif modality == "ground":
        assert obs["goal"].shape == (CELL, CELL, 3)
    else:
        assert obs["goal"] == area.meta["caption"]
    r, c = ep.start
    cells = AreaStore(m).cells(ep.area_id)
    assert np.array_equal(obs["patch"], cells[r + ep.window[0], c + ep.window[1]])


def test_real_caption_is_carried(manifest_path: Path) -> None:
    record = json.loads(shared("mmgag/IMG_1704_caption.json").read_text())
    area = load_manifest(manifest_path).areas("test")["mmgag-IMG_1704"]
    assert area.meta["caption"] == record["caption"]
    assert area.meta["lat"] == pytest.approx(record["lat"]) and area.meta["sat_folder"] == (
        "sat_images_patches/IMG_1704.HEIC"
    )


def test_missing_patches_are_a_reported_skip(mmgag_copy: Path, tmp_path: Path) -> None:
    (mmgag_copy / "sat_images_patches/IMG_2001.HEIC/sat_3_4.jpg").unlink()
    (mmgag_copy / "sat_images_patches/IMG_2002.jpg/sat_0_0.jpg").write_bytes(b"\xff\xd8 broken")
    m = load_manifest(build(mmgag_copy, tmp_path))
    reasons = {s["scene"]: s["reason"] for s in m.doc["builder"]["skipped"]}
    assert "lacks 1 of 121 patches (sat_3_4.jpg)" in reasons["IMG_2001"]
    assert "cannot be decoded" in reasons["IMG_2002"]
    assert list(m.areas("test")) == ["mmgag-IMG_1704"]


def test_caption_csv_without_caption_column(mmgag_copy: Path, tmp_path: Path) -> None:
    path = mmgag_copy / "coords_captions.csv"
    rows = list(csv.reader(path.open()))
    with path.open("w", newline="") as handle:
        csv.writer(handle).writerows([r[:3] for r in rows])
    with pytest.raises(
        DatasetFormatError, match=r"no caption column.*filename, lat, lon.*'Caption'"
    ):
        build(mmgag_copy, tmp_path)
    assert not (tmp_path / "mmgag-5x5-v2").exists()
    no_partial(tmp_path)


def test_photo_without_caption_row(mmgag_copy: Path, tmp_path: Path) -> None:
    path = mmgag_copy / "coords_captions.csv"
    rows = list(csv.reader(path.open()))
    with path.open("w", newline="") as handle:
        csv.writer(handle).writerows(rows[:-1])
    m = load_manifest(build(mmgag_copy, tmp_path))
    (item,) = m.doc["builder"]["skipped"]
    assert item["scene"] == "IMG_2002" and "no caption" in item["reason"]


def test_layout_and_hub_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetNotFoundError, match="sat_images_patches"):
        build(tmp_path / "empty", tmp_path)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hf" / "hub"))
    with pytest.raises(DatasetNotFoundError, match=r"offline mode is on.*agl-bench download mmgag"):
        build("Gomaa-Geo/MM-GAG", tmp_path)
    with pytest.raises(AglError, match="does not fit"):
        build(tmp_path / "empty", tmp_path, grid=7)


def test_cli(mmgag_data: Path, tmp_path: Path, capsys) -> None:
    argv = ["build", "mmgag", "--source", str(mmgag_data), "--cell-px", str(CELL), "--quiet"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    assert "mmgag-5x5-v2: built" in capsys.readouterr().out
