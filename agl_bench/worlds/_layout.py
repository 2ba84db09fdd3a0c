"""Large-scale layout of a synthetic search area and its rasterisation into pixel layers.

The layout is first sampled as a handful of scalars (:class:`Geometry`: town, roads, river,
coast, lakes) from a generator seeded with ``(seed, grid)`` only, then rasterised at the
requested resolution. Smooth noise fields are drawn on lattices whose size only depends on
the area size in cells, so the same seed gives the same world at every ``cell_px``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtri

from agl_bench.worlds import _portable as P
from agl_bench.worlds import _render as R

_SIDES = ("north", "east", "south", "west")


def bspline_taps(
    n_px: int, px_per_cell: int, extent_cells: float, scale_cells: float, offset: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Cubic B-spline interpolation of a 1-D lattice: per pixel, four node indices and weights.

    The number of lattice nodes only depends on ``extent_cells / scale_cells`` so noise drawn
    on the lattice is the same field at every resolution.

    Returns:
        ``(index, weight, n_nodes)``: (n_px, 4) int64 node indices, (n_px, 4) float64 weights.
    """
    t = (np.arange(n_px, dtype=np.float64) + 0.5) / (px_per_cell * scale_cells) + offset
    i = np.floor(t).astype(np.int64)
    f = t - i
    f2 = f * f
    f3 = f2 * f
    g = 1 - f
    weights = (g * g * g / 6, (3 * f3 - 6 * f2 + 4) / 6, (-3 * f3 + 3 * f2 + 3 * f + 1) / 6, f3 / 6)
    n_nodes = math.floor(extent_cells / scale_cells + offset) + 3
    index = np.stack([np.clip(i - 1 + k, 0, n_nodes - 1) for k in range(4)], axis=1)
    return index, np.stack(weights, axis=1), n_nodes


def _interpolate_rows(lattice: np.ndarray, index: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Rows of ``lattice`` (axis 0) interpolated at the pixels: four multiply-adds, in order."""
    out = lattice[index[:, 0]] * weight[:, 0:1]
    for k in range(1, 4):
        out = out + lattice[index[:, k]] * weight[:, k : k + 1]
    return out


def smooth_noise(
    rng: np.random.Generator, grid: int, cell_px: int, scale_cells: float, octaves: int = 1
) -> np.ndarray:
    """Fractal smooth noise (sum of B-spline-interpolated random lattices), ~unit variance.

    Each octave's lattice is interpolated separably (rows, then columns) by explicit
    multiply-adds in float64, in a fixed order: no matrix product, whose summation order would
    depend on the BLAS kernel of the CPU (see :mod:`agl_bench.worlds._portable`).

    Args:
        rng: Random generator (consumed deterministically, independent of ``cell_px``).
        grid: Area side length in cells.
        cell_px: Pixels per cell.
        scale_cells: Lattice spacing of the coarsest octave, in cells.
        octaves: Number of octaves; each halves the scale and the amplitude.

    Returns:
        (grid*cell_px, grid*cell_px) float32 array.
    """
    n = grid * cell_px
    total = 0.0
    out = np.zeros((n, n), np.float64)
    for o in range(octaves):
        scale, amp = scale_cells / 2**o, 1.0 / 2**o
        offy, offx = rng.uniform(1.0, 2.0, size=2)
        iy, wy, ny = bspline_taps(n, cell_px, grid, scale, float(offy))
        ix, wx, nx = bspline_taps(n, cell_px, grid, scale, float(offx))
        lattice = amp * rng.standard_normal((ny, nx))
        rows = _interpolate_rows(lattice, iy, wy)  # (n, nx)
        out = out + _interpolate_rows(rows.T, ix, wx).T
        total += amp * amp
    # A 1-D cubic B-spline of unit-variance white noise has a variance of about 0.48 (0.23 in 2-D).
    return (out * (1.0 / math.sqrt(0.23 * total))).astype(np.float32)


def smooth_noise_1d(
    rng: np.random.Generator, grid: int, cell_px: int, scale_cells: float
) -> np.ndarray:
    """1-D version of :func:`smooth_noise` with one octave, shape (grid*cell_px,)."""
    index, weight, n_nodes = bspline_taps(
        grid * cell_px, cell_px, grid, scale_cells, float(rng.uniform(1.0, 2.0))
    )
    lattice = rng.standard_normal(size=(n_nodes,)).astype(np.float32)[:, None]
    out = _interpolate_rows(lattice, index, weight)[:, 0]
    return (out * (1.0 / math.sqrt(0.48))).astype(np.float32)


@dataclass(frozen=True)
class Curve:
    """A gently meandering line: offset ``sum a*(sin(k*u+p) - sin(p))`` from a straight axis."""

    x0: float
    y0: float
    angle: float
    amps: tuple[float, ...]
    freqs: tuple[float, ...]
    phases: tuple[float, ...]
    width: float

    def offset(self, x: Any, y: Any, exact: bool = True) -> tuple[Any, Any]:
        """Distance along the axis and approximate signed distance from the curve.

        ``x`` and ``y`` broadcast against each other (e.g. a row and a column of pixel
        coordinates). With ``exact=False`` the slope correction is skipped (fine for
        low-amplitude curves).
        """
        s, c = P.sincos(self.angle)
        dx, dy = x - self.x0, y - self.y0
        u = dx * c + dy * s
        v = dy * c - dx * s
        slope: Any = 1.0
        for a, k, p in zip(self.amps, self.freqs, self.phases, strict=True):
            arg = (dx * (c * k) + p) + dy * (s * k)
            sin_arg, cos_arg = P.sincos(arg)
            v = v - a * sin_arg + a * P.sin(p)
            if exact:
                slope = slope + (a * k * cos_arg) ** 2
        return u, (v / np.sqrt(slope) if exact else v)

    def points(self, g: int, step: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points along the curve inside the area and the local tangent angle at each."""
        u = np.arange(-1.5 * g, 1.5 * g, step)
        f, fp = np.zeros_like(u), np.zeros_like(u)
        for a, k, p in zip(self.amps, self.freqs, self.phases, strict=True):
            sin_ku, cos_ku = P.sincos(k * u + p)
            f += a * (sin_ku - P.sin(p))
            fp += a * k * cos_ku
        s, c = P.sincos(self.angle)
        x, y = self.x0 + u * c - f * s, self.y0 + u * s + f * c
        keep = (x >= 0) & (x < g) & (y >= 0) & (y < g)
        return x[keep], y[keep], self.angle + P.atan(fp[keep])


@dataclass(frozen=True)
class Geometry:
    """Scalar (resolution independent) description of an area's large-scale layout."""

    season: str
    water_mode: str
    town: tuple[float, float]
    town_radius: float
    coast_side: str | None
    coast_depth: float
    river: Curve | None
    roads: tuple[Curve, ...]
    street_angle: float
    street_spacing: float
    lakes: tuple[tuple[float, float, float, float, float], ...]


def inward(side: str | None, x: float, y: float, g: int) -> float:
    """Distance of a point from the area edge on ``side`` (infinite without a coast)."""
    return {"north": y, "south": g - y, "west": x, "east": g - x}.get(side or "", math.inf)


def _river(
    rng: np.random.Generator,
    water_mode: str,
    side: str | None,
    anchor: Any,
) -> tuple[Curve | None, float]:
    """The river (None on a plain coast) and its direction; ``anchor(angle)`` draws the point it
    passes through."""
    river_angle = float(rng.uniform(0, math.pi))
    if water_mode == "coast":
        return None, river_angle
    if water_mode == "estuary":
        base = math.pi / 2 if side in ("north", "south") else 0.0
        river_angle = base + float(rng.uniform(-0.35, 0.35))
    x0, y0 = anchor(river_angle)
    river = Curve(
        x0,
        y0,
        river_angle,
        (float(rng.uniform(0.15, 0.4)), float(rng.uniform(0.03, 0.1))),
        (
            2 * math.pi / float(rng.uniform(2.5, 4.5)),
            2 * math.pi / float(rng.uniform(0.8, 1.4)),
        ),
        tuple(float(p) for p in rng.uniform(0, 2 * math.pi, size=2)),
        float(rng.uniform(0.09, 0.15)),
    )
    return river, river_angle


def _roads(
    rng: np.random.Generator, tx: float, ty: float, river_angle: float, n_roads: int
) -> tuple[Curve, ...]:
    """``n_roads`` main roads through the town centre, spread in angle."""
    gap = math.pi / n_roads
    # Keep roads at least ~20 degrees away from the river's direction.
    theta0 = river_angle + gap / 2 + float(rng.uniform(-1, 1)) * max(0.0, gap / 2 - 0.35)
    return tuple(
        Curve(
            tx,
            ty,
            theta0 + k * gap + float(np.clip(rng.normal(0, 0.05), -0.05, 0.05)),
            (float(rng.uniform(0.03, 0.18)),),
            (2 * math.pi / float(rng.uniform(3.0, 6.0)),),
            (float(rng.uniform(0, 2 * math.pi)),),
            0.055,
        )
        for k in range(n_roads)
    )


def _lakes(
    rng: np.random.Generator,
    g: int,
    span: tuple[float, float],
    town: tuple[float, float],
    radius: float,
    side: str | None,
    depth: float,
    river: Curve | None,
    roads: tuple[Curve, ...],
) -> tuple[tuple[float, float, float, float, float], ...]:
    """Lakes with centres uniform over ``span`` on both axes, clear of the town, the sea, the
    river, the roads and each other."""
    tx, ty = town
    lakes: list[tuple[float, float, float, float, float]] = []
    for _ in range(int(rng.integers(0, 2 + g * g // 25))):
        for _ in range(20):
            lx, ly = (float(v) for v in rng.uniform(span[0], span[1], size=2))
            ra, rb = (float(v) for v in rng.uniform(0.22, 0.5, size=2))
            ang = float(rng.uniform(0, math.pi))
            rr = max(ra, rb)
            ok = P.hypot(lx - tx, ly - ty) > radius * 1.1 + rr
            ok &= inward(side, lx, ly, g) > depth + rr + 0.3
            ok &= river is None or abs(float(river.offset(lx, ly)[1])) > rr + 0.3
            ok &= all(abs(float(r.offset(lx, ly)[1])) > rr + 0.15 for r in roads)
            ok &= all(P.hypot(lx - o[0], ly - o[1]) > rr + 0.6 for o in lakes)
            if ok:
                lakes.append((lx, ly, ra, rb, ang))
                break
    return tuple(lakes)


def _waters_and_roads(
    rng: np.random.Generator,
    g: int,
    parts: tuple[str, str, tuple[float, float], float, str | None, float],
    anchor: Any,
    min_roads: int,
    lake_span: tuple[float, float],
) -> Geometry:
    """The rest of a layout once season, water mode, town, radius and coast are drawn: the river
    (through ``anchor(angle)``), ``min_roads`` or one more roads, the lakes, the street layout."""
    season, water_mode, town, radius, side, depth = parts
    river, river_angle = _river(rng, water_mode, side, anchor)
    roads = _roads(rng, town[0], town[1], river_angle, min_roads + int(rng.integers(0, 2)))
    lakes = _lakes(rng, g, lake_span, town, radius, side, depth, river, roads)
    return Geometry(
        season,
        water_mode,
        town,
        radius,
        side,
        depth,
        river,
        roads,
        roads[0].angle,
        float(rng.uniform(0.22, 0.3)),
        lakes,
    )


def sample_geometry(rng: np.random.Generator, g: int) -> Geometry:
    """Draw the scalar layout of an area.

    Args:
        rng: Layout generator (seeded from ``(seed, grid)`` only).
        g: Area side length in cells.

    Returns:
        The area's :class:`Geometry`.
    """
    season = R.SEASONS[int(rng.integers(len(R.SEASONS)))]
    water_mode = ("river", "coast", "estuary")[int(rng.choice(3, p=[0.4, 0.3, 0.3]))]
    side = None if water_mode == "river" else _SIDES[int(rng.integers(4))]
    depth = float(rng.uniform(0.12, 0.22) * g) if side else 0.0
    for _ in range(50):
        tx, ty = (float(v) for v in rng.uniform(0.22 * g, 0.78 * g, size=2))
        if inward(side, tx, ty, g) > depth + 0.9:
            break
    else:  # push the town inland, as far as the area allows
        need = min(depth + 0.9, g - 0.3)
        if side == "north":
            ty = need
        elif side == "south":
            ty = g - need
        elif side == "west":
            tx = need
        else:
            tx = g - need
    radius = float(rng.uniform(0.2, 0.28) * g)

    def beside_town(angle: float) -> tuple[float, float]:
        d = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.25, 1.0))
        sin_a, cos_a = P.sincos(angle)
        return tx - d * sin_a, ty + d * cos_a

    parts = (season, water_mode, (tx, ty), radius, side, depth)
    return _waters_and_roads(rng, g, parts, beside_town, 2 + int(g >= 8), (0.5, g - 0.5))


def sample_window_geometry(rng: np.random.Generator, g: int) -> Geometry:
    """Draw the layout of a ``g x g`` window of a larger, continuous world (world v2).

    Nothing is tied to the window's frame, so no cell position is special: the town centre is
    uniform over a square reaching ``0.75 g`` beyond every edge (so most windows show only its
    outskirts, roads or nothing of it), the coastline is a half-plane whose line lies uniformly
    within a window's width of the edge on its side (so, averaged over the four sides, every
    cell is sea with the same probability), the river passes through a point uniform over the window
    and half a window around it, and lake centres are uniform over the window and one cell
    beyond. What remains are cues *relative* to the agent: roads lead to the town, density
    rises toward it, the shore, the river's course.

    Args:
        rng: Layout generator.
        g: Window side length in cells.
    """
    season = R.SEASONS[int(rng.integers(len(R.SEASONS)))]
    water_mode = ("river", "coast", "estuary")[int(rng.choice(3, p=[0.4, 0.3, 0.3]))]
    side = None if water_mode == "river" else _SIDES[int(rng.integers(4))]
    # The coastline lies uniformly within a window's width on either side of the far edge's
    # opposite: in half the coastal windows the sea stays out of view. For a cell at inward
    # distance d, P(sea) = (g - d) / 2g, and the opposite side gives d / 2g: averaged over the
    # four sides every cell is sea with probability 1/4, wherever it is.
    depth = float(rng.uniform(-g, g)) if side else 0.0
    margin = 0.75 * g
    for _ in range(50):
        tx, ty = (float(v) for v in rng.uniform(-margin, g + margin, size=2))
        if inward(side, tx, ty, g) > depth + 0.9:
            break
    radius = float(rng.uniform(0.2, 0.28) * min(g, 8))

    def anywhere(angle: float) -> tuple[float, float]:
        rx, ry = (float(v) for v in rng.uniform(-0.25 * g, 1.25 * g, size=2))
        return rx, ry

    parts = (season, water_mode, (tx, ty), radius, side, depth)
    return _waters_and_roads(rng, g, parts, anywhere, 3, (-1.0, g + 1.0))


def bbox(mask: np.ndarray, pad: int) -> tuple[slice, slice]:
    """Bounding box (rows, cols) of a mask, padded; empty slices if the mask is empty."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return slice(0, 0), slice(0, 0)
    n = mask.shape[0]
    return (
        slice(max(0, rows[0] - pad), min(n, rows[-1] + pad + 1)),
        slice(max(0, cols[0] - pad), min(n, cols[-1] + pad + 1)),
    )


def curve_band(
    curve: Curve,
    half_w: float,
    g: int,
    cell_px: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixels within ``half_w`` of a gently curving line, found without a full-image pass.

    Returns:
        Row and column indices of the pixels, and their (u, offset) in the curve's frame.
    """
    n = g * cell_px
    x, y, _ = curve.points(g, step=0.25 / cell_px)
    empty = np.zeros(0, np.int64)
    if x.size < 2:
        return empty, empty, empty.astype(float), empty.astype(float)
    sin_c, cos_c = P.sincos(curve.angle)
    across_cols = abs(cos_c) >= abs(sin_c)
    a, b = (x, y) if across_cols else (y, x)
    order = np.argsort(a, kind="stable")
    a, b = a[order], b[order]
    centres = (np.arange(n) + 0.5) / cell_px
    idx_a = np.flatnonzero((centres >= a[0]) & (centres <= a[-1]))
    b_mid = P.interp(centres[idx_a], a, b)
    reach = math.ceil(half_w * cell_px * 2.6) + 1
    idx_b = np.floor(b_mid * cell_px).astype(np.int64)[:, None] + np.arange(-reach, reach + 1)
    idx_a2 = np.broadcast_to(idx_a[:, None], idx_b.shape)
    ok = (idx_b >= 0) & (idx_b < n)
    rows, cols = (idx_b[ok], idx_a2[ok]) if across_cols else (idx_a2[ok], idx_b[ok])
    u, off = curve.offset((cols + 0.5) / cell_px, (rows + 0.5) / cell_px, exact=False)
    keep = np.abs(off) < half_w
    return rows[keep], cols[keep], u[keep], off[keep]


def rasterise(
    geo: Geometry,
    rng: np.random.Generator,
    g: int,
    cell_px: int,
) -> tuple[R.Layers, dict[str, Any]]:
    """Turn the scalar geometry into per-pixel layers.

    Args:
        geo: The area's layout.
        rng: The layout generator, continued after :func:`sample_geometry`.
        g: Area side length in cells.
        cell_px: Pixels per cell.

    Returns:
        The layers, and a dict of extra per-pixel masks and scalars used for the semantics
        (``river``, ``lake``, ``street``, ``bridge``, ``crop``, ``sea``, ``shore``, ...).
    """
    n = g * cell_px
    c = ((np.arange(n) + 0.5) / cell_px).astype(np.float32)
    X, Y = c[None, :], c[:, None]
    tx, ty = geo.town
    town_noise = smooth_noise(rng, g, cell_px, 1.0, 2)
    forest_noise = smooth_noise(rng, g, cell_px, 2.0, 3)
    lake_noise = smooth_noise(rng, g, cell_px, 0.3, 1)

    r2 = (X - tx) ** 2 + (Y - ty) ** 2
    falloff = P.pow(r2 * (1 / (geo.town_radius * geo.town_radius)), 0.6)
    density = P.exp(0.3 * town_noise - falloff).astype(np.float32)
    np.minimum(density, 1.0, out=density)
    depth = np.zeros((n, n), np.float32)

    # Sea and beach: the shore is a wobbly line parallel to one edge.
    sea = np.zeros((n, n), bool)
    beach = np.zeros((n, n), bool)
    shore: np.ndarray | None = None
    if geo.coast_side is not None:
        wob = 0.3 * smooth_noise_1d(rng, g, cell_px, 1.2) + 0.08 * smooth_noise_1d(
            rng, g, cell_px, 0.4
        )
        bound = geo.coast_depth + wob
        inland = c if geo.coast_side in ("north", "west") else g - c
        if geo.coast_side in ("north", "south"):
            shore = inland[:, None] - bound[None, :]
        else:
            shore = inland[None, :] - bound[:, None]
        sea = shore < 0
        beach = (shore >= 0) & (shore < 0.07)
        depth = np.clip(shore * (-1 / 0.6), 0, 1)

    river = np.zeros((n, n), bool)
    if geo.river is not None:
        u_r, off_r = geo.river.offset(X, Y)
        half = (geo.river.width / 2) * (1 + 0.15 * P.sin(0.9 * u_r))
        if shore is not None:  # widen into an estuary near the sea
            half *= 1 + 2.5 * np.clip(1 - shore, 0, 1) ** 2
        dist = np.abs(off_r) / half
        river = dist < 1
        depth = np.maximum(depth, 1 - np.minimum(dist, 1))

    lake = np.zeros((n, n), bool)
    for lx, ly, ra, rb, ang in geo.lakes:
        e = max(ra, rb) * 1.4
        ys = slice(max(0, int((ly - e) * cell_px)), min(n, int((ly + e) * cell_px) + 1))
        xs = slice(max(0, int((lx - e) * cell_px)), min(n, int((lx + e) * cell_px) + 1))
        dx, dy = X[:, xs] - lx, Y[ys] - ly
        sin_l, cos_l = P.sincos(ang)
        a = dx * cos_l + dy * sin_l
        b = dy * cos_l - dx * sin_l
        rho = np.sqrt((a / ra) ** 2 + (b / rb) ** 2) + 0.2 * lake_noise[ys, xs]
        lake[ys, xs] |= rho < 1
        depth[ys, xs] = np.maximum(depth[ys, xs], np.clip(1 - rho, 0, 1))
    water = (river | lake) & ~sea

    # Main roads radiate from the town centre, with dashed centre lines.
    half_w = max(geo.roads[0].width / 2, 1.0 / cell_px)
    road = np.zeros((n, n), bool)
    centre_line = np.zeros((n, n), bool)
    for rd in geo.roads:
        rr, cc, u, off = curve_band(rd, half_w, g, cell_px)
        road[rr, cc] = True
        dash = (np.abs(off) < 0.5 / cell_px) & (P.sin(u * (2 * P.PI / 0.07)) > 0)
        centre_line[rr[dash], cc[dash]] = True
    road &= ~sea
    bridge = road & water

    # Forest (kept out of town) and the field patchwork of strips cut into rectangles.
    coverage = float(rng.uniform(0.15, 0.35))
    forest = (forest_noise - 2.5 * np.maximum(density - 0.12, 0)) > float(ndtri(1 - coverage))
    f_ang = geo.roads[int(rng.integers(len(geo.roads)))].angle + float(rng.normal(0, 0.1))
    fs, fc = P.sincos(f_ang)
    ext = 0.75 * g + 1.0
    n_strips = int(2 * ext / 0.3) + 2
    widths = rng.uniform(0.3, 0.75, n_strips)
    ends = -ext + np.cumsum(widths)
    starts = (ends - widths).astype(np.float32)
    lengths = rng.uniform(0.3, 0.8, n_strips).astype(np.float32)
    offs = (rng.uniform(0, 1, n_strips) * lengths + ext).astype(np.float32)
    n_j = int((2 * ext + 1.0) / 0.3) + 2
    n_fields = n_strips * n_j
    crop_table = rng.choice(6, size=n_fields, p=[0.28, 0.2, 0.18, 0.15, 0.12, 0.07])
    row_dir = rng.random(n_fields) < 0.5
    field_shade = rng.uniform(-0.07, 0.07, n_fields).astype(np.float32)
    hedged = rng.random(n_fields) < 0.45
    inv_len = (1 / lengths).astype(np.float32)
    # Strip index by table look-up at 0.005-cell resolution (much faster than searchsorted);
    # every in-area coordinate maps inside the tables, so no clipping is needed.
    strip_lut = np.minimum(
        np.searchsorted(ends, -ext + 0.005 * np.arange(int(400 * ext) + 2)), n_strips - 1
    ).astype(np.int32)

    def field_at(uu: Any, vv: Any) -> tuple[Any, Any, Any]:
        i = np.take(strip_lut, ((uu + ext) * 200).astype(np.int32))
        length = np.take(lengths, i)
        q = (vv + np.take(offs, i)) * np.take(inv_len, i)
        jf = np.floor(q)
        return i * n_j + jf.astype(np.int32), uu - np.take(starts, i), (q - jf) * length

    uf = (X - g / 2) * fc + (Y - g / 2) * fs
    vf = (Y - g / 2) * fc - (X - g / 2) * fs
    fid, fu, fv = field_at(uf, vf)
    urban = density > 0.38 + 0.04 * town_noise
    open_land = ~(forest | urban | water | sea | beach)

    # One or two fields of a distinctive crop per area (rapeseed / lavender).
    n_special = 0
    for _ in range(1 + g * g // 30):
        for _ in range(30):
            px, py = rng.uniform(0.3, g - 0.3, size=2)
            if open_land[int(py * cell_px), int(px * cell_px)]:
                pu = (px - g / 2) * fc + (py - g / 2) * fs
                pv = (py - g / 2) * fc - (px - g / 2) * fs
                sid = int(field_at(np.array([pu]), np.array([pv]))[0][0])
                crop_table[sid] = R.SPECIAL_CROPS[int(rng.integers(2))]
                n_special += 1
                break
    crop = crop_table[fid]
    label = np.where(crop == R.PASTURE, np.uint8(R.GRASS), np.uint8(R.FIELD))
    for mask, cls in (
        (forest, R.FOREST),
        (urban, R.URBAN),
        (water, R.WATER),
        (beach, R.BEACH),
        (sea, R.SEA),
    ):
        label[mask] = cls

    # Street grid and building plots, aligned with the first main road.
    sa, ca = P.sincos(geo.street_angle)
    ut = (X - tx) * ca + (Y - ty) * sa
    vt = (Y - ty) * ca - (X - tx) * sa
    sp = geo.street_spacing
    street = np.zeros((n, n), bool)
    tb = bbox(density > 0.4, 2)
    tu, tv = ut[tb] * (1 / sp), vt[tb] * (1 / sp)
    near = np.minimum(np.abs(tu - np.rint(tu)), np.abs(tv - np.rint(tv))) * sp
    street[tb] = (near < max(0.02, 0.7 / cell_px)) & (density[tb] > 0.4)
    street &= ~(road | water | sea | beach)

    ps = sp / 2
    # Enough plots to reach every pixel from the town centre (world v2's town may lie outside
    # the area; for world v1's, inside it, the first term is always the larger).
    reach = max(P.hypot(cx - tx, cy - ty) for cx in (0.0, g) for cy in (0.0, g))
    m_half = max(int(g * 1.5 / ps) + 2, int(reach / ps) + 2)
    side = 2 * m_half + 1
    ia = np.floor(ut * (1 / ps)).astype(np.int32) + m_half
    ib = np.floor(vt * (1 / ps)).astype(np.int32) + m_half
    pid = ia * side + ib
    pc = (np.arange(side) - m_half + 0.5) * ps
    pu, pv = pc[:, None], pc[None, :]
    # Plot centres in pixels; only plots whose centre lies in the area can hold a building.
    px = ((tx + pu * ca - pv * sa) * cell_px).astype(np.int64).ravel()
    py = ((ty + pu * sa + pv * ca) * cell_px).astype(np.int64).ravel()
    live = np.flatnonzero((px >= 0) & (px < n) & (py >= 0) & (py < n))
    qx, qy = px[live], py[live]
    d_plot = np.zeros(side * side, np.float32)
    d_plot[live] = density[qy, qx]
    road_dist = np.min(
        [
            np.abs(rd.offset((qx + 0.5) / cell_px, (qy + 0.5) / cell_px, False)[1])
            for rd in geo.roads
        ],
        axis=0,
    )
    ribbon = 0.3 * P.exp(-((road_dist / 0.1) ** 2)) * np.minimum(1, 3 * d_plot[live])
    prob = np.zeros(side * side)
    prob[live] = np.minimum(0.95 * (d_plot[live] / 0.6) ** 2, 0.95) + ribbon
    blocked = np.isin(label[qy, qx], (R.WATER, R.SEA, R.BEACH, R.FOREST))
    prob[live[blocked | (road_dist < 0.07) | street[qy, qx]]] = 0
    occupied = rng.random(side * side) < prob
    margins = rng.uniform(0.08, 0.3, (4, side * side)) * (1.15 - 0.85 * d_plot)
    roof_col = rng.integers(0, R.N_ROOF_COLOURS, side * side)
    # Empty town plots become lawns, garden trees or paving (more paving in the centre).
    plot_kind = np.where(occupied, 0, np.where(rng.random(side * side) < 1.25 - d_plot, 1, 2))
    plot_kind[(plot_kind == 1) & (rng.random(side * side) < 0.3)] = 3
    cand = np.nonzero(occupied[pid])
    p_c = pid[cand]
    fa = ut[cand] * (1 / ps) - (ia[cand] - m_half)
    fb = vt[cand] * (1 / ps) - (ib[cand] - m_half)
    m0, m1, m2, m3 = margins[:, p_c]
    inside = (fa > m0) & (fa < 1 - m1) & (fb > m2) & (fb < 1 - m3)
    inside &= ~np.isin(label[cand], (R.WATER, R.SEA, R.BEACH)) & ~road[cand] & ~street[cand]
    ry, rx = cand[0][inside], cand[1][inside]
    roof = np.zeros((n, n), bool)
    roof[ry, rx] = True
    along_a = (1 - m0 - m1) > (1 - m2 - m3)
    ridge = np.where(along_a, fb > (m2 + 1 - m3) / 2, fa > (m0 + 1 - m1) / 2)[inside]

    # Materials and geometric shading (field rows, hedges, roof ridges).
    to_mat = np.array(
        [R.M_GRASS, R.M_GRASS, R.M_FOREST, R.M_URBAN, R.M_WATER, R.M_SEA, R.M_BEACH, R.M_ROAD],
        np.uint8,
    )
    farm = label <= R.FIELD
    material = np.where(farm, (crop + R.M_CROP).astype(np.uint8), to_mat[label])
    period = max(2.2 / cell_px, 0.04)
    row_amp = np.array([0.0, 0.07, 0.06, 0.11, 0.05, 0.08, 0.06, 0.09], np.float32)
    rows = P.sin(np.where(row_dir[fid], fu, fv) * (2 * P.PI / period)).astype(np.float32)
    shade = np.where(farm, field_shade[fid] + row_amp[crop] * rows, np.float32(0))
    hw = max(0.012, 0.8 / cell_px)
    border = farm & ((fu < hw) | (fv < hw))
    hedge = hedged[fid]
    material[border & hedge] = R.M_HEDGE
    shade[border & ~hedge] -= 0.1
    yard = plot_kind[pid[tb]]
    town = label[tb] == R.URBAN
    material[tb][town & (yard == 1)] = R.M_GRASS
    material[tb][town & (yard == 3)] = R.M_HEDGE
    material[road] = R.M_ROAD
    material[street] = R.M_STREET
    material[centre_line & road & ~bridge] = R.M_LINE
    material[bridge] = R.M_BRIDGE
    label[road | street] = R.ROAD
    material[ry, rx] = R.M_ROOF + roof_col[p_c[inside]]
    shade[ry, rx] = np.where(ridge, 0.1, -0.08)

    layers = R.Layers(label, material, shade, depth.astype(np.float32), roof, density)
    extras = {
        "river": river & ~sea,
        "lake": lake & ~sea,
        "street": street,
        "bridge": bridge,
        "crop": crop,
        "sea": sea,
        "shore": shore,
        "field_angle": f_ang,
        "special_fields": n_special,
    }
    return layers, extras
