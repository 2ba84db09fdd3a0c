"""Tests for the procedurally generated synthetic world."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import pearsonr, spearmanr

from agl_bench.worlds.synthetic import SyntheticArea, generate_area

N_AREAS = 50
GRID, CELL_PX = 5, 32


@pytest.fixture(scope="module")
def areas() -> list[SyntheticArea]:
    """A sample of small areas shared by the statistical tests."""
    return [generate_area(seed, grid=GRID, cell_px=CELL_PX) for seed in range(N_AREAS)]


def _cells(area: SyntheticArea) -> np.ndarray:
    """(grid, grid, cell_px, cell_px, 3) float view of the image cut into cells."""
    g, c = area.area_semantics["grid"], area.area_semantics["cell_px"]
    img = area.image.astype(np.float64) / 255.0
    return img.reshape(g, c, g, c, 3).transpose(0, 2, 1, 3, 4)


def test_same_inputs_give_identical_outputs() -> None:
    a, b = generate_area(7), generate_area(7)
    assert a.image.tobytes() == b.image.tobytes()
    assert a.cell_text == b.cell_text
    assert json.dumps(a.cell_semantics) == json.dumps(b.cell_semantics)
    assert json.dumps(a.area_semantics) == json.dumps(b.area_semantics)


def test_different_seeds_differ() -> None:
    a, b = generate_area(1), generate_area(2)
    assert not np.array_equal(a.image, b.image)
    assert a.cell_text != b.cell_text


@pytest.mark.parametrize(("grid", "cell_px"), [(5, 64), (2, 16), (3, 48), (4, 17)])
def test_shapes_and_dtype(grid: int, cell_px: int) -> None:
    area = generate_area(3, grid=grid, cell_px=cell_px)
    assert area.image.shape == (grid * cell_px, grid * cell_px, 3)
    assert area.image.dtype == np.uint8
    assert len(area.cell_text) == len(area.cell_semantics) == grid * grid
    for k, sem in enumerate(area.cell_semantics):
        assert (sem["row"], sem["col"]) == divmod(k, grid)
    assert area.area_semantics["grid"] == grid
    assert area.area_semantics["cell_px"] == cell_px


def test_ten_by_ten_area() -> None:
    area = generate_area(11, grid=10, cell_px=64)
    assert area.image.shape == (640, 640, 3)
    assert len(area.cell_text) == 100
    assert len(set(area.cell_text)) >= 60
    assert area.image.std() > 10  # textured, not flat


def test_layout_does_not_depend_on_resolution() -> None:
    lo, hi = generate_area(5, cell_px=32), generate_area(5, cell_px=96)
    for key in ("town_centre", "coast", "river", "roads", "lakes", "season", "water_mode"):
        assert lo.area_semantics[key] == hi.area_semantics[key]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"grid": 1}, r"grid must be >= 2, got 1"),
        ({"grid": -3}, r"grid must be >= 2, got -3"),
        ({"cell_px": 15}, r"cell_px must be between 16 and 512 \(inclusive\), got 15"),
        ({"cell_px": 513}, r"cell_px must be between 16 and 512 \(inclusive\), got 513"),
        ({"seed": -1}, r"seed must be a non-negative integer, got -1"),
    ],
)
def test_invalid_arguments_raise_value_error(kwargs: dict[str, int], message: str) -> None:
    args = {"seed": 0, "grid": 5, "cell_px": 32, **kwargs}
    with pytest.raises(ValueError, match=message):
        generate_area(**args)


@pytest.mark.parametrize("kwargs", [{"grid": 2.5}, {"cell_px": "64"}, {"seed": True}])
def test_non_integer_arguments_raise_type_error(kwargs: dict[str, object]) -> None:
    args: dict[str, object] = {"seed": 0, "grid": 5, "cell_px": 32, **kwargs}
    with pytest.raises(TypeError, match="must be an integer"):
        generate_area(**args)  # type: ignore[arg-type]


def test_numpy_integers_are_accepted() -> None:
    area = generate_area(np.int64(4), grid=np.int32(3), cell_px=np.uint16(16))  # type: ignore[arg-type]
    assert area.image.shape == (48, 48, 3)
    assert area.area_semantics["seed"] == 4


def test_texts_are_sentences_and_mostly_distinct(areas: list[SyntheticArea]) -> None:
    for area in areas:
        for text in area.cell_text:
            assert text and text[0].isupper() and text.endswith(".")
            assert text.count(". ") <= 1  # one or two sentences
        assert len(set(area.cell_text)) >= 0.6 * len(area.cell_text)


def test_semantics_are_json_serialisable(areas: list[SyntheticArea]) -> None:
    for area in areas[:10]:
        json.dumps(area.area_semantics)
        for sem in area.cell_semantics:
            json.dumps(sem)
            assert sum(sem["land_use"].values()) == pytest.approx(1.0, abs=0.01)
            assert all(round(v, 3) == v for v in sem["land_use"].values())


def test_every_area_has_landmarks(areas: list[SyntheticArea]) -> None:
    for area in areas:
        kinds = {lm["kind"] for lm in area.area_semantics["landmarks"]}
        assert "market square" in kinds
        assert len(kinds) >= 4


def test_spatial_structure_is_larger_than_a_cell(areas: list[SyntheticArea]) -> None:
    """Mean colours of neighbouring cells are more alike than those of distant cells."""
    near, far = [], []
    for area in areas:
        lum = _cells(area).mean(axis=(2, 3, 4))
        lum -= lum.mean()
        g = lum.shape[0]
        for r in range(g):
            for c in range(g):
                if c + 1 < g:
                    near.append((lum[r, c], lum[r, c + 1]))
                if r + 1 < g:
                    near.append((lum[r, c], lum[r + 1, c]))
                for r2 in range(g):
                    for c2 in range(g):
                        if (r, c) < (r2, c2) and max(abs(r - r2), abs(c - c2)) >= 3:
                            far.append((lum[r, c], lum[r2, c2]))
    near_corr = pearsonr(*np.array(near).T)[0]
    far_corr = pearsonr(*np.array(far).T)[0]
    assert near_corr > 0.25
    assert near_corr > far_corr + 0.3


def test_building_fraction_tells_distance_to_town(areas: list[SyntheticArea]) -> None:
    """Directional cue: what a patch shows is correlated with the distance to the centre."""
    fractions, grey, dist = [], [], []
    for area in areas:
        cells = _cells(area)
        saturation = cells.max(axis=-1) - cells.min(axis=-1)
        grey_frac = (saturation < 0.12).mean(axis=(2, 3)).ravel()  # roofs, paving, roads
        for k, sem in enumerate(area.cell_semantics):
            fractions.append(sem["building_fraction"])
            grey.append(grey_frac[k])
            dist.append(sem["distance_to_town_centre"])
    assert spearmanr(fractions, dist)[0] < -0.6
    assert spearmanr(grey, dist)[0] < -0.5


def test_patch_shows_which_way_the_town_lies(areas: list[SyntheticArea]) -> None:
    """Within a patch, built-up (grey) pixels concentrate on the side facing the town."""
    loc = (np.arange(CELL_PX) + 0.5) / CELL_PX - 0.5
    hits = []
    for area in areas:
        cells = _cells(area)
        grey = (cells.max(axis=-1) - cells.min(axis=-1)) < 0.12
        tx, ty = area.area_semantics["town_centre"]["x"], area.area_semantics["town_centre"]["y"]
        for r in range(GRID):
            for c in range(GRID):
                patch = grey[r, c]
                dx, dy = tx - (c + 0.5), ty - (r + 0.5)
                if np.hypot(dx, dy) < 0.8 or not 0.03 < patch.mean() < 0.9:
                    continue
                gx = (patch * loc[None, :]).sum() / patch.sum()
                gy = (patch * loc[:, None]).sum() / patch.sum()
                hits.append(gx * dx + gy * dy > 0)
    assert len(hits) > 200
    assert np.mean(hits) > 0.7


def test_every_landmark_kind_can_be_described() -> None:
    from agl_bench.worlds import _render, _text

    assert set(_render.LANDMARK_KINDS) == set(_text._LANDMARK_NAMES)


def test_cells_within_an_area_look_different(areas: list[SyntheticArea]) -> None:
    """Goals are identifiable: few pairs of cells in an area have near-identical colours."""
    for area in areas[:20]:
        cells = _cells(area)
        feats = np.concatenate([cells.mean(axis=(2, 3)), cells.std(axis=(2, 3))], axis=-1)
        feats = feats.reshape(-1, 6)
        d = np.abs(feats[:, None, :] - feats[None, :, :]).max(axis=-1)
        iu = np.triu_indices(len(feats), k=1)
        assert np.mean(d[iu] < 0.01) < 0.1
