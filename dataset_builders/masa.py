"""Massachusetts Buildings (Masa): aerial GeoTIFF scenes of Massachusetts with building maps.

Format: 151 RGB ``uint8`` GeoTIFF scenes of 1500 x 1500 px at 1 m/px in EPSG:26986 (NAD83 /
Massachusetts Mainland), each with a building map of the same size (white = building). Two
layouts are read, detected automatically:

* official: ``{train,valid,test}/{sat,map}/<scene>_15.tiff|.tif`` (137 / 4 / 10 scenes), as
  ``agl-bench download masa`` writes it;
* the common mirror: ``tiff/{train,val,test}/<scene>_15.tiff`` with maps in
  ``tiff/{train,val,test}_labels/<scene>_15.tif``.

Each scene gives one search area: with the defaults a 1500 x 1500 scene is one 5 x 5 area of
300 px cells, as in the GOMAA-Geo paper. The size, dtype, band and no-data rules are in
``docs/datasets.md`` and recorded in the manifest.

Licence: the imagery carries no licence beyond its publication in Mnih's thesis; use it for
research and cite it. Citation: Volodymyr Mnih, *Machine Learning for Aerial Image Labeling*,
PhD thesis, University of Toronto, 2013.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from agl_bench import __version__
from agl_bench.dataset_builders._common import (
    IMAGE_FORMATS,
    SIZE_POLICIES,
    SPLIT_ORDER,
    SceneCache,
    SceneError,
    SceneResult,
    add_build_arguments,
    build_fields,
    cache_folder,
    cache_key,
    cell_fractions,
    check_image_args,
    check_skips,
    encode_image,
    image_format_record,
    paper_splits,
    plan_fit,
    r6,
    report_skips,
    require_geo,
    skip,
    split_key,
    stream_results,
)
from agl_bench.dataset_builders.base import add_common_arguments
from agl_bench.episodes import DEFAULT_K, DEFAULT_PROTOCOL_SEED, draw_area_episodes
from agl_bench.errors import AglError, DatasetNotFoundError
from agl_bench.io import sha256_bytes
from agl_bench.manifest import ManifestWriter
from agl_bench.protocol import Grid, default_distances
from agl_bench.specs import Area, Episode

SPLIT_POLICIES = ("paper", "official")
IMAGE_SUFFIXES = (".tif", ".tiff")
MAP_SUFFIXES = (".tif", ".tiff", ".png")


@dataclass(frozen=True)
class MasaScene:
    """One scene found on disk; paths are relative to the source folder."""

    scene: str
    official_split: str
    image: str
    map: str | None


@dataclass(frozen=True)
class MasaLayout:
    """The folders of one on-disk layout: split name -> (image folder, map folder).

    ``needs_maps``: the layout is only recognised when one of its map folders exists too (plain
    ``train/val/test`` folders are too common to be taken for Masa on their own).
    """

    name: str
    folders: dict[str, tuple[str, str]]
    needs_maps: bool = False

    def matches(self, source: Path) -> bool:
        if not any((source / image).is_dir() for image, _ in self.folders.values()):
            return False
        return not self.needs_maps or any((source / m).is_dir() for _, m in self.folders.values())


#: The layouts the builder reads, in the order they are tried.
LAYOUTS = (
    MasaLayout(
        "official",
        {
            "train": ("train/sat", "train/map"),
            "val": ("valid/sat", "valid/map"),
            "test": ("test/sat", "test/map"),
        },
    ),
    MasaLayout(
        "mirror",
        {
            "train": ("tiff/train", "tiff/train_labels"),
            "val": ("tiff/val", "tiff/val_labels"),
            "test": ("tiff/test", "tiff/test_labels"),
        },
    ),
    MasaLayout(
        "mirror",
        {
            "train": ("train", "train_labels"),
            "val": ("val", "val_labels"),
            "test": ("test", "test_labels"),
        },
        needs_maps=True,
    ),
)


def _files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)


def detect_layout(source: Path) -> MasaLayout:
    """The layout of ``source``, or :class:`DatasetNotFoundError` saying what was expected."""
    if not source.is_dir():
        raise DatasetNotFoundError(
            f"Masa not found: root={str(source)!r} is not a folder; download it with "
            f"`agl-bench download masa --to {source}` or pass --source DIR"
        )
    for layout in LAYOUTS:
        if layout.matches(source):
            return layout
    found = sorted(p.name for p in source.iterdir())[:10]
    raise DatasetNotFoundError(
        f"root={str(source)!r} holds neither Masa layout: expected the official "
        f"{{train,valid,test}}/{{sat,map}}/<scene>_15.tiff or the mirror "
        f"tiff/{{train,val,test,train_labels,val_labels,test_labels}}/; found "
        f"{', '.join(found) or 'an empty folder'}. Download it with "
        f"`agl-bench download masa --to DIR` and pass --source DIR"
    )


def discover(
    source: Path, use_maps: bool
) -> tuple[MasaLayout, list[MasaScene], list[dict[str, Any]], bool]:
    """Scenes of ``source``: ``(layout, scenes, skipped, maps_present)``.

    A scene found in two folders is kept in the first and reported for the other. With maps in
    the layout, a scene without its map is reported and skipped (``use_maps=False`` ignores maps).
    """
    layout = detect_layout(source)
    maps_present = use_maps and any(
        _files(source / m, MAP_SUFFIXES) for _, m in layout.folders.values()
    )
    scenes: list[MasaScene] = []
    skipped: list[dict[str, Any]] = []
    seen: dict[str, str] = {}
    for split, (image_dir, map_dir) in layout.folders.items():
        maps = {p.stem: p for p in _files(source / map_dir, MAP_SUFFIXES)}
        for path in _files(source / image_dir, IMAGE_SUFFIXES):
            scene = path.stem
            rel = path.relative_to(source).as_posix()
            if scene in seen:
                skipped.append(
                    {
                        "scene": scene,
                        "reason": f"{rel} repeats a scene already in {seen[scene]}; a scene "
                        f"feeds one split only",
                    }
                )
                continue
            seen[scene] = rel
            map_rel = None
            if maps_present:
                if scene not in maps:
                    skipped.append(
                        {
                            "scene": scene,
                            "reason": f"no building map {map_dir}/{scene}.tif for {rel}; "
                            f"restore it or pass --ignore-maps",
                        }
                    )
                    continue
                map_rel = maps[scene].relative_to(source).as_posix()
            scenes.append(MasaScene(scene, split, rel, map_rel))
    return layout, scenes, skipped, maps_present


# -- worker ----------------------------------------------------------------------------------------
def _derive(job: dict[str, Any], image: bytes, building_map: bytes | None) -> SceneResult:
    from agl_bench.dataset_builders._geo import (
        area_footprint_lonlat,
        cell_footprints,
        read_mask,
        read_raster,
    )

    p = job["params"]
    g, cp = p["grid"], p["cell_px"]
    raster = read_raster(image, job["image_name"])
    h, w = raster.shape
    fit = plan_fit(h, w, g, g, cp, p["size_policy"])
    nodata = fit.image(raster.nodata)
    nodata_fraction = float(nodata.mean())
    if nodata_fraction > p["max_nodata"]:
        raise SceneError(
            f"no-data (pure white, black or nodata-valued pixels) covers {nodata_fraction:.1%} "
            f"of the area, more than --max-nodata {p['max_nodata']}"
        )
    buildings = None
    if building_map is not None:
        mask = read_mask(building_map, job["map_name"])
        if mask.shape != (h, w):
            raise SceneError(
                f"{job['map_name']} is {mask.shape[1]}x{mask.shape[0]} px but "
                f"{job['image_name']} is {w}x{h} px; the map must match its image"
            )
        buildings = cell_fractions(fit.image(mask), g, g, cp)
    nodata_cells = cell_fractions(nodata, g, g, cp)
    transform = fit.transform(raster.transform)
    cells = []
    for k, feet in enumerate(cell_footprints(transform, raster.crs, g, g, cp)):
        r, c = divmod(k, g)
        cell: dict[str, Any] = dict(feet)
        cell["nodata_fraction"] = r6(nodata_cells[r, c])
        cell["building_fraction"] = r6(buildings[r, c]) if buildings is not None else None
        cells.append(cell)
    meta = {
        "source": {
            "size_px": [h, w],
            "dtype": raster.dtype,
            "bands": raster.band_count,
            "used_bands": raster.used_bands,
            "rescale": raster.rescale,
        },
        "fit": fit.record(),
        "crs": raster.crs,
        "transform": [round(v, 9) for v in transform],
        "footprint_lonlat": area_footprint_lonlat(transform, raster.crs, (fit.side, fit.side)),
        "nodata_fraction": r6(nodata_fraction),
        "building_fraction": r6(buildings.mean()) if buildings is not None else None,
        "cells": cells,
    }
    ext = IMAGE_FORMATS[p["image_format"]]
    files = {f"image{ext}": encode_image(fit.pil(raster.pil()), p["image_format"], p["quality"])}
    return SceneResult(scene=job["scene"], files=files, record={"meta": meta})


def process_scene(job: dict[str, Any]) -> SceneResult:
    """Turn one scene into its area image and record (runs in a worker process)."""
    scene = job["scene"]
    name = job["image_name"]
    try:
        image = Path(job["image"]).read_bytes()
        name = job["map_name"]
        building_map = Path(job["map"]).read_bytes() if job["map"] else None
    except OSError as exc:
        return skip(scene, SceneError(f"{name} cannot be read", str(exc)))
    sources = {f"{scene}/sat": sha256_bytes(image)}
    if building_map is not None:
        sources[f"{scene}/map"] = sha256_bytes(building_map)
    cache = SceneCache(Path(job["cache"]) if job["cache"] else None)
    key = cache_key("masa", job["params"], *sorted(sources.items()))
    hit = cache.get(key, scene)
    if hit is not None:
        return hit
    try:
        result = _derive(job, image, building_map)
        result.sources = sources
    except SceneError as exc:
        result = skip(scene, exc, sources)
    cache.put(key, result)
    return result


# -- builder ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MasaBuilder:
    """Build a Masa (Massachusetts Buildings) manifest from its GeoTIFF scenes.

    Args:
        source: Folder in the official or the mirror layout.
        grid: Cells per side of the agent's grid.
        cell_px: Cell size in pixels (300 as in the paper).
        size_policy: ``crop`` (centred window, pixels untouched) or ``resize`` (bicubic, shorter
            side to ``grid * cell_px``, then the centred window; at most 2x enlargement).
        split_policy: ``paper`` (70 / 15 / 15 by scene, seeded) or ``official`` (the dataset's
            train / valid / test folders).
        split_seed: Seed of the ``paper`` split.
        max_nodata: An area whose no-data fraction exceeds this is skipped and reported.
        ignore_maps: Build without building maps (no building fractions).
        image_format: ``jpeg`` (quality ``quality``, 4:2:0) or ``png``.
        quality: JPEG quality.
        protocol_seed: Seed of the per-(area, C) episode streams.
        k: Episodes per area and distance.
        version: Manifest version.
        workers: Processes decoding scenes.
        cache_dir: Resume cache folder (default under the output folder).
        keep_cache: Keep the resume cache after success.
        strict: Fail instead of skipping a scene.
    """

    source: str
    grid: int = 5
    cell_px: int = 300
    size_policy: str = "crop"
    split_policy: str = "paper"
    split_seed: int = 0
    max_nodata: float = 0.5
    ignore_maps: bool = False
    image_format: str = "jpeg"
    quality: int = 95
    protocol_seed: int = DEFAULT_PROTOCOL_SEED
    k: int = DEFAULT_K
    version: int = 1
    workers: int = 1
    cache_dir: str | None = None
    keep_cache: bool = False
    strict: bool = False

    name: ClassVar[str] = "masa"
    summary: ClassVar[str] = "Massachusetts Buildings GeoTIFF scenes (needs --source)"
    licence: ClassVar[str] = (
        "No licence beyond the imagery's publication with the thesis cited below: use it for "
        "research and cite it"
    )
    licence_id: ClassVar[str] = "other"
    citation: ClassVar[str] = """@phdthesis{mnih2013machine,
  author = {Volodymyr Mnih},
  title  = {Machine Learning for Aerial Image Labeling},
  school = {University of Toronto},
  year   = {2013}
}"""
    homepage: ClassVar[str] = "https://www.cs.toronto.edu/~vmnih/data/"
    examples: ClassVar[tuple[str, ...]] = (
        "agl-bench download masa --to ~/data/masa",
        "agl-bench build masa --source ~/data/masa",
        "agl-bench build masa --source ~/data/masa --split-policy official --workers 4",
        "agl-bench build masa --source ~/data/archive --grid 10 --cell-px 150 --version 2",
    )

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--source", required=True, help="Masa folder (official or mirror)")
        parser.add_argument("--grid", type=int, default=5, help="cells per side (default 5)")
        parser.add_argument("--cell-px", type=int, default=300, help="cell size (default 300)")
        parser.add_argument(
            "--size-policy",
            default="crop",
            choices=SIZE_POLICIES,
            help="scenes of another size: centred crop, or resize then crop (default crop)",
        )
        parser.add_argument(
            "--split-policy",
            default="paper",
            choices=SPLIT_POLICIES,
            help="paper: 70/15/15 by scene, seeded; official: train/valid/test (default paper)",
        )
        parser.add_argument("--split-seed", type=int, default=0, help="paper split seed")
        parser.add_argument(
            "--max-nodata",
            type=float,
            default=0.5,
            help="skip areas with a larger no-data fraction (default 0.5)",
        )
        parser.add_argument("--ignore-maps", action="store_true", help="do not read building maps")
        add_build_arguments(parser)
        add_common_arguments(parser)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> MasaBuilder:
        return cls(
            source=args.source,
            grid=args.grid,
            cell_px=args.cell_px,
            size_policy=args.size_policy,
            split_policy=args.split_policy,
            split_seed=args.split_seed,
            max_nodata=args.max_nodata,
            ignore_maps=args.ignore_maps,
            **build_fields(args),
        )

    def scene_params(self) -> dict[str, Any]:
        """Parameters that change a scene's output (part of the resume-cache key)."""
        return {
            "grid": self.grid,
            "cell_px": self.cell_px,
            "size_policy": self.size_policy,
            "max_nodata": self.max_nodata,
            "image_format": self.image_format,
            "quality": self.quality if self.image_format == "jpeg" else None,
        }

    def params(self) -> dict[str, Any]:
        """Parameters recorded in the manifest (everything that changes its content)."""
        out = self.scene_params()
        out.update(
            split_policy=self.split_policy,
            split_seed=self.split_seed if self.split_policy == "paper" else None,
            ignore_maps=self.ignore_maps,
            protocol_seed=self.protocol_seed,
            k=self.k,
            version=self.version,
        )
        return out

    def policies(self) -> dict[str, Any]:
        """The documented rules this build applied, in words, for the manifest."""
        from agl_bench.dataset_builders._geo import RESCALE_RULE

        side = self.grid * self.cell_px
        return {
            "size": (
                f"centred {side}x{side} px crop, pixels untouched; smaller scenes skipped"
                if self.size_policy == "crop"
                else f"bicubic resize of the shorter side to {side} px (aspect kept, at most 2x "
                f"enlargement), then the centred {side}x{side} px window"
            ),
            "dtype": f"uint8 as is; other dtypes: {RESCALE_RULE}",
            "bands": "red/green/blue by colour tag, else bands 1-3; 1-2 bands: band 1 as grey",
            "nodata": (
                "pixels pure white, pure black, nodata-valued, NaN or alpha 0; fraction per cell "
                f"recorded; areas above {self.max_nodata} skipped"
            ),
            "split": (
                f"70/15/15 by scene, seeded permutation (seed {self.split_seed}) of every scene "
                "found, before skips"
                if self.split_policy == "paper"
                else "the dataset's train/valid/test folders"
            ),
            "image": image_format_record(self.image_format, self.quality),
        }

    def _check(self) -> None:
        if self.grid < 2:
            raise AglError(f"--grid must be >= 2, got grid={self.grid}")
        if self.cell_px < 8:
            raise AglError(f"--cell-px must be >= 8, got cell_px={self.cell_px}")
        if self.size_policy not in SIZE_POLICIES:
            raise AglError(
                f"--size-policy must be one of {SIZE_POLICIES}, got {self.size_policy!r}"
            )
        if self.split_policy not in SPLIT_POLICIES:
            raise AglError(
                f"--split-policy must be one of {SPLIT_POLICIES}, got {self.split_policy!r}"
            )
        if not 0.0 <= self.max_nodata <= 1.0:
            raise AglError(f"--max-nodata must be in 0..1, got max_nodata={self.max_nodata}")
        if self.workers < 1:
            raise AglError(f"--workers must be >= 1, got workers={self.workers}")
        check_image_args(self.image_format, self.quality)

    def build(self, root: str | os.PathLike[str], progress: bool = True) -> tuple[Path, bool]:
        """Write the manifest under ``root``; returns ``(path, created)``."""
        from tqdm import tqdm

        self._check()
        require_geo("building Masa")
        source = Path(self.source).expanduser()
        _, scenes, skipped, _ = discover(source, use_maps=not self.ignore_maps)
        if self.split_policy == "paper":
            split_of = paper_splits([s.scene for s in scenes], self.split_seed)
        else:
            split_of = {s.scene: s.official_split for s in scenes}
        grid = Grid.square(self.grid)
        distances = default_distances(grid.rows)
        writer = ManifestWriter(
            root,
            dataset="masa",
            version=self.version,
            grid=grid,
            distances=distances,
            k=self.k,
            seed=self.protocol_seed,
            modalities=("aerial",),
            builder={
                "name": "masa",
                "params": self.params(),
                "policies": self.policies(),
                "agl_bench": __version__,
            },
        )
        cache = SceneCache(cache_folder(root, writer.id, self.cache_dir))
        params = self.scene_params()
        ordered = sorted(scenes, key=lambda s: split_key(split_of[s.scene], s.scene))
        jobs = [
            {
                "scene": s.scene,
                "image": str(source / s.image),
                "image_name": s.image,
                "map": str(source / s.map) if s.map else None,
                "map_name": s.map,
                "params": params,
                "cache": str(cache.folder),
            }
            for s in ordered
        ]
        areas: dict[str, list[Area]] = {s: [] for s in SPLIT_ORDER}
        episodes: dict[str, list[Episode]] = {s: [] for s in SPLIT_ORDER}
        details: dict[str, str] = {}
        with writer:
            results = stream_results(process_scene, jobs, self.workers)
            bar = tqdm(results, total=len(jobs), desc="masa", unit="scene", disable=not progress)
            for result in bar:
                split = split_of[result.scene]
                if result.skipped is not None:
                    skipped.append({"scene": result.scene, "reason": result.skipped})
                    details[result.scene] = result.detail
                    continue
                area_id = f"masa-{result.scene}"
                for name in sorted(result.sources):
                    writer.add_source(name, result.sources[name])
                ((fname, data),) = result.files.items()
                image = writer.add_file(f"images/{split}/{area_id}{Path(fname).suffix}", data)
                areas[split].append(
                    Area(
                        area_id=area_id,
                        scene=result.scene,
                        split=split,
                        cells=(grid.rows, grid.cols),
                        cell_px=(self.cell_px, self.cell_px),
                        image=image,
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
            check_skips("masa", skipped, self.strict, sum(len(a) for a in areas.values()))
            for split in SPLIT_ORDER:
                if areas[split]:
                    eps = episodes[split] if split != "train" else None
                    writer.add_split(split, areas[split], eps)
            writer.doc["builder"]["skipped"] = skipped
            out = writer.finish()
        report_skips("masa", skipped, details)
        if not self.keep_cache:
            cache.remove()
        return out
