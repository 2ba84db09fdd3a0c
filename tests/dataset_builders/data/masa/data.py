#!/usr/bin/env python3
"""Write a tiny, seeded copy of Masa (Massachusetts Buildings) in its real on-disk format.

GeoTIFFs through rasterio in EPSG:26986 at 1 m/px near the real scenes' coordinates, RGB
``uint8`` satellite scenes with single-band 0/255 building maps, in the official layout
``{train,valid,test}/{sat,map}/<scene>_15.tiff|.tif``, the mirror layout
``tiff/{train,val,test,*_labels}/``, and ``files.json`` (size and sha256 of every official file,
for the download tests: checksums come from here, never pasted into a test).

Scenes are ``grid * cell_px`` pixels (100 x 100 by default: 5 x 5 cells of 20 px) so that tests
stay fast; one validation scene is larger (to be cropped), one test scene is ``uint16`` with four
bands, one is single-band.

Run ``python data.py [OUT]`` to write it (default: next to this file).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np

CRS = "EPSG:26986"
ORIGIN = (229018.0, 894870.0)  # top-left of the real scene 22978945_15, metres


def smooth_image(rng: np.random.Generator, height: int, width: int, bands: int) -> np.ndarray:
    """Aerial-looking pixels, ``(bands, H, W)``: upsampled coarse noise plus fine texture."""
    from PIL import Image

    coarse = rng.integers(30, 225, size=(bands, max(2, height // 16), max(2, width // 16)))
    out = np.empty((bands, height, width), dtype=np.float32)
    for b in range(bands):
        pil = Image.fromarray(coarse[b].astype(np.uint8)).resize(
            (width, height), Image.Resampling.BILINEAR
        )
        out[b] = np.asarray(pil, dtype=np.float32)
    out += rng.normal(0, 8, size=out.shape).astype(np.float32)
    return np.clip(out, 1, 254)


def write_geotiff(
    path: Path,
    pixels: np.ndarray,
    index: int = 0,
    nodata: float | None = None,
    compress: str | None = "lzw",
    photometric: str | None = None,
) -> None:
    import rasterio
    from affine import Affine

    path.parent.mkdir(parents=True, exist_ok=True)
    bands, height, width = pixels.shape
    x0 = ORIGIN[0] + 1500.0 * (index % 7)
    y0 = ORIGIN[1] - 1500.0 * (index // 7)
    profile = {
        "driver": "GTiff",
        "width": width,
        "height": height,
        "count": bands,
        "dtype": str(pixels.dtype),
        "crs": CRS,
        "transform": Affine(1.0, 0.0, x0, 0.0, -1.0, y0),
    }
    if compress:
        profile["compress"] = compress
    if nodata is not None:
        profile["nodata"] = nodata
    if photometric:
        profile["photometric"] = photometric
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(pixels)


def write_scene(
    root: Path,
    image_rel: str,
    map_rel: str | None,
    rng: np.random.Generator,
    size: tuple[int, int],
    index: int,
    dtype: str = "uint8",
    bands: int = 3,
    white_rows: int = 0,
) -> None:
    height, width = size
    pixels = smooth_image(rng, height, width, bands)
    if dtype == "uint16":
        pixels = pixels.astype(np.float64) * 16.0 + 100.0  # 12-bit-like values
    pixels = pixels.astype(dtype)
    if white_rows:
        pixels[:, :white_rows, :] = np.iinfo(pixels.dtype).max
    write_geotiff(root / image_rel, pixels, index, nodata=None)
    if map_rel is not None:
        buildings = (smooth_image(rng, height, width, 1) > 150).astype(np.uint8) * 255
        write_geotiff(root / map_rel, buildings, index)


#: (official split folder, mirror split folder, scene, size, dtype, bands, white rows)
SCENES = (
    ("train", "train", "10000011_15", (100, 100), "uint8", 3, 0),
    ("train", "train", "10000012_15", (100, 100), "uint8", 3, 0),
    ("train", "train", "10000013_15", (100, 100), "uint8", 3, 30),
    ("train", "train", "10000014_15", (100, 100), "uint8", 3, 0),
    ("valid", "val", "10000015_15", (120, 110), "uint8", 3, 0),
    ("test", "test", "10000016_15", (100, 100), "uint16", 4, 0),
    ("test", "test", "10000017_15", (100, 100), "uint8", 1, 0),
)


def generate(root: Path, seed: int = 0) -> dict[str, Path]:
    """Write the fixture under ``root``; returns the two layout folders and ``files.json``."""
    root = Path(root)
    official, mirror = root / "official", root / "mirror"
    for folder in (official, mirror):
        if folder.exists():
            shutil.rmtree(folder)
    rng = np.random.default_rng(seed)
    for index, (split, msplit, scene, size, dtype, bands, white) in enumerate(SCENES):
        image_rel = f"{split}/sat/{scene}.tiff"
        map_rel = f"{split}/map/{scene}.tif"
        write_scene(official, image_rel, map_rel, rng, size, index, dtype, bands, white)
        for src, dst in (
            (image_rel, f"tiff/{msplit}/{scene}.tiff"),
            (map_rel, f"tiff/{msplit}_labels/{scene}.tif"),
        ):
            (mirror / dst).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(official / src, mirror / dst)
    files = []
    for path in sorted(official.rglob("*.tif*")):
        data = path.read_bytes()
        files.append(
            {
                "path": path.relative_to(official).as_posix(),
                "size": len(data),
                "sha256": hashlib.sha256(data).hexdigest(),
            }
        )
    listing = root / "files.json"
    listing.write_text(json.dumps({"files": files}, indent=1) + "\n")
    return {"official": official, "mirror": mirror, "files": listing}


def paper_scene(root: Path, seed: int = 1) -> Path:
    """One full-size 1500 x 1500 scene (and map) in the official layout, under ``root``."""
    rng = np.random.default_rng(seed)
    write_scene(root, "test/sat/20000001_15.tiff", "test/map/20000001_15.tif", rng, (1500, 1500), 0)
    return root


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent
    for name, path in generate(out).items():
        print(f"{name}: {path}")
