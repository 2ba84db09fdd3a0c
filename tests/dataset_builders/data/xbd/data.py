#!/usr/bin/env python3
"""Write a tiny, seeded copy of xBD in its real on-disk format.

``{train,tier3,test,hold}/{images,labels}/<disaster>_<8-digit id>_{pre,post}_disaster.{png,json}``:
RGB PNG pairs (128 x 128 instead of 1024 x 1024) and label JSON with ``metadata`` and
``features.xy`` / ``features.lng_lat`` WKT polygons; post-disaster labels carry the damage
``subtype`` (including ``un-classified``). The test folder also holds one post-disaster image
without its pre-disaster image (unpaired), as in the real sample data.

Run ``python data.py [OUT]`` to write it (default: next to this file).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

SIZE = 128
SUBTYPES = ("no-damage", "minor-damage", "major-damage", "destroyed", "un-classified")

#: (folder, disaster, id)
PAIRS = (
    ("train", "hurricane-matthew", 1),
    ("train", "joplin-tornado", 2),
    ("tier3", "joplin-tornado", 3),
    ("hold", "hurricane-matthew", 4),
    ("test", "hurricane-matthew", 5),
    ("test", "joplin-tornado", 6),
)
UNPAIRED = ("test", "santa-rosa-wildfire", 7, "post")


def _image(rng: np.random.Generator, damaged: bool) -> np.ndarray:
    from PIL import Image

    coarse = rng.integers(40, 215, size=(8, 8, 3)).astype(np.uint8)
    pixels = np.asarray(Image.fromarray(coarse).resize((SIZE, SIZE), Image.Resampling.BILINEAR))
    pixels = pixels.astype(np.int16) + rng.integers(-10, 10, size=pixels.shape)
    if damaged:
        pixels[SIZE // 4 : SIZE // 2, SIZE // 4 : SIZE // 2] = 60
    return np.clip(pixels, 0, 255).astype(np.uint8)


def _square(x: float, y: float, s: float) -> str:
    pts = [(x, y), (x + s, y), (x + s, y + s), (x, y + s), (x, y)]
    return "POLYGON ((" + ", ".join(f"{a:.4f} {b:.4f}" for a, b in pts) + "))"


def label_doc(
    rng: np.random.Generator, disaster: str, name: str, post: bool, n: int = 12
) -> dict[str, object]:
    """A label file in the xBD schema: ``features.{lng_lat,xy}`` and ``metadata``."""
    lon0, lat0 = (-94.47, 37.07) if "joplin" in disaster else (-77.9, 34.2)
    xy, lnglat = [], []
    for i in range(n):
        x, y = (float(v) for v in rng.uniform(2, SIZE - 12, size=2))
        props: dict[str, str] = {"feature_type": "building", "uid": f"{name}-{i:04d}"}
        if post:
            props["subtype"] = SUBTYPES[i % len(SUBTYPES)]
        xy.append({"properties": props, "wkt": _square(x, y, 8.0)})
        deg = 2.5e-6  # about 0.25 m per pixel
        lnglat.append(
            {"properties": props, "wkt": _square(lon0 + x * deg, lat0 - y * deg, 8 * deg)}
        )
    return {
        "features": {"lng_lat": lnglat, "xy": xy},
        "metadata": {
            "sensor": "WORLDVIEW02",
            "gsd": 2.35,
            "capture_date": "2011-05-29T17:29:25.433Z",
            "disaster": disaster,
            "disaster_type": "wind",
            "width": SIZE,
            "height": SIZE,
            "img_name": f"{name}.png",
        },
    }


def generate(root: Path, seed: int = 0) -> Path:
    """Write the fixture into ``root / "xBD"`` and return that folder."""
    from PIL import Image

    out = Path(root) / "xBD"
    if out.exists():
        shutil.rmtree(out)
    rng = np.random.default_rng(seed)
    for folder, disaster, number in PAIRS:
        for phase in ("pre", "post"):
            name = f"{disaster}_{number:08d}_{phase}_disaster"
            (out / folder / "images").mkdir(parents=True, exist_ok=True)
            (out / folder / "labels").mkdir(parents=True, exist_ok=True)
            Image.fromarray(_image(rng, phase == "post")).save(
                out / folder / "images" / f"{name}.png"
            )
            doc = label_doc(np.random.default_rng(number), disaster, name, phase == "post")
            (out / folder / "labels" / f"{name}.json").write_text(json.dumps(doc))
    folder, disaster, number, phase = UNPAIRED
    name = f"{disaster}_{number:08d}_{phase}_disaster"
    Image.fromarray(_image(rng, True)).save(out / folder / "images" / f"{name}.png")
    return out


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent
    print(generate(target))
