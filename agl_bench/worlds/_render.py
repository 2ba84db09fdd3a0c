"""Rendering for the synthetic world: land-use constants, palettes, textures and landmarks.

Everything here is vectorised numpy; the only Python loops run over palette
entries or landmarks (a few dozen at most per area), never over pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agl_bench.worlds import _portable as P

# Land-use classes (values of ``Layers.label``).
GRASS, FIELD, FOREST, URBAN, WATER, SEA, BEACH, ROAD = range(8)
CLASS_NAMES: tuple[str, ...] = (
    "grass",
    "field",
    "forest",
    "urban",
    "water",
    "sea",
    "beach",
    "road",
)

# Crop types of agricultural fields. Pasture is rendered as (and counted as) grass.
PASTURE, WHEAT, GREEN_CROP, PLOUGHED, STUBBLE, MAIZE, RAPESEED, LAVENDER = range(8)
CROP_NAMES: tuple[str, ...] = (
    "pasture",
    "wheat",
    "green crop",
    "ploughed",
    "stubble",
    "maize",
    "rapeseed",
    "lavender",
)
SPECIAL_CROPS: tuple[int, ...] = (RAPESEED, LAVENDER)

# Rendering materials (values of ``Layers.material``): one colour each in the palette.
M_GRASS = 0
M_CROP = 1  # crop c is material M_CROP + c
M_FOREST = M_CROP + len(CROP_NAMES)
M_URBAN = M_FOREST + 1
M_WATER = M_URBAN + 1
M_SEA = M_WATER + 1
M_BEACH = M_SEA + 1
M_ROAD = M_BEACH + 1
M_STREET = M_ROAD + 1
M_BRIDGE = M_STREET + 1
M_LINE = M_BRIDGE + 1
M_HEDGE = M_LINE + 1
M_ROOF = M_HEDGE + 1  # roof colour r is material M_ROOF + r
N_ROOF_COLOURS = 4
N_MATERIALS = M_ROOF + N_ROOF_COLOURS

SEASONS: tuple[str, ...] = ("spring", "summer", "late summer", "autumn")

_BASE_COLOURS: dict[int, tuple[float, float, float]] = {
    M_GRASS: (0.40, 0.52, 0.27),
    M_CROP + PASTURE: (0.46, 0.58, 0.30),
    M_CROP + WHEAT: (0.80, 0.68, 0.38),
    M_CROP + GREEN_CROP: (0.36, 0.56, 0.22),
    M_CROP + PLOUGHED: (0.47, 0.36, 0.25),
    M_CROP + STUBBLE: (0.74, 0.70, 0.52),
    M_CROP + MAIZE: (0.24, 0.40, 0.16),
    M_CROP + RAPESEED: (0.93, 0.85, 0.15),
    M_CROP + LAVENDER: (0.55, 0.45, 0.72),
    M_FOREST: (0.17, 0.31, 0.15),
    M_URBAN: (0.60, 0.58, 0.54),
    M_WATER: (0.18, 0.34, 0.42),
    M_SEA: (0.12, 0.28, 0.44),
    M_BEACH: (0.86, 0.79, 0.60),
    M_ROAD: (0.38, 0.38, 0.39),
    M_STREET: (0.44, 0.43, 0.43),
    M_BRIDGE: (0.60, 0.58, 0.55),
    M_LINE: (0.88, 0.88, 0.82),
    M_HEDGE: (0.15, 0.26, 0.12),
    M_ROOF + 0: (0.66, 0.31, 0.22),
    M_ROOF + 1: (0.45, 0.45, 0.49),
    M_ROOF + 2: (0.55, 0.40, 0.31),
    M_ROOF + 3: (0.80, 0.78, 0.73),
}

_SEASON_TINTS: dict[str, dict[int, tuple[float, float, float]]] = {
    "spring": {
        M_GRASS: (0.38, 0.58, 0.26),
        M_FOREST: (0.20, 0.36, 0.16),
        M_CROP + WHEAT: (0.52, 0.62, 0.28),
    },
    "summer": {},
    "late summer": {
        M_GRASS: (0.50, 0.53, 0.30),
        M_CROP + WHEAT: (0.85, 0.70, 0.36),
        M_CROP + PASTURE: (0.55, 0.57, 0.33),
    },
    "autumn": {
        M_GRASS: (0.45, 0.50, 0.28),
        M_FOREST: (0.27, 0.31, 0.14),
        M_CROP + GREEN_CROP: (0.45, 0.50, 0.24),
        M_CROP + MAIZE: (0.55, 0.48, 0.26),
    },
}


@dataclass
class Layers:
    """Per-pixel layers produced by the layout stage and consumed by :func:`render`.

    Attributes:
        label: (H, W) uint8 land-use class (``GRASS`` ... ``ROAD``).
        material: (H, W) uint8 rendering material (index into the palette).
        shade: (H, W) float32 geometric brightness modulation (field rows, roof ridges).
        water_depth: (H, W) float32, 0 at the shore to 1 in deep water (0 on land).
        roof: (H, W) bool, True on building roofs.
        density: (H, W) float32 town (building) density in [0, 1].
    """

    label: np.ndarray
    material: np.ndarray
    shade: np.ndarray
    water_depth: np.ndarray
    roof: np.ndarray
    density: np.ndarray


@dataclass(frozen=True)
class Landmark:
    """A small unique feature drawn on top of the land use.

    Attributes:
        kind: Landmark type, e.g. ``"pond"`` or ``"church"``.
        x: Centre east coordinate in cell units (0 = west edge of the area).
        y: Centre south coordinate in cell units (0 = north edge of the area).
        angle: Orientation in radians.
        size: Characteristic radius in cell units.
    """

    kind: str
    x: float
    y: float
    angle: float
    size: float


def make_palette(season: str, rng: np.random.Generator) -> np.ndarray:
    """Per-area material palette: season-specific base colours with mild random jitter.

    Returns:
        (N_MATERIALS, 3) float32 array of RGB colours in [0, 1].
    """
    pal = np.zeros((N_MATERIALS, 3), dtype=np.float32)
    tints = _SEASON_TINTS[season]
    for m, rgb in _BASE_COLOURS.items():
        pal[m] = tints.get(m, rgb)
    pal *= (1.0 + rng.uniform(-0.05, 0.05, size=(N_MATERIALS, 3))).astype(np.float32)
    light = rng.uniform(0.92, 1.08) * (1.0 + rng.uniform(-0.04, 0.04, size=3))
    return np.clip(pal * light.astype(np.float32), 0.0, 1.0)


def render(
    layers: Layers,
    palette: np.ndarray,
    landmarks: list[Landmark],
    cell_px: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Render the layers into a textured top-down RGB image.

    Args:
        layers: Per-pixel layers of the area.
        palette: Material colours from :func:`make_palette`.
        landmarks: Landmarks to draw on top of the land use.
        cell_px: Pixels per cell (texture scales are expressed relative to a cell).
        rng: Generator for texture noise.

    Returns:
        (H, W, 3) uint8 image.
    """
    n = layers.label.shape[0]
    label, mat = layers.label, layers.material
    img = np.take(palette, mat, axis=0)
    grain = rng.random((n, n), dtype=np.float32)
    shade = layers.shade + 0.12 * (grain - 0.5)

    # Tree canopies: blobs of about 2-3 % of a cell, brighter crowns with dark gaps.
    canopy = P.gaussian_filter(grain, sigma=max(0.7, 0.018 * cell_px), truncate=2.5)
    canopy -= 0.5
    canopy *= np.float32(1.0 / (canopy[::4, ::4].std() + 1e-6))
    forest = label == FOREST
    tree_like = forest | (mat == M_HEDGE)
    shade += np.where(tree_like, 0.22 * P.tanh(1.5 * canopy).astype(np.float32), np.float32(0))

    # Shadows cast toward the south-east by trees and buildings.
    sh = max(1, round(0.02 * cell_px))
    for caster, strength in ((forest, 0.25), (layers.roof, 0.38)):
        shadow = caster[:-sh, :-sh] & ~caster[sh:, sh:] & (label[sh:, sh:] != SEA)
        shade[sh:, sh:] -= np.float32(strength) * shadow

    # Water: darker with depth, faint ripples, surf along the shore.
    sea = label == SEA
    wet = sea | (label == WATER)
    c = (np.arange(n, dtype=np.float32) + 0.5) * np.float32(2 * P.PI / max(2.5, 0.05 * cell_px))
    ripple = P.sin(c[None, :] * 0.8 + c[:, None] * 0.6 + canopy).astype(np.float32)
    shade += np.where(wet, 0.035 * ripple - 0.32 * layers.water_depth, np.float32(0))
    shade += np.float32(0.45) * (sea & (layers.water_depth < 0.04))

    img *= (1.0 + shade)[..., None]
    for lm in landmarks:
        _draw_landmark(img, lm, cell_px, palette)
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# Landmarks


_EXTENT: dict[str, float] = {
    "pond": 0.18,
    "church": 0.17,
    "sports pitch": 0.2,
    "quarry": 0.22,
    "solar farm": 0.22,
    "greenhouses": 0.19,
    "orchard": 0.2,
    "car park": 0.16,
    "silos": 0.14,
    "farmstead": 0.17,
    "lighthouse": 0.06,
    "pier": 0.36,
    "clearing": 0.2,
    "market square": 0.15,
}
LANDMARK_KINDS: tuple[str, ...] = tuple(_EXTENT)


def landmark_frame(
    lm: Landmark,
    cell_px: int,
    n: int,
) -> tuple[tuple[slice, slice], np.ndarray, np.ndarray]:
    """Pixel window around a landmark and rotated local coordinates (cell units) inside it."""
    r = _EXTENT[lm.kind] * max(1.0, lm.size / 0.15)
    x0, x1 = max(0, int((lm.x - r) * cell_px)), min(n, math.ceil((lm.x + r) * cell_px))
    y0, y1 = max(0, int((lm.y - r) * cell_px)), min(n, math.ceil((lm.y + r) * cell_px))
    lx = ((np.arange(x0, x1, dtype=np.float32) + 0.5) / cell_px - lm.x)[None, :]
    ly = ((np.arange(y0, y1, dtype=np.float32) + 0.5) / cell_px - lm.y)[:, None]
    s, c = P.sincos(lm.angle)
    a = lx * c + ly * s
    b = ly * c - lx * s
    return (slice(y0, y1), slice(x0, x1)), a, b


def pond_mask(lm: Landmark, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Boolean footprint of a pond landmark in its local frame."""
    theta = P.atan2(b, a)
    return P.hypot(a, b * 1.3) < lm.size * (1.0 + 0.12 * P.sin(3 * theta + lm.size * 40))


def _box(a: np.ndarray, b: np.ndarray, ha: float, hb: float) -> np.ndarray:
    return (np.abs(a) < ha) & (np.abs(b) < hb)


def _paint(
    win: np.ndarray,
    mask: np.ndarray,
    rgb: tuple[float, float, float] | np.ndarray,
    alpha: float = 1.0,
) -> None:
    mask = np.broadcast_to(mask, win.shape[:2])
    win[mask] = (1 - alpha) * win[mask] + alpha * np.asarray(rgb, dtype=np.float32)


def _draw_landmark(img: np.ndarray, lm: Landmark, cell_px: int, pal: np.ndarray) -> None:
    win_slices, a, b = landmark_frame(lm, cell_px, img.shape[0])
    win = img[win_slices]
    if win.size == 0:
        return
    line = max(0.006, 0.55 / cell_px)  # thinnest visible line, in cell units
    rho = P.hypot(a, b)
    k = lm.kind
    if k == "pond":
        mask = pond_mask(lm, a, b)
        _paint(
            win,
            pond_mask(Landmark(k, 0, 0, lm.angle, lm.size * 1.25), a, b) & ~mask,
            (0.22, 0.33, 0.16),
        )
        _paint(win, mask, pal[M_WATER] * 0.85)
        _paint(win, mask & (rho < lm.size * 0.5), pal[M_WATER] * 0.65)
    elif k == "church":
        _paint(win, _box(a, b, 0.15, 0.12), (0.34, 0.48, 0.28))
        cross = _box(a, b, 0.10, 0.032) | _box(a - 0.035, b, 0.026, 0.075)
        _paint(win, cross & (b < 0), (0.36, 0.36, 0.42))
        _paint(win, cross & (b >= 0), (0.26, 0.26, 0.31))
        _paint(win, _box(a + 0.105, b, 0.025, 0.025), (0.62, 0.60, 0.56))
    elif k == "sports pitch":
        field = _box(a, b, 0.16, 0.10)
        stripes = P.sin(a * (P.PI / 0.02)) > 0
        _paint(win, field, (0.30, 0.60, 0.26))
        _paint(win, field & stripes, (0.35, 0.67, 0.30))
        white = (field & ~_box(a, b, 0.16 - line, 0.10 - line)) | (field & (np.abs(a) < line / 2))
        white |= np.abs(rho - 0.035) < line / 2
        _paint(win, white, (0.95, 0.95, 0.92))
    elif k == "quarry":
        r = lm.size
        pit = rho < r * (1 + 0.08 * P.sin(5 * P.atan2(b, a)))
        terraces = 0.72 + 0.28 * ((rho / r * 4.0) % 1.0)
        _paint(win, pit, np.float32(0.72) * np.array((0.86, 0.80, 0.70), np.float32))
        win[pit] *= terraces[pit][:, None]
        _paint(win, rho < r * 0.22, (0.30, 0.45, 0.42))
    elif k == "solar farm":
        farm = _box(a, b, 0.16, 0.12)
        _paint(win, farm, (0.55, 0.58, 0.50))
        _paint(win, farm & (((b + 1) / 0.028) % 1.0 < 0.62), (0.12, 0.16, 0.30))
    elif k == "greenhouses":
        area = _box(a, b, 0.14, 0.11)
        glass = area & (((b + 1) / 0.045) % 1.0 < 0.78)
        _paint(win, area, (0.55, 0.52, 0.46))
        _paint(win, glass, (0.86, 0.89, 0.89))
        _paint(win, glass & (((a + 1) / 0.03) % 1.0 < 0.2), (0.74, 0.78, 0.78))
    elif k == "orchard":
        area = _box(a, b, 0.15, 0.15)
        sp = 0.04
        da, db = (a + 1) % sp - sp / 2, (b + 1) % sp - sp / 2
        _paint(win, area, (0.58, 0.62, 0.36))
        _paint(win, area & (P.hypot(da, db) < 0.013), (0.18, 0.36, 0.14))
    elif k == "car park":
        area = _box(a, b, 0.12, 0.085)
        _paint(win, area, (0.30, 0.30, 0.31))
        stalls = area & (((a + 1) / 0.025) % 1.0 < 0.22) & (np.abs(np.abs(b) - 0.045) < 0.03)
        _paint(win, stalls, (0.90, 0.90, 0.86))
        cars = area & (((a + 1) / 0.025) % 1.0 > 0.4) & (np.abs(np.abs(b) - 0.045) < 0.022)
        cars &= P.sin(a * 211.0 + b * 37.0) > 0.2
        _paint(win, cars, (0.70, 0.18, 0.16))
    elif k == "silos":
        for off in (-0.075, 0.0, 0.075):
            d = P.hypot(a - off, b)
            _paint(win, P.hypot(a - off - 0.012, b - 0.012) < 0.036, (0.2, 0.2, 0.2), 0.4)
            _paint(win, d < 0.035, (0.82, 0.83, 0.84))
            _paint(win, d < 0.012, (0.62, 0.63, 0.64))
    elif k == "farmstead":
        _paint(win, _box(a, b, 0.16, 0.14), (0.52, 0.47, 0.38))
        for ca, cb, ha, hb, rgb in (
            (-0.05, -0.06, 0.09, 0.04, (0.55, 0.22, 0.18)),
            (0.07, 0.04, 0.05, 0.08, (0.45, 0.45, 0.47)),
            (-0.06, 0.07, 0.05, 0.035, (0.66, 0.33, 0.22)),
        ):
            barn = _box(a - ca, b - cb, ha, hb)
            shaded_half = (b - cb > 0) if ha > hb else (a - ca > 0)  # split along the ridge
            _paint(win, barn, rgb)
            _paint(win, barn & shaded_half, (0.0, 0.0, 0.0), 0.15)
    elif k == "lighthouse":
        _paint(win, rho < 0.045, (0.25, 0.25, 0.25), 0.35)
        _paint(win, rho < 0.032, (0.96, 0.96, 0.94))
        _paint(win, np.abs(rho - 0.021) < 0.006, (0.80, 0.12, 0.10))
    elif k == "pier":
        deck = (a > -0.03) & (a < lm.size) & (np.abs(b) < 0.022)
        _paint(win, deck, (0.52, 0.40, 0.27))
        _paint(win, deck & (((a + 1) / 0.012) % 1.0 < 0.25), (0.40, 0.30, 0.20))
        _paint(win, (a > lm.size - 0.05) & (a < lm.size) & (np.abs(b) < 0.05), (0.52, 0.40, 0.27))
    elif k == "clearing":
        clear = rho < lm.size * (1 + 0.1 * P.sin(4 * P.atan2(b, a) + 1.0))
        _paint(win, clear, pal[M_GRASS] * 1.2)
        _paint(win, _box(a - 0.03, b, 0.03, 0.02), (0.50, 0.30, 0.22))
    elif k == "market square":
        sq = _box(a, b, 0.11, 0.11)
        checker = (((a + 1) / 0.02).astype(np.int32) + ((b + 1) / 0.02).astype(np.int32)) % 2 == 0
        _paint(win, sq, (0.80, 0.76, 0.68))
        _paint(win, sq & checker, (0.72, 0.68, 0.60))
        _paint(win, rho < 0.03, (0.92, 0.92, 0.90))
        _paint(win, rho < 0.022, (0.25, 0.45, 0.65))


_SEA_DIR = {"north": (0.0, -1.0), "south": (0.0, 1.0), "west": (-1.0, 0.0), "east": (1.0, 0.0)}


def _landmark_kinds(lab: int, dens: float, church_done: bool) -> list[str]:
    if lab == URBAN:
        if dens > 0.55:
            return ["car park"] if church_done else ["church", "church", "car park"]
        return ["car park", "sports pitch"]
    if lab in (FIELD, GRASS):
        kinds = ["pond", "solar farm", "greenhouses", "orchard", "silos", "farmstead", "quarry"]
        return kinds + ["sports pitch"] * (dens > 0.1)
    if lab == FOREST:
        return ["pond", "quarry", "clearing"]
    return []


def place_landmarks(
    rng: np.random.Generator,
    layers: Layers,
    g: int,
    cell_px: int,
    *,
    town: tuple[float, float],
    street_angle: float,
    field_angle: float,
    coast_side: str | None,
    shore: np.ndarray | None,
) -> list[Landmark]:
    """Place the market square, coastal landmarks and about one landmark per two cells."""
    n = g * cell_px
    label, density = layers.label, layers.density
    tx, ty = town
    out = [Landmark("market square", tx, ty, street_angle, 0.15)]
    used = {int(ty) * g + int(tx)}

    def sample(x: float, y: float, arr: np.ndarray) -> Any:
        return arr[min(n - 1, max(0, int(y * cell_px))), min(n - 1, max(0, int(x * cell_px)))]

    if coast_side is not None and shore is not None:
        sea_frac = (label == SEA).reshape(g, cell_px, g, cell_px).mean(axis=(1, 3)).ravel()
        coastal = [int(k) for k in rng.permutation(g * g) if 0.15 < sea_frac[k] < 0.8]
        sdx, sdy = _SEA_DIR[coast_side]
        for kind, k in zip(
            ("lighthouse", "pier"), (k for k in coastal if k not in used), strict=False
        ):
            row, col = divmod(k, g)
            cx, cy = col + float(rng.uniform(0.3, 0.7)), row + float(rng.uniform(0.3, 0.7))
            ts = np.linspace(-0.5, 0.5, 41)
            vals = [abs(float(sample(cx + t * sdx, cy + t * sdy, shore))) for t in ts]
            t0 = float(ts[int(np.argmin(vals))])
            if kind == "lighthouse":
                t0 -= 0.035
            x, y = cx + t0 * sdx, cy + t0 * sdy
            if int(x) != col or int(y) != row or sample(x, y, label) == WATER:
                continue
            out.append(Landmark(kind, x, y, P.atan2(sdy, sdx), float(rng.uniform(0.22, 0.3))))
            used.add(k)

    counts: dict[str, int] = {}
    sizes = {"pond": (0.07, 0.11), "quarry": (0.12, 0.17), "clearing": (0.12, 0.16)}

    def attempt(k: int, forced: str | None = None) -> bool:
        """Try a few random spots in cell ``k``; keep the first that suits a landmark."""
        row, col = divmod(k, g)
        for _ in range(4):
            x, y = col + float(rng.uniform(0.25, 0.75)), row + float(rng.uniform(0.25, 0.75))
            lab, dens = int(sample(x, y, label)), float(sample(x, y, density))
            kinds = _landmark_kinds(lab, dens, "church" in counts)
            if forced is not None:
                kinds = [forced] if forced in kinds else []
            if not kinds:
                continue
            w = np.array([1.0 / (1 + 2 * counts.get(kd, 0)) for kd in kinds])
            kind = kinds[int(rng.choice(len(kinds), p=w / w.sum()))]
            base = street_angle if lab == URBAN else field_angle
            angle = base + math.pi / 2 * int(rng.integers(2))
            lo, hi = sizes.get(kind, (0.15, 0.15))
            lm = Landmark(kind, x, y, angle, float(rng.uniform(lo, hi)))
            win, a, b = landmark_frame(lm, cell_px, n)
            box = (np.abs(a) < 0.12) & (np.abs(b) < 0.12)
            blocked = np.isin(label[win][box], (WATER, SEA, BEACH))
            blocked |= np.isin(layers.material[win][box], (M_ROAD, M_LINE, M_BRIDGE))
            if not blocked.size or blocked.mean() > 0.03:
                continue
            if kind == "pond":
                mask = pond_mask(lm, a, b) & (label[win] != ROAD)
                label[win][mask] = WATER
            out.append(lm)
            counts[kind] = counts.get(kind, 0) + 1
            used.add(k)
            return True
        return False

    # Every town gets a church in one of the cells closest to its centre.
    by_distance = sorted(range(g * g), key=lambda k: P.hypot(k % g + 0.5 - tx, k // g + 0.5 - ty))
    for k in [k for k in by_distance if k not in used][:4]:
        if attempt(k, "church"):
            break
    for k in (int(v) for v in rng.permutation(g * g)):
        if k not in used and rng.random() < 0.55:
            attempt(k)
    return out
