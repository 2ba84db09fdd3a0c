"""Procedurally generated "synthetic world" search areas.

A search area is one square, north-up, top-down RGB image cut into ``grid x grid`` equal cells.
The layout has structure larger than a cell (a town whose building density decays away from
its centre, main roads radiating from the town, a meandering river and/or a coast, forests,
lakes and a patchwork of fields) and every area carries unique landmarks so that cells can be
told apart. See ``docs/synthetic_world.md`` for a full description.

Example:
    >>> area = generate_area(seed=3)
    >>> area.image.shape
    (320, 320, 3)
    >>> len(area.cell_text)
    25
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any

import numpy as np

from agl_bench.worlds import _layout as L
from agl_bench.worlds import _portable as P
from agl_bench.worlds import _render as R
from agl_bench.worlds._text import compass, describe_cell, line_direction, sector

__all__ = ["SyntheticArea", "generate_area"]


@dataclass(frozen=True)
class SyntheticArea:
    """One generated search area.

    Directions follow the image: north is up (row 0), east is right. Positions in
    ``area_semantics`` are in cell units (``x`` east, ``y`` south, from the north-west corner).

    Attributes:
        image: (grid*cell_px, grid*cell_px, 3) uint8 RGB image, north-up, row 0 = top.
        cell_text: ``grid*grid`` descriptions in row-major order (``k = row*grid + col``).
        cell_semantics: JSON-serialisable per-cell facts, same order as ``cell_text``. Keys:
            ``row``, ``col``, ``land_use`` (class fractions, 3 decimals), ``dominant``,
            ``secondary``, ``secondary_position``, ``building_fraction``, ``town_density``,
            ``distance_to_town_centre``, ``direction_to_town_centre``, ``crops``,
            ``notable_crop``, ``roads``, ``street_grid``, ``river``, ``lake``, ``sea_side``,
            ``bridge`` and ``landmarks``.
        area_semantics: JSON-serialisable facts about the whole area: ``seed``, ``grid``,
            ``cell_px``, ``season``, ``water_mode``, ``town_centre``, ``town_radius_cells``,
            ``coast``, ``river``, ``roads``, ``lakes``, ``landmarks``, ``bridges``, ``land_use``
            and ``building_fraction``.
    """

    image: np.ndarray
    cell_text: tuple[str, ...]
    cell_semantics: tuple[dict[str, Any], ...]
    area_semantics: dict[str, Any]


def _r3(v: Any) -> float:
    return round(float(v), 3)


class _CellStats:
    """Per-cell pixel statistics computed with reshapes (no per-pixel Python loops)."""

    def __init__(self, g: int, cell_px: int) -> None:
        self.g, self.cell_px = g, cell_px
        idx = (np.arange(g * cell_px) // cell_px).astype(np.int32)
        self.cid = idx[:, None] * g + idx[None, :]

    def mean(self, arr: np.ndarray) -> np.ndarray:
        """Per-cell mean of a (H, W) array, shape (g*g,)."""
        g, c = self.g, self.cell_px
        rows = arr.reshape(g, c, g * c).sum(axis=1, dtype=np.float64)
        return rows.reshape(g, g, c).sum(axis=2).ravel() / (c * c)

    def counts(
        self,
        values: np.ndarray,
        n_values: int,
        mask: np.ndarray | None = None,
    ) -> np.ndarray:
        """Per-cell histogram of small non-negative integer ``values``, shape (g*g, n)."""
        key = self.cid * n_values + values
        if mask is not None:
            key = np.where(mask, key, self.g * self.g * n_values)
        hist = np.bincount(key.ravel(), minlength=self.g * self.g * n_values + 1)
        return hist[: self.g * self.g * n_values].reshape(self.g * self.g, n_values)

    def centroids(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-cell mean position (fractions of the cell, x east / y south) of ``mask``."""
        g, c = self.g, self.cell_px
        m = mask.reshape(g, c, g, c)
        along_x = m.sum(axis=1, dtype=np.int64)
        along_y = m.sum(axis=3, dtype=np.int64)
        cnt = np.maximum(along_x.sum(axis=2), 1)
        # Integer moments (sum of count * (2i + 1)), exact in any order: no float product.
        odd = 2 * np.arange(c, dtype=np.int64) + 1
        fx = (along_x * odd).sum(axis=2) / (2.0 * c * cnt)
        fy = (along_y * odd[:, None]).sum(axis=1) / (2.0 * c * cnt)
        return fx.ravel(), fy.ravel()


def _curve_cells(curve: L.Curve, sea: np.ndarray, g: int, cell_px: int) -> list[float | None]:
    """Per-cell mean direction of a curve (None where it runs less than 0.3 cells)."""
    x, y, ang = curve.points(g)
    n = g * cell_px
    dry = ~sea[
        np.minimum((y * cell_px).astype(np.int64), n - 1),
        np.minimum((x * cell_px).astype(np.int64), n - 1),
    ]
    k = (y[dry].astype(np.int64)) * g + x[dry].astype(np.int64)
    cnt = np.bincount(k, minlength=g * g)
    sin2, cos2 = P.sincos(2 * ang[dry])
    mean = 0.5 * np.asarray(P.atan2(np.bincount(k, sin2, g * g), np.bincount(k, cos2, g * g)))
    return [float(mean[i]) if cnt[i] * 0.01 >= 0.3 else None for i in range(g * g)]


def _position(fx: float, fy: float) -> str:
    dx, dy = fx - 0.5, fy - 0.5
    return compass(dx, dy) if P.hypot(dx, dy) > 0.08 else "centre"


def _cell_semantics(
    geo: L.Geometry,
    layers: R.Layers,
    extras: dict[str, Any],
    landmarks: list[R.Landmark],
    g: int,
    cell_px: int,
) -> list[dict[str, Any]]:
    st = _CellStats(g, cell_px)
    nc = len(R.CLASS_NAMES)
    frac = st.counts(layers.label, nc) / float(cell_px * cell_px)
    farm = layers.label <= R.FIELD
    crop_frac = st.counts(extras["crop"], len(R.CROP_NAMES), farm) / float(cell_px * cell_px)
    roof, dens = st.mean(layers.roof), st.mean(layers.density)
    street, lake = st.mean(extras["street"]), st.mean(extras["lake"])
    bridge = st.mean(extras["bridge"]) * cell_px * cell_px
    bx, by = st.centroids(extras["bridge"])
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def centroid(cls: int, k: int) -> tuple[float, float]:
        if cls not in cache:
            mask = (extras["crop"] == cls - nc) & farm if cls >= nc else layers.label == cls
            cache[cls] = st.centroids(mask)
        return float(cache[cls][0][k]), float(cache[cls][1][k])

    road_dirs = [_curve_cells(rd, extras["sea"], g, cell_px) for rd in geo.roads]
    river_dirs: list[float | None] = [None] * (g * g)
    if geo.river is not None:
        river_dirs = _curve_cells(geo.river, extras["sea"], g, cell_px)
    tx, ty = geo.town
    lm_cells: dict[int, list[dict[str, str]]] = {}
    for lm in landmarks:
        col, row = min(g - 1, int(lm.x)), min(g - 1, int(lm.y))
        lm_cells.setdefault(row * g + col, []).append(
            {"kind": lm.kind, "position": sector(lm.x - col, lm.y - row)}
        )

    cells = []
    for k in range(g * g):
        row, col = divmod(k, g)
        order = [
            int(i) for i in np.argsort(-frac[k], kind="stable") if i != R.ROAD or frac[k, i] > 0.35
        ]
        dom, sec = order[0], (order[1] if frac[k, order[1]] >= 0.12 else None)
        notable = None
        for sc in R.SPECIAL_CROPS:
            if crop_frac[k, sc] >= 0.04:
                notable = {"name": R.CROP_NAMES[sc], "position": _position(*centroid(nc + sc, k))}
        sea_side = None
        if frac[k, R.SEA] > 0.02:
            fx, fy = centroid(R.SEA, k)
            far = P.hypot(fx - 0.5, fy - 0.5) > 0.05 and frac[k, R.SEA] < 0.97
            sea_side = compass(fx - 0.5, fy - 0.5) if far else geo.coast_side
        dx, dy = tx - (col + 0.5), ty - (row + 0.5)
        here = int(tx) == col and int(ty) == row
        river = river_dirs[k]
        cells.append(
            {
                "row": row,
                "col": col,
                "land_use": {name: _r3(frac[k, i]) for i, name in enumerate(R.CLASS_NAMES)},
                "dominant": R.CLASS_NAMES[dom],
                "secondary": None if sec is None else R.CLASS_NAMES[sec],
                "secondary_position": None if sec is None else _position(*centroid(sec, k)),
                "building_fraction": _r3(roof[k]),
                "town_density": _r3(dens[k]),
                "distance_to_town_centre": _r3(P.hypot(dx, dy)),
                "direction_to_town_centre": "here" if here else compass(dx, dy),
                "crops": [
                    R.CROP_NAMES[i]
                    for i in np.argsort(-crop_frac[k], kind="stable")
                    if crop_frac[k, i] >= 0.08
                ],
                "notable_crop": notable,
                "roads": [
                    {"kind": "main road", "direction": line_direction(d)}
                    for d in (dirs[k] for dirs in road_dirs)
                    if d is not None
                ],
                "street_grid": bool(street[k] > 0.02),
                "river": None if river is None else {"direction": line_direction(river)},
                "lake": bool(lake[k] > 0.02),
                "sea_side": sea_side,
                "bridge": {"position": sector(bx[k], by[k])} if bridge[k] >= 4 else None,
                "landmarks": lm_cells.get(k, []),
            }
        )
    return cells


def _area_semantics(
    geo: L.Geometry,
    layers: R.Layers,
    landmarks: list[R.Landmark],
    cells: list[dict[str, Any]],
    seed: int,
    g: int,
    cell_px: int,
) -> dict[str, Any]:
    def where(x: float, y: float) -> dict[str, Any]:
        return {"x": _r3(x), "y": _r3(y), "row": min(g - 1, int(y)), "col": min(g - 1, int(x))}

    def line(c: L.Curve) -> dict[str, Any]:
        return {"direction": line_direction(c.angle), "angle_deg": _r3(math.degrees(c.angle) % 180)}

    hist = np.bincount(layers.label.ravel(), minlength=len(R.CLASS_NAMES)) / layers.label.size
    return {
        "seed": seed,
        "grid": g,
        "cell_px": cell_px,
        "season": geo.season,
        "water_mode": geo.water_mode,
        "town_centre": where(*geo.town),
        "town_radius_cells": _r3(geo.town_radius),
        "coast": None
        if geo.coast_side is None
        else {"side": geo.coast_side, "depth_cells": _r3(geo.coast_depth)},
        "river": None if geo.river is None else line(geo.river),
        "roads": [line(r) for r in geo.roads],
        "lakes": [where(lk[0], lk[1]) for lk in geo.lakes],
        "landmarks": [{"kind": lm.kind, **where(lm.x, lm.y)} for lm in landmarks],
        "bridges": [{"row": c["row"], "col": c["col"]} for c in cells if c["bridge"]],
        "land_use": {name: _r3(hist[i]) for i, name in enumerate(R.CLASS_NAMES)},
        "building_fraction": _r3(layers.roof.mean()),
    }


def _check_int(name: str, value: Any) -> int:
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    try:
        return operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {value!r}") from None


WORLDS = ("v1", "v2")


def generate_area(seed: int, grid: int = 5, cell_px: int = 64, world: str = "v1") -> SyntheticArea:
    """Generate one synthetic search area.

    ``world="v1"`` (the paper track's world) lays each area out in its own frame: the town near
    the middle, a coast along one edge. ``world="v2"`` (the search track's) cuts the area as a
    window of a larger continuous world (:func:`~agl_bench.worlds._layout.sample_window_geometry`),
    so no edge or centre is special and a patch's content says nothing about its absolute cell.

    The result is fully determined by ``(seed, grid, cell_px)``; the large-scale layout only
    depends on ``(seed, grid)``, so the same seed at another ``cell_px`` shows the same world
    at another resolution (up to pixel rounding).

    Args:
        seed: Non-negative integer seed.
        grid: Number of cells along each side (>= 2).
        cell_px: Side length of one cell in pixels (16 to 512).

    Returns:
        The generated :class:`SyntheticArea`.

    Raises:
        TypeError: If an argument is not an integer.
        ValueError: If an argument is out of range.
    """
    seed, grid, cell_px = (
        _check_int(k, v) for k, v in (("seed", seed), ("grid", grid), ("cell_px", cell_px))
    )
    if seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    if grid < 2:
        raise ValueError(f"grid must be >= 2, got {grid}")
    if not 16 <= cell_px <= 512:
        raise ValueError(f"cell_px must be between 16 and 512 (inclusive), got {cell_px}")
    if world not in WORLDS:
        raise ValueError(f"world must be one of {WORLDS}, got {world!r}")
    if world == "v1":
        layout_rng = np.random.default_rng([seed, grid, 0])
        geo = L.sample_geometry(layout_rng, grid)
    else:
        layout_rng = np.random.default_rng([seed, grid, 0, 2])
        geo = L.sample_window_geometry(layout_rng, grid)
    layers, extras = L.rasterise(geo, layout_rng, grid, cell_px)
    landmarks = R.place_landmarks(
        np.random.default_rng([seed, grid, 1]),
        layers,
        grid,
        cell_px,
        town=geo.town,
        street_angle=geo.street_angle,
        field_angle=extras["field_angle"],
        coast_side=geo.coast_side,
        shore=extras["shore"],
    )
    if world == "v2":  # the market square of a town outside the window is not in it
        landmarks = [lm for lm in landmarks if 0 <= lm.x < grid and 0 <= lm.y < grid]
    palette = R.make_palette(geo.season, np.random.default_rng([seed, grid, 2]))
    image = R.render(
        layers, palette, landmarks, cell_px, np.random.default_rng([seed, grid, cell_px, 3])
    )
    cells = _cell_semantics(geo, layers, extras, landmarks, grid, cell_px)
    area = _area_semantics(geo, layers, landmarks, cells, seed, grid, cell_px)
    if world != "v1":  # v1 areas stay byte-identical to the first release's
        area["world"] = world
    text_rng = np.random.default_rng([seed, grid, 4])
    texts = tuple(describe_cell(s, text_rng) for s in cells)
    return SyntheticArea(image, texts, tuple(cells), area)
