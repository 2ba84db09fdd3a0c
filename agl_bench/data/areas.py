"""Pixels of a manifest's areas: decode once, cut into cells, keep a small LRU cache.

Every file read is checked against the sha256 the manifest lists for it, so a tampered image
is refused at the moment it would change a result.
"""

from __future__ import annotations

import io
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from agl_bench.core.errors import ManifestError
from agl_bench.core.specs import Area
from agl_bench.data.io import sha256_bytes
from agl_bench.data.manifest import Manifest

ImageReader = Callable[[bytes, Path], np.ndarray]


def read_pil(data: bytes, path: Path) -> np.ndarray:
    """Decode PNG / JPEG / other Pillow formats into ``(H, W, 3)`` uint8 RGB."""
    try:
        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGB"), dtype=np.uint8)
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ManifestError(f"cannot decode image {path}: {exc}") from None


#: Readers by lower-case suffix; dataset builders may add their own (e.g. GeoTIFF).
READERS: dict[str, ImageReader] = {".png": read_pil, ".jpg": read_pil, ".jpeg": read_pil}


def read_image(manifest: Manifest, relpath: str) -> np.ndarray:
    """Read a manifest file as an RGB array, checking its sha256."""
    path = manifest.file(relpath)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ManifestError(
            f"{path} is listed in manifest {manifest.id} but missing; rebuild the manifest"
        ) from None
    expected = manifest.expected_sha256(relpath)
    if expected is not None and sha256_bytes(data) != expected:
        raise ManifestError(
            f"{path} does not match the sha256 in its manifest: it changed after the build; "
            f"run `agl-bench verify {manifest.path}` and rebuild"
        )
    reader = READERS.get(path.suffix.lower(), read_pil)
    return reader(data, path)


def resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``(H, W, 3)`` to ``size = (height, width)`` with a bilinear filter."""
    if image.shape[:2] == tuple(size):
        return image
    pil = Image.fromarray(image).resize((size[1], size[0]), Image.Resampling.BILINEAR)
    return np.asarray(pil, dtype=np.uint8)


def cut_cells(image: np.ndarray, area: Area) -> np.ndarray:
    """``(rows, cols, h, w, 3)`` cells of an area image, starting at ``area.origin``."""
    rows, cols = area.cells
    h, w = area.cell_px
    y0, x0 = area.origin
    if image.shape[0] < y0 + rows * h or image.shape[1] < x0 + cols * w:
        raise ManifestError(
            f"area {area.area_id}: image of {image.shape[1]}x{image.shape[0]} px is too small "
            f"for {rows}x{cols} cells of {w}x{h} px at origin {area.origin}"
        )
    block = image[y0 : y0 + rows * h, x0 : x0 + cols * w]
    return np.ascontiguousarray(block.reshape(rows, h, cols, w, 3).transpose(0, 2, 1, 3, 4))


class AreaStore:
    """Cell patches of a manifest's areas, decoded on first use and cached.

    Args:
        manifest: The manifest.
        cache_size: Areas kept decoded at once.
    """

    def __init__(self, manifest: Manifest, cache_size: int = 128) -> None:
        self.manifest = manifest
        self.cache_size = cache_size
        self._areas = manifest.all_areas()
        self._cache: OrderedDict[tuple[str, str], np.ndarray] = OrderedDict()

    def area(self, area_id: str) -> Area:
        try:
            return self._areas[area_id]
        except KeyError:
            raise ManifestError(f"manifest {self.manifest.id} has no area {area_id!r}") from None

    def cells(self, area_id: str, which: str = "observe") -> np.ndarray:
        """``(rows, cols, h, w, 3)`` uint8 cells the agent observes (``which="observe"``) or that
        goals are cut from (``which="goal"``; differs from the observed ones for xBD)."""
        key = (area_id, which)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        area = self.area(area_id)
        if which == "goal" and area.goal_image is None:
            cells = self.cells(area_id, "observe")
        elif area.patches is not None:
            h, w = area.cell_px
            stack = [resize(read_image(self.manifest, p), (h, w)) for p in area.patches]
            cells = np.stack(stack).reshape(area.cells[0], area.cells[1], h, w, 3)
        else:
            relpath = area.goal_image if which == "goal" else area.image
            assert relpath is not None  # guaranteed by Area.from_json
            cells = cut_cells(read_image(self.manifest, relpath), area)
        cells.setflags(write=False)
        self._cache[key] = cells
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return cells

    def image(self, area_id: str) -> np.ndarray:
        """The whole observed area as one image (cells tiled), for rendering."""
        cells = self.cells(area_id)
        rows, cols, h, w, _ = cells.shape
        return cells.transpose(0, 2, 1, 3, 4).reshape(rows * h, cols * w, 3)

    def text(self, area_id: str, row: int, col: int) -> str:
        area = self.area(area_id)
        if area.cell_text is None:
            raise ManifestError(
                f"manifest {self.manifest.id} has no text for area {area_id}; its modalities are "
                f"{', '.join(self.manifest.modalities)}"
            )
        return area.cell_text[row * area.cells[1] + col]

    def ground(self, relpath: str, size: tuple[int, int]) -> np.ndarray:
        key = (relpath, f"ground{size}")
        hit = self._cache.get(key)
        if hit is None:
            hit = resize(read_image(self.manifest, relpath), size)
            hit.setflags(write=False)
            self._cache[key] = hit
        return hit
