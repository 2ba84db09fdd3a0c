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

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from agl_bench.core.errors import AglError, DatasetNotFoundError
from agl_bench.core.specs import Area
from agl_bench.data.manifest import ManifestWriter
from agl_bench.dataset_builders._common import Scene, SceneError, SceneResult, Skip, require_geo
from agl_bench.dataset_builders._files import JUNK_RULE, list_files, listing
from agl_bench.dataset_builders._images import (
    IMAGE_FORMATS,
    MAX_UPSCALE,
    SIZE_POLICIES,
    cell_fractions,
    check_image_args,
    encode_image,
    image_format_record,
    plan_fit,
    r6,
)
from agl_bench.dataset_builders._options import option
from agl_bench.dataset_builders._run import SceneJob, threads
from agl_bench.dataset_builders.base import Discovery, SceneBuilder, stable_split

SPLIT_POLICIES = ("paper", "official")
IMAGE_SUFFIXES = (".tif", ".tiff")
MAP_SUFFIXES = (".tif", ".tiff", ".png")


# -- layouts ---------------------------------------------------------------------------------------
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
    raise DatasetNotFoundError(
        f"root={str(source)!r} holds neither Masa layout: expected the official "
        f"{{train,valid,test}}/{{sat,map}}/<scene>_15.tiff or the mirror "
        f"tiff/{{train,val,test,train_labels,val_labels,test_labels}}/; found "
        f"{listing(source)}. Download it with `agl-bench download masa --to DIR` and pass "
        f"--source DIR"
    )


def discover(source: Path, use_maps: bool) -> tuple[MasaLayout, list[Scene], list[Skip], bool]:
    """Scenes of ``source``: ``(layout, scenes, skipped, maps_present)``.

    A scene found in two folders is kept in the first and reported for the other. With maps in
    the layout, a scene without its map is reported and skipped (``use_maps=False`` ignores maps).
    Junk files (``._*``, ``.DS_Store``...) are ignored. Reasons name files, not folders, so that
    every layout of the same files gives the same manifest.
    """
    layout = detect_layout(source)
    maps_present = use_maps and any(
        list_files(source / m, MAP_SUFFIXES) for _, m in layout.folders.values()
    )
    scenes: list[Scene] = []
    skipped: list[Skip] = []
    seen: dict[str, tuple[str, str]] = {}
    for split, (image_dir, map_dir) in layout.folders.items():
        maps = {p.stem: p for p in list_files(source / map_dir, MAP_SUFFIXES)}
        for path in list_files(source / image_dir, IMAGE_SUFFIXES):
            scene = path.stem
            rel = path.relative_to(source).as_posix()
            if scene in seen:
                first_split, first_rel = seen[scene]
                skipped.append(
                    Skip(
                        scene,
                        f"{path.name} in the {split} folder repeats the scene of the "
                        f"{first_split} folder; a scene feeds one split only",
                        f"{rel} repeats {first_rel}",
                    )
                )
                continue
            seen[scene] = (split, rel)
            files = {"sat": rel}
            if maps_present:
                if scene not in maps:
                    skipped.append(
                        Skip(
                            scene,
                            f"no building map {scene}.tif for {path.name}; restore it or pass "
                            f"--ignore-maps",
                            f"expected in {map_dir}/",
                        )
                    )
                    continue
                files["map"] = maps[scene].relative_to(source).as_posix()
            scenes.append(Scene(scene, files, split))
    return layout, scenes, skipped, maps_present


# -- worker ----------------------------------------------------------------------------------------
def derive_scene(job: SceneJob, blobs: dict[str, bytes]) -> SceneResult:
    """One scene's area image and record (runs in a worker process)."""
    from agl_bench.dataset_builders._geo import (
        area_footprint_lonlat,
        cell_footprints,
        read_mask,
        read_raster,
    )

    p = job.params
    g, cp = p["grid"], p["cell_px"]
    pending_mask = (
        threads().submit(read_mask, blobs["map"], job.name("map")) if "map" in blobs else None
    )
    raster = read_raster(blobs["sat"], job.name("sat"))
    h, w = raster.shape
    fit = plan_fit(h, w, g, g, cp, p["size_policy"])
    ext = IMAGE_FORMATS[p["image_format"]]
    pending_image = threads().submit(
        lambda: encode_image(fit.pil(raster.pil()), p["image_format"], p["quality"])
    )
    nodata = fit.image(raster.nodata)
    nodata_fraction = float(nodata.mean())
    if nodata_fraction > p["max_nodata"]:
        raise SceneError(
            f"no-data (pure white, black or nodata-valued pixels) covers {nodata_fraction:.1%} "
            f"of the area, more than --max-nodata {p['max_nodata']}"
        )
    warnings: list[str] = []
    if raster.crs is None:
        warnings.append(
            f"{job.name('sat')} has no CRS: built without footprints (footprint and "
            f"footprint_lonlat are null)"
        )
    buildings = None
    encoding = None
    if pending_mask is not None:
        mask, encoding = pending_mask.result()
        if mask.shape != (h, w):
            raise SceneError(
                f"{job.name('map')} is {mask.shape[1]}x{mask.shape[0]} px but "
                f"{job.name('sat')} is {w}x{h} px; the map must match its image"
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
            "band_rule": raster.band_rule,
            "rescale": raster.rescale,
            "map_encoding": encoding,
        },
        "fit": fit.record(),
        "crs": raster.crs,
        "transform": [round(v, 9) for v in transform],
        "footprint_lonlat": area_footprint_lonlat(transform, raster.crs, (fit.side, fit.side)),
        "nodata_fraction": r6(nodata_fraction),
        "building_fraction": r6(buildings.mean()) if buildings is not None else None,
        "cells": cells,
    }
    files = {f"image{ext}": pending_image.result()}
    return SceneResult(scene=job.scene.scene, files=files, record={"meta": meta}, warnings=warnings)


# -- builder ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class MasaBuilder(SceneBuilder):
    """Build a Masa (Massachusetts Buildings) manifest from its GeoTIFF scenes.

    Options (flags ``--name-with-dashes``) are the fields below and those of
    :class:`~agl_bench.dataset_builders.base.SceneBuilder`: ``source`` (official or mirror
    layout), ``grid``, ``cell_px`` (300 as in the paper), ``size_policy`` (``crop``: centred
    window, pixels untouched; ``resize``: bicubic, shorter side to ``grid * cell_px``, then the
    centred window, at most 2x enlargement), ``split_policy`` (``paper``: 70 / 15 / 15 by a hash
    of each scene id and ``split_seed``; ``official``: the dataset's folders), ``max_nodata``,
    ``ignore_maps``, ``image_format`` / ``quality``, and the build options.
    """

    source: str = option(help="Masa folder (official or mirror layout)", record=False)
    cell_px: int = option(
        0, help="cell size in px", scene=True, shown="300; search track 187, 8 x 187 of 1500 px"
    )
    size_policy: str = option(
        "crop",
        help="scenes of another size: centred crop, or resize then crop",
        choices=SIZE_POLICIES,
        scene=True,
    )
    split_policy: str = option(
        "paper",
        help="paper: 70/15/15 by a hash of each scene id; official: train/valid/test",
        choices=SPLIT_POLICIES,
    )
    split_seed: int = option(0, help="paper split seed")
    max_nodata: float = option(0.5, help="skip areas with a larger no-data fraction", scene=True)
    ignore_maps: bool = option(False, help="do not read building maps")
    image_format: str = option(
        "jpeg", help="how area images are stored", choices=tuple(IMAGE_FORMATS), scene=True
    )
    quality: int = option(95, help="JPEG quality", scene=True)
    #: 2 since the stable splits (version 1 drew the paper split by a permutation of the scenes
    #: found, which moved when one was skipped or restored); 3 since the balanced design
    #: (version 2 is ``--design independent --version 2``).
    version: int = option(3, help="manifest version", group="manifest")

    name: ClassVar[str] = "masa"
    search_cell_px: ClassVar[int] = 187  # 8 x 187 = 1496 px of a 1500 px scene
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
        "agl-bench build masa --source ~/data/masa --track search   # masa-search-8x8-v3",
        "agl-bench build masa --source ~/data/archive --grid 10 --cell-px 150 --version 4",
    )
    derive = staticmethod(derive_scene)

    def scene_params(self) -> dict[str, Any]:
        out = super().scene_params()
        if self.image_format != "jpeg":
            out["quality"] = None
        return out

    def params(self) -> dict[str, Any]:
        out = super().params()
        if self.image_format != "jpeg":
            out["quality"] = None
        if self.split_policy != "paper":
            out["split_seed"] = None
        return out

    def policies(self) -> dict[str, Any]:
        from agl_bench.dataset_builders._geo import RESCALE_RULE

        side = self.grid * self.cell_px
        return {
            "size": (
                f"centred {side}x{side} px crop, pixels untouched; smaller scenes skipped"
                if self.size_policy == "crop"
                else f"bicubic resize of the shorter side to {side} px (aspect kept, at most "
                f"{MAX_UPSCALE:g}x enlargement), then the centred {side}x{side} px window"
            ),
            "dtype": f"uint8 as is; other dtypes: {RESCALE_RULE}",
            "bands": (
                "a paletted band through its colour map; else red/green/blue by colour tag, "
                "else bands 1-3; 1-2 bands: band 1 as grey"
            ),
            "nodata": (
                "pixels nodata-valued, NaN, alpha 0, or in the source values pure black or pure "
                f"white (dtype maximum); fraction per cell recorded; areas above "
                f"{self.max_nodata} skipped"
            ),
            "maps": (
                "not read"
                if self.ignore_maps
                else "band 1: 0/1 when its largest value is 1, 0/1 with one ignore value (not "
                "a building) when it holds 0, 1 and one other value, else 0/255 (building "
                "above 127); encoding recorded per area"
            ),
            "split": (
                f"70/15/15 in expectation: sha256 of split seed {self.split_seed} and the scene "
                "id alone decides each scene's split"
                if self.split_policy == "paper"
                else "the dataset's train/valid/test folders"
            ),
            "files": JUNK_RULE,
            "image": image_format_record(self.image_format, self.quality),
        }

    def check(self) -> None:
        super().check()  # also the options with choices
        if not 0.0 <= self.max_nodata <= 1.0:
            raise AglError(f"--max-nodata must be in 0..1, got max_nodata={self.max_nodata}")
        check_image_args(self.image_format, self.quality)

    def prepare(self) -> Path:
        require_geo("building Masa")
        return Path(self.source).expanduser()

    def discover(self, source: Path) -> Discovery:
        _, scenes, skipped, _ = discover(source, use_maps=not self.ignore_maps)
        return Discovery(source, scenes, skipped)

    def split_of(self, scene: Scene) -> str:
        if self.split_policy == "paper":
            return stable_split(scene.scene, self.split_seed)
        return scene.split or "test"

    def area(self, writer: ManifestWriter, result: SceneResult, split: str, scene: Scene) -> Area:
        area_id = f"masa-{result.scene}"
        ((fname, data),) = result.files.items()
        image = writer.add_file(f"images/{split}/{area_id}{Path(fname).suffix}", data)
        return Area(
            area_id=area_id,
            scene=result.scene,
            split=split,
            cells=(self.grid, self.grid),
            cell_px=(self.cell_px, self.cell_px),
            image=image,
            meta=result.record["meta"],
        )
