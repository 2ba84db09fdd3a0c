"""xBD (xView2): pre- and post-disaster image pairs with building damage labels.

Format: ``{train,tier3,test,hold}/{images,labels}/<disaster>_<id>_{pre,post}_disaster.{png,json}``;
1024 x 1024 RGB PNGs without georeferencing, paired by their ``<disaster>_<id>`` prefix. A label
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

import argparse
import io
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from agl_bench import __version__
from agl_bench.dataset_builders._common import (
    GEO_INSTALL,
    IMAGE_FORMATS,
    SIZE_POLICIES,
    SPLIT_ORDER,
    Fit,
    SceneCache,
    SceneError,
    SceneResult,
    add_build_arguments,
    build_fields,
    cache_folder,
    cache_key,
    check_image_args,
    check_skips,
    encode_image,
    image_format_record,
    plan_fit,
    report_skips,
    require,
    skip,
    split_key,
    stream_results,
)
from agl_bench.dataset_builders.base import add_common_arguments
from agl_bench.episodes import DEFAULT_K, DEFAULT_PROTOCOL_SEED, draw_area_episodes
from agl_bench.errors import AglError, DatasetNotFoundError, unknown
from agl_bench.io import sha256_bytes
from agl_bench.manifest import ManifestWriter
from agl_bench.protocol import Grid, default_distances
from agl_bench.specs import Area, Episode

#: Official folders and the split each one feeds.
FOLDERS = {"train": "train", "tier3": "train", "hold": "val", "test": "test"}
NAME_RE = re.compile(
    r"^(?P<prefix>(?P<disaster>[a-z0-9-]+)_(?P<id>\d+))_(?P<phase>pre|post)_disaster$"
)
DAMAGE_CLASSES = ("no-damage", "minor-damage", "major-damage", "destroyed", "un-classified")
OBSERVE = ("post", "pre")


@dataclass(frozen=True)
class XbdPair:
    """One pre/post pair found on disk; paths relative to the source folder."""

    prefix: str
    disaster: str
    split: str
    pre: str
    post: str
    pre_label: str | None
    post_label: str | None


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
    listed = sorted(p.name for p in source.iterdir())[:10]
    raise DatasetNotFoundError(
        f"root={str(source)!r} is not in the xBD layout: expected "
        f"{{train,tier3,test,hold}}/images/<disaster>_<id>_{{pre,post}}_disaster.png; found "
        f"{', '.join(listed) or 'an empty folder'}"
    )


def discover(source: Path) -> tuple[list[XbdPair], list[dict[str, Any]]]:
    """Pairs of ``source`` and the files left out (unpaired, misnamed, repeated)."""
    pairs: list[XbdPair] = []
    skipped: list[dict[str, Any]] = []
    seen: dict[str, str] = {}
    for folder, split in _folders(source):
        images = source / folder / "images"
        labels = source / folder / "labels"
        by_prefix: dict[str, dict[str, str]] = {}
        for path in sorted(images.iterdir()):
            if not path.is_file() or path.suffix.lower() != ".png":
                continue
            rel = path.relative_to(source).as_posix()
            match = NAME_RE.match(path.stem)
            if not match:
                skipped.append(
                    {
                        "scene": path.stem,
                        "reason": f"{rel}: name is not <disaster>_<id>_{{pre,post}}_disaster.png",
                    }
                )
                continue
            by_prefix.setdefault(match["prefix"], {})[match["phase"]] = rel
        for prefix in sorted(by_prefix):
            phases = by_prefix[prefix]
            if len(phases) != 2:
                ((have, rel),) = phases.items()
                other = "post" if have == "pre" else "pre"
                skipped.append(
                    {
                        "scene": prefix,
                        "reason": f"{rel} has no {other}-disaster image "
                        f"{prefix}_{other}_disaster.png; pairs are matched by prefix",
                    }
                )
                continue
            if prefix in seen:
                skipped.append(
                    {
                        "scene": prefix,
                        "reason": f"{phases['pre']} repeats a pair already in {seen[prefix]}",
                    }
                )
                continue
            seen[prefix] = phases["pre"]

            found = [labels / f"{prefix}_{phase}_disaster.json" for phase in ("pre", "post")]
            pre_label, post_label = (
                p.relative_to(source).as_posix() if p.is_file() else None for p in found
            )
            disaster = prefix.rsplit("_", 1)[0]
            pairs.append(
                XbdPair(
                    prefix, disaster, split, phases["pre"], phases["post"], pre_label, post_label
                )
            )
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
def _decode_png(data: bytes, name: str) -> Any:
    """The decoded RGB Pillow image (fully loaded, so a truncated file fails here)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            return img.convert("RGB")
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise SceneError(
            f"{name} cannot be decoded (not an image, or truncated)", str(exc)
        ) from None


def _derive(job: dict[str, Any], blobs: dict[str, bytes]) -> SceneResult:
    p = job["params"]
    g, cp = p["grid"], p["cell_px"]
    pre = _decode_png(blobs["pre"], job["pre"])
    post = _decode_png(blobs["post"], job["post"])
    if pre.size != post.size:
        raise SceneError(
            f"{job['pre']} is {pre.size[0]}x{pre.size[1]} px but {job['post']} is "
            f"{post.size[0]}x{post.size[1]} px; a pair must have one size"
        )
    w, h = pre.size
    fit = plan_fit(h, w, g, g, cp, p["size_policy"])
    labels: dict[str, Any] = {}
    parsed: dict[str, list[Building]] = {}
    for phase in ("pre", "post"):
        if f"{phase}_label" in blobs:
            parsed[phase], labels[phase] = parse_labels(
                blobs[f"{phase}_label"], job[f"{phase}_label"]
            )
    meta: dict[str, Any] = {
        "disaster": job["disaster"],
        "fit": fit.record(),
        "observe": p["observe"],
        "goal": "pre",
        "labels": labels or None,
        "cells": None,
    }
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
    files = {f"observe{ext}": encode_image(fit.pil(observed), p["image_format"], p["quality"])}
    if p["observe"] == "post":
        files[f"goal{ext}"] = encode_image(fit.pil(pre), p["image_format"], p["quality"])
    return SceneResult(scene=job["prefix"], files=files, record={"meta": meta})


def process_pair(job: dict[str, Any]) -> SceneResult:
    """Turn one pre/post pair into its area images and record (runs in a worker process)."""
    prefix = job["prefix"]
    blobs: dict[str, bytes] = {}
    try:
        for key in ("pre", "post", "pre_label", "post_label"):
            if job[key]:
                blobs[key] = (Path(job["root"]) / job[key]).read_bytes()
    except OSError as exc:
        return skip(prefix, SceneError(f"{job[key]} cannot be read", str(exc)))
    names = {"pre": "pre", "post": "post", "pre_label": "pre.json", "post_label": "post.json"}
    sources = {f"{prefix}/{names[k]}": sha256_bytes(v) for k, v in blobs.items()}
    cache = SceneCache(Path(job["cache"]) if job["cache"] else None)
    key = cache_key("xbd", job["params"], *sorted(sources.items()))
    hit = cache.get(key, prefix)
    if hit is not None:
        return hit
    try:
        result = _derive(job, blobs)
        result.sources = sources
    except SceneError as exc:
        result = skip(prefix, exc, sources)
    cache.put(key, result)
    return result


# -- builder ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class XbdBuilder:
    """Build an xBD manifest (xBD-disaster or xBD-pre) from its PNG pairs and label JSON.

    Args:
        source: Folder holding ``train``, ``tier3``, ``test`` and/or ``hold``.
        disasters: Only these disasters (e.g. ``("hurricane-matthew",)``); None for all.
        observe: ``post`` (observe post-disaster, goals pre-disaster) or ``pre``.
        grid: Cells per side.
        cell_px: Cell size in pixels.
        size_policy: ``resize`` (default, like the paper's code) or ``crop``.
        image_format: ``jpeg`` or ``png``.
        quality: JPEG quality.
        protocol_seed: Seed of the per-(area, C) episode streams.
        k: Episodes per area and distance.
        version: Manifest version.
        workers: Processes decoding pairs.
        cache_dir: Resume cache folder.
        keep_cache: Keep the resume cache after success.
        strict: Fail instead of skipping a pair.
    """

    source: str
    disasters: tuple[str, ...] | None = None
    observe: str = "post"
    grid: int = 5
    cell_px: int = 300
    size_policy: str = "resize"
    image_format: str = "jpeg"
    quality: int = 95
    protocol_seed: int = DEFAULT_PROTOCOL_SEED
    k: int = DEFAULT_K
    version: int = 1
    workers: int = 1
    cache_dir: str | None = None
    keep_cache: bool = False
    strict: bool = False

    name: ClassVar[str] = "xbd"
    summary: ClassVar[str] = "xBD pre/post-disaster pairs with damage labels (needs --source)"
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
        "agl-bench build xbd --source ~/data/xBD --size-policy crop --cell-px 204 --version 2",
    )

    @property
    def dataset(self) -> str:
        return "xbd_disaster" if self.observe == "post" else "xbd_pre"

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--source", required=True, help="xBD folder (train/tier3/test/hold)")
        parser.add_argument("--disasters", help="comma-separated disasters (default: all)")
        parser.add_argument(
            "--observe",
            default="post",
            choices=OBSERVE,
            help="what the agent observes; goals are always pre-disaster (default post)",
        )
        parser.add_argument("--grid", type=int, default=5, help="cells per side (default 5)")
        parser.add_argument("--cell-px", type=int, default=300, help="cell size (default 300)")
        parser.add_argument(
            "--size-policy",
            default="resize",
            choices=SIZE_POLICIES,
            help="resize to grid x cell px (default, as the paper's code) or centred crop",
        )
        add_build_arguments(parser)
        add_common_arguments(parser)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> XbdBuilder:
        disasters = None
        if args.disasters:
            disasters = tuple(sorted({d.strip() for d in args.disasters.split(",") if d.strip()}))
        return cls(
            source=args.source,
            disasters=disasters,
            observe=args.observe,
            grid=args.grid,
            cell_px=args.cell_px,
            size_policy=args.size_policy,
            **build_fields(args),
        )

    def scene_params(self) -> dict[str, Any]:
        return {
            "grid": self.grid,
            "cell_px": self.cell_px,
            "size_policy": self.size_policy,
            "observe": self.observe,
            "image_format": self.image_format,
            "quality": self.quality if self.image_format == "jpeg" else None,
        }

    def params(self) -> dict[str, Any]:
        out = self.scene_params()
        out.update(
            disasters=list(self.disasters) if self.disasters else None,
            protocol_seed=self.protocol_seed,
            k=self.k,
            version=self.version,
        )
        return out

    def policies(self) -> dict[str, Any]:
        side = self.grid * self.cell_px
        return {
            "pairs": "pre and post matched by <disaster>_<id>; unpaired images left out, reported",
            "goal": "aerial goals from the pre-disaster image",
            "size": (
                f"bicubic resize of the shorter side to {side} px (aspect kept, at most 2x "
                f"enlargement), then the centred {side}x{side} px window"
                if self.size_policy == "resize"
                else f"centred {side}x{side} px crop, pixels untouched; smaller images skipped"
            ),
            "counts": (
                "a building counts in the cell holding its polygon's centroid (features.xy); "
                "damage classes from the post-disaster label"
            ),
            "split": "train, tier3 -> train; hold -> val; test -> test",
            "image": image_format_record(self.image_format, self.quality),
        }

    def _check(self) -> None:
        if self.observe not in OBSERVE:
            raise AglError(f"--observe must be post or pre, got observe={self.observe!r}")
        if self.grid < 2:
            raise AglError(f"--grid must be >= 2, got grid={self.grid}")
        if self.cell_px < 8:
            raise AglError(f"--cell-px must be >= 8, got cell_px={self.cell_px}")
        if self.size_policy not in SIZE_POLICIES:
            raise AglError(
                f"--size-policy must be one of {SIZE_POLICIES}, got {self.size_policy!r}"
            )
        if self.workers < 1:
            raise AglError(f"--workers must be >= 1, got workers={self.workers}")
        check_image_args(self.image_format, self.quality)

    def build(self, root: str | os.PathLike[str], progress: bool = True) -> tuple[Path, bool]:
        """Write the manifest under ``root``; returns ``(path, created)``."""
        from tqdm import tqdm

        self._check()
        require("shapely", GEO_INSTALL, "reading xBD labels")
        source = Path(self.source).expanduser()
        pairs, skipped = discover(source)
        if self.disasters:
            known = sorted({p.disaster for p in pairs})
            for name in self.disasters:
                if name not in known:
                    raise unknown("disaster", name, known)
            pairs = [p for p in pairs if p.disaster in self.disasters]
            skipped = [s for s in skipped if s["scene"].split("_")[0] in self.disasters]
        grid = Grid.square(self.grid)
        distances = default_distances(grid.rows)
        writer = ManifestWriter(
            root,
            dataset=self.dataset,
            version=self.version,
            grid=grid,
            distances=distances,
            k=self.k,
            seed=self.protocol_seed,
            modalities=("aerial",),
            builder={
                "name": "xbd",
                "params": self.params(),
                "policies": self.policies(),
                "agl_bench": __version__,
            },
        )
        cache = SceneCache(cache_folder(root, writer.id, self.cache_dir))
        params = self.scene_params()
        ordered = sorted(pairs, key=lambda p: split_key(p.split, p.prefix))
        split_of = {p.prefix: p.split for p in ordered}
        jobs = [
            {
                "prefix": p.prefix,
                "disaster": p.disaster,
                "root": str(source),
                "pre": p.pre,
                "post": p.post,
                "pre_label": p.pre_label,
                "post_label": p.post_label,
                "params": params,
                "cache": str(cache.folder),
            }
            for p in ordered
        ]
        areas: dict[str, list[Area]] = {s: [] for s in SPLIT_ORDER}
        episodes: dict[str, list[Episode]] = {s: [] for s in SPLIT_ORDER}
        details: dict[str, str] = {}
        with writer:
            results = stream_results(process_pair, jobs, self.workers)
            bar = tqdm(
                results, total=len(jobs), desc=self.dataset, unit="pair", disable=not progress
            )
            for result in bar:
                split = split_of[result.scene]
                if result.skipped is not None:
                    skipped.append({"scene": result.scene, "reason": result.skipped})
                    details[result.scene] = result.detail
                    continue
                area_id = f"xbd-{result.scene}"
                for name in sorted(result.sources):
                    writer.add_source(name, result.sources[name])
                stored: dict[str, str] = {}
                for fname in sorted(result.files):
                    role = Path(fname).stem
                    phase = self.observe if role == "observe" else "pre"
                    stored[role] = writer.add_file(
                        f"images/{split}/{area_id}_{phase}{Path(fname).suffix}",
                        result.files[fname],
                    )
                areas[split].append(
                    Area(
                        area_id=area_id,
                        scene=result.scene,
                        split=split,
                        cells=(grid.rows, grid.cols),
                        cell_px=(self.cell_px, self.cell_px),
                        image=stored["observe"],
                        goal_image=stored.get("goal"),
                        meta=result.record["meta"],
                    )
                )
                if split != "train":
                    episodes[split].extend(
                        draw_area_episodes(
                            grid, area_id, split, distances, self.k, self.protocol_seed
                        )
                    )
            skipped.sort(key=lambda s: s["scene"])
            check_skips("xbd", skipped, self.strict, sum(len(a) for a in areas.values()))
            for split in SPLIT_ORDER:
                if areas[split]:
                    eps = episodes[split] if split != "train" else None
                    writer.add_split(split, areas[split], eps)
            writer.doc["builder"]["skipped"] = skipped
            out = writer.finish()
        report_skips("xbd", skipped, details)
        if not self.keep_cache:
            cache.remove()
        return out
