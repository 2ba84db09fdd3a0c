"""GeoTIFF reading and cell footprints for the real-data builders (rasterio, shapely, pyproj).

Rules (recorded in every manifest that uses them, see ``docs/datasets.md``):

* **Bands.** A single paletted band is expanded through its colour map to red, green and blue
  (palette entries with alpha 0 are no-data). Otherwise bands tagged red, green and blue are used
  in that order; else the first three bands; a file with one or two bands is read as grey (band 1
  repeated three times). A band tagged alpha marks pixels with alpha 0 as no-data.
* **dtype.** ``uint8`` is used as is. Any other dtype (``uint16``, ``int16``, ``float32``...) is
  rescaled per band by a linear stretch from its 2nd to its 98th percentile onto 0..255 (clipped,
  rounded), percentiles taken over the valid pixels of every 4th row and column; a band whose two
  percentiles are equal maps to 0.
* **No-data.** A pixel is no-data when every used band equals the file's ``nodata`` value, or it
  is NaN, or masked by alpha, or in the source values it is pure black (0 in every band) or pure
  white (the dtype's maximum in every band, integer dtypes). Pixels that the stretch saturates
  are valid pixels.
* **Maps.** A building map's band 1 is read as 0/1 when its largest value is 1 (building = 1),
  as 0/1 with an ignore value when it holds 0, 1 and one other value (a border of 255: not a
  building), else as 0/255 (building = above 127); the encoding found is recorded.
* **Footprints.** A cell's footprint is the polygon of its four corners through the area's affine
  transform, in the source CRS (rounded to 1 mm for metric CRSs) and in lon/lat (EPSG:4326,
  x = lon, y = lat, rounded to 1e-7 degrees) through pyproj. A file without a CRS has no
  footprints (None) and a warning.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from agl_bench.dataset_builders._common import SceneError

RESCALE_RULE = "per-band linear stretch p2..p98 -> 0..255 (valid pixels, every 4th row/col)"
PERCENTILES = (2.0, 98.0)


@dataclass
class Raster:
    """An image converted to three ``(H, W)`` uint8 bands (R, G, B; the same array three times
    for grey) with its no-data mask and georeferencing."""

    bands: list[np.ndarray]
    nodata: np.ndarray
    crs: str | None
    transform: tuple[float, float, float, float, float, float]
    dtype: str
    band_count: int
    used_bands: list[int]
    rescale: dict[str, Any] | None
    band_rule: str = "bands 1-3"

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.bands[0].shape
        return int(h), int(w)

    def pil(self) -> Any:
        """The RGB image as a Pillow image (interleaved in C, no ``(H, W, 3)`` array copy)."""
        from PIL import Image

        h, w = self.shape
        layers = [Image.frombuffer("L", (w, h), band, "raw", "L", 0, 1) for band in self.bands]
        return Image.merge("RGB", layers)


def _why(exc: BaseException) -> str:
    """The library's message, including the cause rasterio chains to a failed read."""
    cause = exc.__cause__ or exc.__context__
    return f"{exc} ({cause})" if cause is not None else str(exc)


def _open(data: bytes, name: str) -> Any:
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioError

    memfile = rasterio.MemoryFile(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)  # PNG maps: no CRS, fine
            return memfile, memfile.open()
    except RasterioError as exc:
        memfile.close()
        raise SceneError(f"{name} is not a readable raster image", str(exc)) from None


def _select_bands(colorinterp: tuple[Any, ...], count: int) -> tuple[list[int], int | None, str]:
    """1-based band indexes to use as R, G, B, the alpha band if any, and the rule applied."""
    names = [getattr(ci, "name", str(ci)).lower() for ci in colorinterp]
    alpha = names.index("alpha") + 1 if "alpha" in names else None
    if names and names[0] == "palette":
        return [1], None, "palette"
    if all(c in names for c in ("red", "green", "blue")):
        return [names.index(c) + 1 for c in ("red", "green", "blue")], alpha, "rgb tags"
    if count >= 3:
        return [1, 2, 3], alpha, "bands 1-3"
    return [1, 1, 1], alpha, "grey"


def _stretch(band: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, float, float]:
    sample = band[::4, ::4][valid[::4, ::4]]
    if sample.size == 0:
        return np.zeros(band.shape, dtype=np.uint8), 0.0, 0.0
    low, high = (float(v) for v in np.percentile(sample.astype(np.float64), PERCENTILES))
    if high <= low:
        return np.zeros(band.shape, dtype=np.uint8), low, high
    scaled = (band.astype(np.float32) - np.float32(low)) * np.float32(255.0 / (high - low))
    scaled = np.nan_to_num(scaled, nan=0.0)
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8), low, high


def _expand_palette(
    index: np.ndarray, colormap: dict[int, tuple[int, ...]]
) -> tuple[list[np.ndarray], np.ndarray]:
    """Palette indexes to R, G, B uint8 bands and the mask of alpha-0 entries."""
    size = max(int(index.max()) + 1, max(colormap, default=0) + 1)
    lut = np.zeros((size, 4), dtype=np.uint8)
    lut[:, 3] = 255
    for key, rgba in colormap.items():
        lut[int(key), : len(rgba)] = rgba
    flat = index.astype(np.intp, copy=False)
    bands = [np.ascontiguousarray(lut[:, c][flat]) for c in range(3)]
    return bands, lut[:, 3][flat] == 0


def _extremes(bands: list[np.ndarray]) -> np.ndarray:
    """Pixels pure black (0 in every band) or pure white (the dtype's maximum in every band, for
    integer dtypes): OR / AND of the bands, much faster than reducing ``(H, W, 3)``."""
    dtype = bands[0].dtype
    if not np.issubdtype(dtype, np.integer):
        out = np.ones(bands[0].shape, dtype=bool)
        for band in bands:
            out &= band == 0
        return out
    top = np.iinfo(dtype).max
    if np.issubdtype(dtype, np.signedinteger):  # no bitwise shortcut for signed values
        black = np.ones(bands[0].shape, dtype=bool)
        white = np.ones(bands[0].shape, dtype=bool)
        for band in bands:
            black &= band == 0
            white &= band == top
        return black | white
    low, high = bands[0].copy(), bands[0].copy()
    for band in bands[1:]:
        np.bitwise_or(low, band, out=low)
        np.bitwise_and(high, band, out=high)
    return (low == 0) | (high == top)


def read_raster(data: bytes, name: str) -> Raster:
    """Decode a GeoTIFF (or any raster GDAL reads) from bytes.

    Raises:
        SceneError: The bytes are not an image, or its pixels cannot be read (truncated).
    """
    from rasterio.errors import RasterioError

    memfile, ds = _open(data, name)
    colormap: dict[int, tuple[int, ...]] | None = None
    try:
        with memfile, ds:
            indexes, alpha, rule = _select_bands(tuple(ds.colorinterp), ds.count)
            wanted = sorted(set(indexes) | ({alpha} if alpha else set()))
            try:
                stack = ds.read(indexes=wanted)
                if rule == "palette":
                    colormap = ds.colormap(1)
            except (RasterioError, ValueError) as exc:
                raise SceneError(
                    f"{name}: its pixels cannot be read (truncated or corrupt file)", _why(exc)
                ) from None
            dtype = str(ds.dtypes[0])
            nodata_value = ds.nodata
            crs = ds.crs.to_string() if ds.crs else None
            t = ds.transform
            transform = (t.a, t.b, t.c, t.d, t.e, t.f)
            count = ds.count
    except SceneError:
        raise
    except (RasterioError, OSError) as exc:
        raise SceneError(f"{name} is not a readable raster image", str(exc)) from None
    bands = [stack[wanted.index(i)] for i in indexes]
    h, w = bands[0].shape
    nodata = np.zeros((h, w), dtype=bool)
    if nodata_value is not None and not np.isnan(nodata_value):
        same = np.ones((h, w), dtype=bool)
        for band in bands:
            same &= band == np.asarray(nodata_value).astype(band.dtype)
        nodata |= same
    if colormap is not None:
        bands, transparent = _expand_palette(bands[0], colormap)
        nodata |= transparent
    if np.issubdtype(bands[0].dtype, np.floating):
        for band in bands:
            nodata |= np.isnan(band)
    if alpha:
        nodata |= stack[wanted.index(alpha)] == 0
    nodata |= _extremes(bands)
    rescale: dict[str, Any] | None = None
    if bands[0].dtype == np.uint8:
        out = bands
    else:
        out, lows, highs = [], [], []
        cache: dict[int, tuple[np.ndarray, float, float]] = {}
        for index, band in zip(indexes, bands, strict=True):
            if index not in cache:
                cache[index] = _stretch(band, ~nodata)
            converted, low, high = cache[index]
            out.append(converted)
            lows.append(low)
            highs.append(high)
        rescale = {"rule": RESCALE_RULE, "low": lows, "high": highs}
    out = [np.ascontiguousarray(band) for band in out]
    return Raster(out, nodata, crs, transform, dtype, count, indexes, rescale, rule)


def mask_encoding(band: np.ndarray) -> tuple[np.ndarray, str]:
    """``(building, encoding)`` of a map's band 1: ``0/1`` when its values are 0 and 1
    (building = 1), ``0/1, ignore V`` when it holds 0, 1 and one more value V (an ignore border:
    not a building; before, such a map was read as 0/255 and only V counted), else ``0/255``
    (building = above 127)."""
    if band.dtype.kind in "ub" and band.dtype.itemsize <= 2:  # one pass, no sort of every pixel
        values = np.flatnonzero(np.bincount(band.ravel().astype(np.intp, copy=False)))
    else:
        values = np.unique(band)
    if band.size and values.max() == 1:
        return np.asarray(band == 1), "0/1"
    if 1 in values and len(values) == 3 and 0 in values:
        other = int(values[values > 1][0])
        return np.asarray(band == 1), f"0/1, ignore {other}"
    return np.asarray(band > 127), "0/255"


def read_mask(data: bytes, name: str) -> tuple[np.ndarray, str]:
    """A building map (GeoTIFF or PNG): ``(H, W)`` bool and its encoding
    (:func:`mask_encoding`)."""
    from rasterio.errors import RasterioError

    memfile, ds = _open(data, name)
    with memfile, ds:
        try:
            band = ds.read(1)
        except (RasterioError, ValueError) as exc:
            raise SceneError(
                f"{name}: its pixels cannot be read (truncated or corrupt file)", _why(exc)
            ) from None
    return mask_encoding(band)


@lru_cache(maxsize=16)
def _to_lonlat(crs: str) -> Any:
    from pyproj import Transformer

    return Transformer.from_crs(crs, "EPSG:4326", always_xy=True)


@lru_cache(maxsize=16)
def _is_geographic(crs: str) -> bool:
    from pyproj import CRS

    return bool(CRS.from_user_input(crs).is_geographic)


def cell_footprints(
    transform: tuple[float, ...], crs: str | None, rows: int, cols: int, cell_px: int
) -> list[dict[str, str | None]]:
    """Row-major footprints of each cell: WKT in the source CRS and in lon/lat; None for both
    without a CRS (pixel coordinates are no place). One pyproj call for every corner."""
    import shapely

    if crs is None:
        return [{"footprint": None, "footprint_lonlat": None} for _ in range(rows * cols)]
    a, b, c, d, e, f = transform
    digits = 7 if _is_geographic(crs) else 3
    # corners of every cell, (rows * cols, 4) pixel coordinates, clockwise from the top-left
    r, col = np.divmod(np.arange(rows * cols), cols)
    px = np.stack([col, col + 1, col + 1, col], axis=1).astype(np.float64) * cell_px
    py = np.stack([r, r, r + 1, r + 1], axis=1).astype(np.float64) * cell_px
    xs, ys = a * px + b * py + c, d * px + e * py + f
    lon, lat = _to_lonlat(crs).transform(xs.ravel(), ys.ravel())
    lonlat = np.stack([np.asarray(lon), np.asarray(lat)], axis=1).reshape(rows * cols, 4, 2)
    src = shapely.to_wkt(
        shapely.polygons(np.stack([xs, ys], axis=2)), rounding_precision=digits, trim=True
    )
    geo = shapely.to_wkt(shapely.polygons(lonlat), rounding_precision=7, trim=True)
    return [
        {"footprint": str(s_), "footprint_lonlat": str(g_)} for s_, g_ in zip(src, geo, strict=True)
    ]


def area_footprint_lonlat(
    transform: tuple[float, ...], crs: str | None, size_px: tuple[int, int]
) -> str | None:
    """The whole area's outline in lon/lat WKT, or None without a CRS."""
    if crs is None:
        return None
    from shapely import Polygon, to_wkt

    a, b, c, d, e, f = transform
    h, w = size_px
    px, py = [0, w, w, 0], [0, 0, h, h]
    xs = [a * x + b * y + c for x, y in zip(px, py, strict=True)]
    ys = [d * x + e * y + f for x, y in zip(px, py, strict=True)]
    lon, lat = _to_lonlat(crs).transform(xs, ys)
    return str(to_wkt(Polygon(zip(lon, lat, strict=True)), rounding_precision=7, trim=True))
