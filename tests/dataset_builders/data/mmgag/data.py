#!/usr/bin/env python3
"""Write a tiny, seeded copy of MM-GAG in the layout of its public release.

``ground_images_jpg/<name>.jpg``, ``sat_images_patches/<original photo filename>/sat_{r}_{c}.jpg``
(r, c in 0..10; 32 x 32 px here instead of 256 x 256), ``coordinates.csv`` and
``coords_captions.csv`` (column ``Caption``). Aerial pixels come from the real Masa or xBD
sample images when ``../shared/data`` is present (else from a seeded generator), and the first
photo carries the real caption record of ``IMG_1704``.

Run ``python data.py [OUT]`` to write it (default: next to this file).
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path

import numpy as np

PATCH_PX = 32
GRID = 11
SHARED = Path(__file__).resolve().parents[4].parent / "shared" / "data"

#: (photo stem, original filename, lat, lon, caption)
PHOTOS = [
    ("IMG_1704", "IMG_1704.HEIC", 47.79995, 13.04015, "A church with a clock tower."),
    ("IMG_2001", "IMG_2001.HEIC", 40.7128, -74.0060, "A busy street with yellow taxis."),
    ("IMG_2002", "IMG_2002.jpg", 51.5007, -0.1246, "A bridge over a wide river."),
]


def _aerial(rng: np.random.Generator, size: int) -> np.ndarray:
    """A ``size x size`` RGB aerial image: a crop of a real sample if there is one."""
    from PIL import Image

    for rel in ("xbd/hurricane-matthew_00000351_pre_disaster.png", "masa/map_png/22829035_15.png"):
        path = SHARED / rel
        if path.is_file():
            with Image.open(path) as img:
                rgb = img.convert("RGB")
                y, x = (int(v) for v in rng.integers(0, min(rgb.size) - size, size=2))
                return np.asarray(rgb.crop((x, y, x + size, y + size)))
    coarse = rng.integers(30, 225, size=(12, 12, 3)).astype(np.uint8)
    return np.asarray(Image.fromarray(coarse).resize((size, size), Image.Resampling.BILINEAR))


def _real_caption() -> str | None:
    path = SHARED / "mmgag" / "IMG_1704_caption.json"
    if path.is_file():
        return str(json.loads(path.read_text())["caption"])
    return None


def generate(root: Path, seed: int = 0) -> Path:
    """Write the fixture into ``root / "MM-GAG"`` and return that folder."""
    from PIL import Image

    out = Path(root) / "MM-GAG"
    if out.exists():
        shutil.rmtree(out)
    (out / "ground_images_jpg").mkdir(parents=True)
    rng = np.random.default_rng(seed)
    photos = list(PHOTOS)
    real = _real_caption()
    if real:
        photos[0] = (*photos[0][:4], real)
    for i, (stem, original, _, _, _) in enumerate(photos):
        big = _aerial(rng, PATCH_PX * GRID)
        folder = out / "sat_images_patches" / original
        folder.mkdir(parents=True)
        for r in range(GRID):
            for c in range(GRID):
                patch = big[r * PATCH_PX : (r + 1) * PATCH_PX, c * PATCH_PX : (c + 1) * PATCH_PX]
                Image.fromarray(patch).save(folder / f"sat_{r}_{c}.jpg", quality=90)
        if i == 0:
            Image.fromarray(big).save(folder / "stitched_image.jpg", quality=90)
        photo = rng.integers(0, 255, size=(48, 64, 3)).astype(np.uint8)
        Image.fromarray(photo).save(out / "ground_images_jpg" / f"{stem}.jpg", quality=90)
    with open(out / "coordinates.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["filename", "lat", "lon"])
        for _, original, lat, lon, _ in photos:
            writer.writerow([original, lat, lon])
    with open(out / "coords_captions.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["filename", "lat", "lon", "Caption"])
        for _, original, lat, lon, caption in photos:
            writer.writerow([original, lat, lon, caption])
    return out


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent
    print(generate(target))
