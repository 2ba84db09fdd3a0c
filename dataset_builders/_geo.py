"""GeoTIFF reading and cell footprints for the real-data builders (rasterio, shapely, pyproj).

Rules (recorded in every manifest that uses them, see ``docs/datasets.md``):

* **Bands.** Bands tagged red, green and blue are used in that order; otherwise the first three
  bands; a file with one or two bands is read as grey (band 1 repeated three times). A band tagged
  alpha marks pixels with alpha 0 as no-data.
* **dtype.** ``uint8`` is used as is. Any other dtype (``uint16``, ``int16``, ``float32``...) is
  rescaled per band by a linear stretch from its 2nd to its 98th percentile onto 0..255 (clipped,
  rounded), percentiles taken over the valid pixels of every 4th row and column; a band whose two
  percentiles are equal maps to 0.
* **No-data.** A pixel is no-data when every used band equals the file's ``nodata`` value, or it
  is NaN, or masked by alpha, or after conversion it is pure black (0, 0, 0) or pure white
  (255, 255, 255).
* **Footprints.** A cell's footprint is the polygon of its four corners through the area's affine
  transform, in the source CRS (rounded to 1 mm for metric CRSs) and in lon/lat (EPSG:4326,
  x = lon, y = lat, rounded to 1e-7 degrees) through pyproj.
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


def _select_bands(colorinterp: tuple[Any, ...], count: int) -> tuple[list[int], int | None]:
    """1-based band indexes to use as R, G, B, and the alpha band if any."""
    names = [getattr(ci, "name", str(ci)).lower() for ci in colorinterp]
    alpha = names.index("alpha") + 1 if "alpha" in names else None
    if all(c in names for c in ("red", "green", "blue")):
        return [names.index(c) + 1 for c in ("red", "green", "blue")], alpha
    if count >= 3:
        return [1, 2, 3], alpha
    return [1, 1, 1], alpha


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


def read_raster(data: bytes, name: str) -> Raster:
    """Decode a GeoTIFF (or any raster GDAL reads) from bytes.

    Raises:
        SceneError: The bytes are not an image, or its pixels cannot be read (truncated).
    """
    from rasterio.errors import RasterioError

    memfile, ds = _open(data, name)
    try:
        with memfile, ds:
            indexes, alpha = _select_bands(tuple(ds.colorinterp), ds.count)
            wanted = sorted(set(indexes) | ({alpha} if alpha else set()))
            try:
                stack = ds.read(indexes=wanted)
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
    if np.issubdtype(bands[0].dtype, np.floating):
        for band in bands:
            nodata |= np.isnan(band)
    if alpha:
        nodata |= stack[wanted.index(alpha)] == 0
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
    # pure black / pure white: OR / AND of the bands (much faster than reducing (H, W, 3))
    low, high = out[0].copy(), out[0].copy()
    for band in out[1:]:
        np.bitwise_or(low, band, out=low)
        np.bitwise_and(high, band, out=high)
    nodata |= (low == 0) | (high == 255)
    out = [np.ascontiguousarray(band) for band in out]
    return Raster(out, nodata, crs, transform, dtype, count, indexes, rescale)


def read_mask(data: bytes, name: str) -> np.ndarray:
    """A building map (GeoTIFF or PNG): band 1 above 127 is building. ``(H, W)`` bool."""
    from rasterio.errors import RasterioError

    memfile, ds = _open(data, name)
    with memfile, ds:
        try:
            band = ds.read(1)
        except (RasterioError, ValueError) as exc:
            raise SceneError(
                f"{name}: its pixels cannot be read (truncated or corrupt file)", _why(exc)
            ) from None
    return np.asarray(band > 127)


@lru_cache(maxsize=16)
def _to_lonlat(crs: str) -> Any:
    from pyproj import Transformer

    return Transformer.from_crs(crs, "EPSG:4326", always_xy=True)


def _is_geographic(crs: str) -> bool:
    from pyproj import CRS

    return bool(CRS.from_user_input(crs).is_geographic)


def cell_footprints(
    transform: tuple[float, ...], crs: str | None, rows: int, cols: int, cell_px: int
) -> list[dict[str, str | None]]:
    """Row-major footprints of each cell: WKT in the source CRS and in lon/lat."""
    from shapely import Polygon, to_wkt

    a, b, c, d, e, f = transform
    geographic = crs is not None and _is_geographic(crs)
    digits = 7 if geographic else 3
    out: list[dict[str, str | None]] = []
    for r in range(rows):
        for col in range(cols):
            px = [col * cell_px, (col + 1) * cell_px, (col + 1) * cell_px, col * cell_px]
            py = [r * cell_px, r * cell_px, (r + 1) * cell_px, (r + 1) * cell_px]
            xs = [a * x + b * y + c for x, y in zip(px, py, strict=True)]
            ys = [d * x + e * y + f for x, y in zip(px, py, strict=True)]
            src = Polygon(zip(xs, ys, strict=True))
            record: dict[str, str | None] = {
                "footprint": to_wkt(src, rounding_precision=digits, trim=True),
                "footprint_lonlat": None,
            }
            if crs is not None:
                lon, lat = _to_lonlat(crs).transform(xs, ys)
                record["footprint_lonlat"] = to_wkt(
                    Polygon(zip(lon, lat, strict=True)), rounding_precision=7, trim=True
                )
            out.append(record)
    return out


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
