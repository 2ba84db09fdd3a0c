"""xBD (xView2): pre- and post-disaster image pairs with building damage labels.

Format: ``{train,tier3,test,hold}/{images,labels}/<disaster>_<id>_{pre,post}_disaster.{png,json}``;
1024 x 1024 RGB PNGs without georeferencing, paired by their ``<disaster>_<id>`` prefix. The
xView2 GeoTIFF release names its images ``<disaster>_<id>_{pre,post}_disaster.tif`` (georeferenced,
read with rasterio under the Masa band and dtype rules); both kinds pair the same way. A label
JSON holds ``metadata`` and ``features.xy`` / ``features.lng_lat``: building polygons as WKT in
pixel and lon/lat coordinates, with a damage ``subtype`` (``no-damage``, ``minor-damage``,
``major-damage``, ``destroyed``, ``un-classified``) in the post-disaster file.

Each pair gives one search area. Goals are always cut from the pre-disaster image; the agent
observes the post-disaster image (``--observe post``: the paper's xBD-disaster) or the
pre-disaster one (``--observe pre``: xBD-pre). Both builds have the same areas and the same
episodes (same ids, same streams). Folders map to splits as train, tier3 -> train; hold -> val;
test -> test. By default an image is resized to 1500 x 1500 (5 x 5 cells of 300 px), as the
paper's public code does; ``--size-policy crop`` keeps the original pixels instead.

Licence: CC BY-NC-SA 4.0 (xView2 terms, Maxar Open Data). Citation: Ritwik Gupta et al.,
*Creating xBD: A Dataset for Assessing Building Damage from Satellite Imagery*, CVPR Workshops 2019.
"""

from __future__ import annotations

import io
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from agl_bench.core.errors import DatasetNotFoundError, unknown
from agl_bench.core.specs import Area
from agl_bench.data.manifest import ManifestWriter
from agl_bench.dataset_builders._common import (
    GEO_INSTALL,
    Scene,
    SceneError,
    SceneResult,
    Skip,
    require,
)
from agl_bench.dataset_builders._files import JUNK_RULE, list_dirs, list_files, listing
from agl_bench.dataset_builders._images import (
    IMAGE_FORMATS,
    MAX_UPSCALE,
    SIZE_POLICIES,
    Fit,
    check_image_args,
    encode_image,
    image_format_record,
    plan_fit,
)
from agl_bench.dataset_builders._options import option
from agl_bench.dataset_builders._run import SceneJob
from agl_bench.dataset_builders.base import Discovery, SceneBuilder

#: Official folders and the split each one feeds.
#: ``tier1`` is what the xView2 GeoTIFF release calls the train folder (``geotiffs/tier1``).
FOLDERS = {"train": "train", "tier1": "train", "tier3": "train", "hold": "val", "test": "test"}
NAME_RE = re.compile(
    r"^(?P<prefix>(?P<disaster>[a-z0-9-]+)_(?P<id>\d+))_(?P<phase>pre|post)_disaster$"
)
#: Image suffixes, in the order of preference when one image exists in two formats.
IMAGE_SUFFIXES = (".png", ".tif", ".tiff")
DAMAGE_CLASSES = ("no-damage", "minor-damage", "major-damage", "destroyed", "un-classified")
OBSERVE = ("post", "pre")


def _folders(source: Path) -> list[tuple[str, str]]:
    """``(folder relative to source, split)`` of every official folder present."""
    if not source.is_dir():
        raise DatasetNotFoundError(
            f"xBD not found: root={str(source)!r} is not a folder; get xBD from "
            f"https://xview2.org (registration needed), extract it, and pass --source DIR"
        )
    found = [
        (name, split) for name, split in FOLDERS.items() if (source / name / "images").is_dir()
    ]
    if found:
        return found
    if (source / "images").is_dir():  # one official folder given directly
        return [("", FOLDERS.get(source.name, "test"))]
    raise DatasetNotFoundError(
        f"root={str(source)!r} is not in the xBD layout: expected "
        f"{{train,tier3,test,hold}}/images/<disaster>_<id>_{{pre,post}}_disaster.png|.tif; "
        f"found {listing(source)}"
    )


def discover(source: Path) -> tuple[list[Scene], list[Skip]]:
    """Pairs of ``source`` (``.png`` or ``.tif`` images) and the files left out (unpaired,
    misnamed, repeated). Reasons name files, not folders (see :class:`Skip`)."""
    pairs: list[Scene] = []
    skipped: list[Skip] = []
    seen: dict[str, str] = {}
    folders = _folders(source)
    if folders and folders[0][0]:  # the official layout: a folder it does not know is named
        for extra in list_dirs(source):
            if extra.name not in FOLDERS and (extra / "images").is_dir():
                skipped.append(
                    Skip(
                        extra.name,
                        f"{extra.name}/images: {extra.name} is not an xBD folder "
                        f"({', '.join(FOLDERS)}), so its images were not read; rename it to "
                        f"the split it holds",
                        extra.name,
                    )
                )
    for folder, split in folders:
        images = source / folder / "images"
        labels = source / folder / "labels"
        by_prefix: dict[str, dict[str, Path]] = {}
        for path in list_files(images, IMAGE_SUFFIXES):
            rel = path.relative_to(source).as_posix()
            match = NAME_RE.match(path.stem)
            if not match:
                skipped.append(
                    Skip(
                        path.stem,
                        f"{path.name}: name is not <disaster>_<id>_{{pre,post}}_disaster.png|.tif",
                        rel,
                    )
                )
                continue
            phases = by_prefix.setdefault(match["prefix"], {})
            twin = phases.get(match["phase"])
            if twin is not None:  # the same image as .png and .tif: keep the preferred one
                keep, drop = sorted(
                    (twin, path), key=lambda p: IMAGE_SUFFIXES.index(p.suffix.lower())
                )
                skipped.append(
                    Skip(
                        f"{match['prefix']}_{match['phase']}",
                        f"{drop.name} repeats {keep.name}; one format per image is read",
                        drop.relative_to(source).as_posix(),
                    )
                )
                phases[match["phase"]] = keep
                continue
            phases[match["phase"]] = path
        for prefix in sorted(by_prefix):
            phases = by_prefix[prefix]
            if len(phases) != 2:
                ((have, path),) = phases.items()
                other = "post" if have == "pre" else "pre"
                skipped.append(
                    Skip(
                        prefix,
                        f"{path.name} has no {other}-disaster image "
                        f"{prefix}_{other}_disaster.png|.tif; pairs are matched by prefix",
                        path.relative_to(source).as_posix(),
                    )
                )
                continue
            if prefix in seen:
                skipped.append(
                    Skip(
                        prefix,
                        f"{phases['pre'].name} in a {split} folder repeats a pair already found "
                        f"in the {seen[prefix]} split; a pair feeds one split only",
                        phases["pre"].relative_to(source).as_posix(),
                    )
                )
                continue
            seen[prefix] = split
            files = {p: phases[p].relative_to(source).as_posix() for p in ("pre", "post")}
            for phase in ("pre", "post"):
                label = labels / f"{prefix}_{phase}_disaster.json"
                if label.is_file():
                    files[f"{phase}.json"] = label.relative_to(source).as_posix()
            disaster = prefix.rsplit("_", 1)[0]
            pairs.append(Scene(prefix, files, split, {"disaster": disaster}))
    return pairs, skipped


# -- labels ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Building:
    x: float
    y: float
    subtype: str | None


def parse_labels(data: bytes, name: str) -> tuple[list[Building], dict[str, Any]]:
    """Buildings (centroid in pixels, damage subtype) and facts of one xBD label file.

    Raises:
        SceneError: Not JSON, no ``features.xy`` list, a polygon that is not WKT, an unknown
            damage subtype, or ``lng_lat`` polygons that do not match the ``xy`` ones.
    """
    import shapely
    from shapely.errors import ShapelyError

    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SceneError(f"{name} is not valid JSON", str(exc)) from None
    features = doc.get("features") if isinstance(doc, dict) else None
    if not isinstance(features, dict) or not isinstance(features.get("xy"), list):
        raise SceneError(f"{name} lacks features.xy, the list of WKT building polygons")

    def polygons(key: str) -> list[tuple[Any, dict[str, Any]]]:
        out = []
        for i, item in enumerate(features[key]):
            props = item.get("properties", {}) if isinstance(item, dict) else None
            wkt = item.get("wkt") if isinstance(item, dict) else None
            if not isinstance(wkt, str) or not isinstance(props, dict):
                raise SceneError(f"{name}: features.{key}[{i}] lacks 'wkt' or 'properties'")
            try:
                geom = shapely.from_wkt(wkt)
            except (ShapelyError, ValueError) as exc:
                raise SceneError(
                    f"{name}: features.{key}[{i}] is not a WKT polygon", str(exc)
                ) from None
            if geom is None or geom.geom_type not in ("Polygon", "MultiPolygon"):
                raise SceneError(f"{name}: features.{key}[{i}] is not a WKT polygon")
            out.append((geom, props))
        return out

    xy = polygons("xy")
    lnglat = polygons("lng_lat") if isinstance(features.get("lng_lat"), list) else []
    if lnglat and len(lnglat) != len(xy):
        raise SceneError(
            f"{name}: features.lng_lat has {len(lnglat)} polygons but features.xy has {len(xy)}"
        )
    buildings = []
    for i, (geom, props) in enumerate(xy):
        if props.get("feature_type", "building") != "building" or geom.is_empty:
            continue
        subtype = props.get("subtype")
        if subtype is not None and subtype not in DAMAGE_CLASSES:
            raise SceneError(
                f"{name}: features.xy[{i}] has damage subtype {subtype!r}; xBD's are "
                f"{', '.join(DAMAGE_CLASSES)}"
            )
        c = geom.centroid
        buildings.append(Building(float(c.x), float(c.y), subtype))
    facts: dict[str, Any] = {}
    if lnglat:
        bounds = shapely.total_bounds([g for g, _ in lnglat])
        facts["lnglat_bounds"] = [round(float(v), 7) for v in bounds]
    meta = doc.get("metadata") if isinstance(doc.get("metadata"), dict) else {}
    for key in ("disaster", "disaster_type", "capture_date", "sensor", "gsd"):
        if key in meta:
            facts[key] = meta[key]
    return buildings, facts


def cell_counts(
    buildings: list[Building], fit: Fit, grid: int, cell_px: int, damage: bool
) -> tuple[list[dict[str, Any]], int]:
    """Row-major per-cell building counts (and counts by damage class), and how many buildings
    fell outside the grid (cropped away)."""
    cells: list[dict[str, Any]] = []
    for _ in range(grid * grid):
        cell: dict[str, Any] = {"buildings": 0}
        if damage:
            cell["damage"] = dict.fromkeys(DAMAGE_CLASSES, 0)
        cells.append(cell)
    outside = 0
    if buildings:
        xs, ys = fit.points(np.array([b.x for b in buildings]), np.array([b.y for b in buildings]))
        for b, x, y in zip(buildings, xs, ys, strict=True):
            col, row = int(np.floor(x / cell_px)), int(np.floor(y / cell_px))
            if not (0 <= row < grid and 0 <= col < grid):
                outside += 1
                continue
            cell = cells[row * grid + col]
            cell["buildings"] += 1
            if damage and b.subtype is not None:
                cell["damage"][b.subtype] += 1
    return cells, outside


# -- worker ----------------------------------------------------------------------------------------
@dataclass
class Decoded:
    """One decoded image: Pillow RGB, and its georeferencing when it is a GeoTIFF."""

    image: Any
    crs: str | None = None
    transform: tuple[float, float, float, float, float, float] | None = None
    #: A GeoTIFF's dtype, bands, the band rule and the stretch (as Masa areas record them).
    source: dict[str, Any] | None = None


def _decode(data: bytes, name: str) -> Decoded:
    """A PNG through Pillow (fully loaded, so a truncated file fails here); a GeoTIFF through
    rasterio with the Masa band and dtype rules (paletted, uint16...)."""
    if Path(name).suffix.lower() in (".tif", ".tiff"):
        from agl_bench.dataset_builders._geo import read_raster

        raster = read_raster(data, name)
        source = {
            "dtype": raster.dtype,
            "bands": raster.band_count,
            "used_bands": raster.used_bands,
            "band_rule": raster.band_rule,
            "rescale": raster.rescale,
        }
        return Decoded(raster.pil(), raster.crs, raster.transform, source)
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            return Decoded(img.convert("RGB"))
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise SceneError(
            f"{name} cannot be decoded (not an image, or truncated)", str(exc)
        ) from None


#: The least intersection over union of a GeoTIFF pair's footprints that builds (a pair that
#: covers different ground would give goals of another place than the cells observed).
MIN_PAIR_OVERLAP = 0.9


def pair_overlap(pre: Decoded, post: Decoded, size_px: tuple[int, int]) -> float | None:
    """Intersection over union of the lon/lat footprints of a georeferenced pair (each in its
    own CRS); None when either image lacks a CRS or a transform."""
    if pre.transform is None or post.transform is None or pre.crs is None or post.crs is None:
        return None
    import shapely

    from agl_bench.dataset_builders._geo import area_footprint_lonlat

    a = area_footprint_lonlat(pre.transform, pre.crs, size_px)
    b = area_footprint_lonlat(post.transform, post.crs, size_px)
    if a is None or b is None:
        return None
    pa, pb = shapely.from_wkt(a), shapely.from_wkt(b)
    union = pa.union(pb).area
    return float(pa.intersection(pb).area / union) if union > 0 else 0.0


def derive_pair(job: SceneJob, blobs: dict[str, bytes]) -> SceneResult:
    """One pair's area images and record (runs in a worker process)."""
    p = job.params
    g, cp = p["grid"], p["cell_px"]
    pre = _decode(blobs["pre"], job.name("pre"))
    post = _decode(blobs["post"], job.name("post"))
    if pre.image.size != post.image.size:
        raise SceneError(
            f"{job.name('pre')} is {pre.image.size[0]}x{pre.image.size[1]} px but "
            f"{job.name('post')} is {post.image.size[0]}x{post.image.size[1]} px; a pair must "
            f"have one size"
        )
    w, h = pre.image.size
    fit = plan_fit(h, w, g, g, cp, p["size_policy"])
    labels: dict[str, Any] = {}
    parsed: dict[str, list[Building]] = {}
    for phase in ("pre", "post"):
        if f"{phase}.json" in blobs:
            parsed[phase], labels[phase] = parse_labels(
                blobs[f"{phase}.json"], job.name(f"{phase}.json")
            )
    meta: dict[str, Any] = {
        "disaster": job.scene.info["disaster"],
        "fit": fit.record(),
        "observe": p["observe"],
        "goal": "pre",
        "labels": labels or None,
        "cells": None,
    }
    warnings: list[str] = []
    if pre.transform is not None:  # a GeoTIFF pair: where the area lies
        from agl_bench.dataset_builders._geo import area_footprint_lonlat

        transform = fit.transform(pre.transform)
        meta["crs"] = pre.crs
        meta["transform"] = [round(v, 9) for v in transform]
        meta["footprint_lonlat"] = area_footprint_lonlat(transform, pre.crs, (fit.side, fit.side))
        if pre.crs is None:
            warnings.append(f"{job.name('pre')} has no CRS: built without a footprint")
        meta["source"] = {"pre": pre.source, "post": post.source}
        overlap = pair_overlap(pre, post, (h, w))
        if overlap is not None and overlap < MIN_PAIR_OVERLAP:
            raise SceneError(
                f"{job.name('pre')} ({pre.crs}) and {job.name('post')} ({post.crs}) cover "
                f"different ground: their footprints overlap {overlap:.1%} (intersection over "
                f"union, at least {MIN_PAIR_OVERLAP:.0%} needed), so the pre-disaster goal "
                f"would not be the post-disaster cell; co-register the pair onto one grid"
            )
        if overlap is not None and overlap < 0.999:
            warnings.append(
                f"{job.name('pre')} and {job.name('post')} overlap {overlap:.1%} (intersection "
                f"over union of their footprints): the pair is not exactly co-registered"
            )
    if parsed:
        phase = "post" if "post" in parsed else "pre"
        cells, outside = cell_counts(parsed[phase], fit, g, cp, damage=phase == "post")
        meta["cells"] = cells
        meta["counts_from"] = phase
        meta["buildings"] = sum(c["buildings"] for c in cells)
        meta["buildings_outside_grid"] = outside
        if phase == "post":
            meta["damage"] = {k: sum(c["damage"][k] for c in cells) for k in DAMAGE_CLASSES}
    ext = IMAGE_FORMATS[p["image_format"]]
    observed = post if p["observe"] == "post" else pre
    files = {
        f"observe{ext}": encode_image(fit.pil(observed.image), p["image_format"], p["quality"])
    }
    if p["observe"] == "post":
        files[f"goal{ext}"] = encode_image(fit.pil(pre.image), p["image_format"], p["quality"])
    return SceneResult(scene=job.scene.scene, files=files, record={"meta": meta}, warnings=warnings)


# -- builder ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class XbdBuilder(SceneBuilder):
    """Build an xBD manifest (xBD-disaster or xBD-pre) from its image pairs and label JSON.

    Options (flags ``--name-with-dashes``): ``source`` (the folder holding ``train``, ``tier3``,
    ``test`` and/or ``hold``), ``disasters`` (only these; None for all), ``observe`` (``post``:
    observe post-disaster, goals pre-disaster; or ``pre``), ``size_policy`` (``resize``, the
    default, like the paper's code, or ``crop``), ``image_format`` / ``quality``, and those of
    :class:`~agl_bench.dataset_builders.base.SceneBuilder`.
    """

    source: str = option(help="xBD folder (train/tier3/test/hold)", record=False)
    cell_px: int = option(
        0, help="cell size in px", scene=True, shown="300; search track 128, 8 x 128 = 1024 px"
    )
    disasters: tuple[str, ...] | None = option(
        None, help="comma-separated disasters (default: all)", metavar="NAMES"
    )
    observe: str = option(
        "post",
        help="what the agent observes; goals are always pre-disaster",
        choices=OBSERVE,
        scene=True,
    )
    size_policy: str = option(
        "resize",
        help="resize to grid x cell px (as the paper's code) or centred crop",
        choices=SIZE_POLICIES,
        scene=True,
    )
    image_format: str = option(
        "jpeg", help="how area images are stored", choices=tuple(IMAGE_FORMATS), scene=True
    )
    quality: int = option(95, help="JPEG quality", scene=True)

    name: ClassVar[str] = "xbd"
    summary: ClassVar[str] = "xBD pre/post-disaster pairs with damage labels (needs --source)"
    unit: ClassVar[str] = "pair"
    search_cell_px: ClassVar[int] = 128  # 8 x 128 = the 1024 px images, no resampling
    licence: ClassVar[str] = "CC BY-NC-SA 4.0 under the xView2 terms (Maxar Open Data imagery)"
    licence_id: ClassVar[str] = "cc-by-nc-sa-4.0"
    citation: ClassVar[str] = """@inproceedings{gupta2019creating,
  title     = {Creating xBD: A Dataset for Assessing Building Damage from Satellite Imagery},
  author    = {Gupta, Ritwik and Goodman, Bryce and Patel, Nirav and Hosfelt, Ricky and
               Sajeev, Sandra and Heim, Eric and Doshi, Jigar and Lucas, Keane and
               Choset, Howie and Gaston, Matthew},
  booktitle = {CVPR Workshops},
  year      = {2019}
}"""
    homepage: ClassVar[str] = "https://xview2.org"
    examples: ClassVar[tuple[str, ...]] = (
        "agl-bench build xbd --source ~/data/xBD                 # xbd_disaster: observe post",
        "agl-bench build xbd --source ~/data/xBD --observe pre   # xbd_pre, same episodes",
        "agl-bench build xbd --source ~/data/xBD --disasters hurricane-matthew,joplin-tornado",
        "agl-bench build xbd --source ~/data/xBD --track search  # xbd_disaster-search-8x8-v2",
        "agl-bench build xbd --source ~/data/xBD --size-policy crop --cell-px 204 --version 2",
    )
    derive = staticmethod(derive_pair)

    @property
    def dataset(self) -> str:
        return "xbd_disaster" if self.observe == "post" else "xbd_pre"

    def scene_params(self) -> dict[str, Any]:
        out = super().scene_params()
        if self.image_format != "jpeg":
            out["quality"] = None
        return out

    def params(self) -> dict[str, Any]:
        out = super().params()
        if self.image_format != "jpeg":
            out["quality"] = None
        out["disasters"] = sorted(self.disasters) if self.disasters else None
        return out

    def policies(self) -> dict[str, Any]:
        side = self.grid * self.cell_px
        return {
            "pairs": (
                "pre and post matched by <disaster>_<id>, .png or .tif (a .png is preferred to a "
                ".tif of the same image); unpaired images left out, reported"
            ),
            "goal": "aerial goals from the pre-disaster image",
            "size": (
                f"bicubic resize of the shorter side to {side} px (aspect kept, at most "
                f"{MAX_UPSCALE:g}x enlargement), then the centred {side}x{side} px window"
                if self.size_policy == "resize"
                else f"centred {side}x{side} px crop, pixels untouched; smaller images skipped"
            ),
            "geotiff": "bands and dtypes as Masa: palettes expanded, non-uint8 stretched p2..p98",
            "counts": (
                "a building counts in the cell holding its polygon's centroid (features.xy); "
                "damage classes from the post-disaster label"
            ),
            "split": "train, tier3 -> train; hold -> val; test -> test",
            "files": JUNK_RULE,
            "image": image_format_record(self.image_format, self.quality),
        }

    def check(self) -> None:
        super().check()  # also the options with choices
        check_image_args(self.image_format, self.quality)

    def prepare(self) -> Path:
        require("shapely", GEO_INSTALL, "reading xBD labels")
        return Path(self.source).expanduser()

    def discover(self, source: Path) -> Discovery:
        pairs, skipped = discover(source)
        if self.disasters:
            known = sorted({p.info["disaster"] for p in pairs})
            for name in self.disasters:
                if name not in known:
                    raise unknown("disaster", name, known)
            pairs = [p for p in pairs if p.info["disaster"] in self.disasters]
            skipped = [s for s in skipped if s.scene.split("_")[0] in self.disasters]
        images = (p.files[role] for p in pairs for role in ("pre", "post") if role in p.files)
        if any(Path(rel).suffix.lower() != ".png" for rel in images):  # labels are .json
            require("rasterio", GEO_INSTALL, "reading xBD GeoTIFF images")
        return Discovery(source, pairs, skipped)

    def area(self, writer: ManifestWriter, result: SceneResult, split: str, scene: Scene) -> Area:
        area_id = f"xbd-{result.scene}"
        stored: dict[str, str] = {}
        for fname in sorted(result.files):
            role = Path(fname).stem
            phase = self.observe if role == "observe" else "pre"
            stored[role] = writer.add_file(
                f"images/{split}/{area_id}_{phase}{Path(fname).suffix}", result.files[fname]
            )
        return Area(
            area_id=area_id,
            scene=result.scene,
            split=split,
            cells=(self.grid, self.grid),
            cell_px=(self.cell_px, self.cell_px),
            image=stored["observe"],
            goal_image=stored.get("goal"),
            meta=result.record["meta"],
        )
