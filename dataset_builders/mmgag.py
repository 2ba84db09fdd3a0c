"""MM-GAG: geo-tagged ground photos with captions and an 11 x 11 grid of satellite patches each.

Format (the public release, Hugging Face dataset ``Gomaa-Geo/MM-GAG``, mirror ``MVRL/MM-GAG``):

* ``ground_images_jpg/<name>.jpg``: the ground-level photos;
* ``sat_images_patches/<original photo filename>/sat_{r}_{c}.jpg``, r, c in 0..10: 256 x 256
  satellite patches at 0.6 m/px; the centre patch (5, 5) holds the photo's location (some
  folders also hold a ``stitched_image.jpg``, not used);
* ``coords_captions.csv`` (file name and LLaVA caption, column ``Caption``) and
  ``coordinates.csv`` (file name, latitude, longitude). Columns are found by header name.

Photo, folder and CSV rows are matched by file stem (``IMG_1704.jpg``, ``IMG_1704.HEIC/``).
Each photo gives one evaluation area (split ``test``) of 11 x 11 cells. Per PROTOCOL.md each
episode carries the 5 x 5 window of the 11 x 11 grid that puts the centre cell on the sampled
goal cell, so one set of episodes serves all three goal modalities: aerial (the centre patch),
ground (the photo) and text (the caption). With K = 5, 73 areas give 365 episodes per C.

Licence: as published with the GOMAA-Geo paper on the Hugging Face hub (see its dataset card);
satellite imagery is subject to its provider's terms. Citation: Anindya Sarkar, Srikumar Sastry
et al., *GOMAA-Geo: GOal Modality Agnostic Active Geo-localization*, NeurIPS 2024.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from agl_bench import __version__
from agl_bench.dataset_builders._common import (
    HF_INSTALL,
    SceneCache,
    SceneError,
    SceneResult,
    build_fields,
    cache_folder,
    cache_key,
    check_skips,
    report_skips,
    require,
    skip,
    stream_results,
)
from agl_bench.dataset_builders.base import GOMAA_GEO_BIBTEX, add_common_arguments
from agl_bench.episodes import DEFAULT_K, DEFAULT_PROTOCOL_SEED, draw_area_episodes
from agl_bench.errors import AglError, DatasetFormatError, DatasetNotFoundError
from agl_bench.io import sha256_bytes, sha256_file
from agl_bench.manifest import ManifestWriter
from agl_bench.protocol import Grid, default_distances
from agl_bench.specs import Area, Episode

HUB_ID = "Gomaa-Geo/MM-GAG"
HUB_ID_RE = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")
PATCH_GRID = 11
PHOTO_SUFFIXES = (".jpg", ".jpeg")
FILENAME_COLUMNS = ("filename", "file_name", "image", "image_name", "name", "file")
LAT_COLUMNS = ("lat", "latitude")
LON_COLUMNS = ("lon", "lng", "long", "longitude")


# -- hub -------------------------------------------------------------------------------------------
def _offline() -> bool:
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def fetch_hub(repo_id: str, local_dir: str | None = None, revision: str | None = None) -> Path:
    """Download (or find in the local cache) a dataset repository of the Hugging Face hub.

    Raises:
        DatasetNotFoundError: Offline (``HF_HUB_OFFLINE=1`` or no network) and not cached, or the
            repository does not exist.
    """
    hub = require("huggingface_hub", HF_INSTALL, f"downloading {repo_id} from the hub")
    offline = _offline()
    try:
        path = hub.snapshot_download(
            repo_id,
            repo_type="dataset",
            revision=revision,
            local_dir=local_dir,
            local_files_only=offline,
        )
    except Exception as exc:  # the hub raises many kinds (HTTP, offline, cache, validation)
        why = (
            "offline mode is on (HF_HUB_OFFLINE=1) and it is not in the local cache"
            if offline
            else f"the hub could not be reached or refused it ({type(exc).__name__}: {exc})"
        )
        raise DatasetNotFoundError(
            f"cannot get the hub dataset {repo_id!r}: {why}. On a machine with network run "
            f"`agl-bench download mmgag --to DIR` (or `hf download {repo_id} --repo-type dataset "
            f"--local-dir DIR`), then pass --source DIR"
        ) from None
    return Path(str(path))


# -- discovery -------------------------------------------------------------------------------------
def find_root(source: Path) -> Path:
    """The folder holding ``sat_images_patches`` (``source`` or one level below)."""
    if not source.is_dir():
        raise DatasetNotFoundError(
            f"MM-GAG not found: root={str(source)!r} is not a folder; pass --source DIR or the "
            f"hub id --source {HUB_ID}"
        )
    candidates = [source, *sorted(p for p in source.iterdir() if p.is_dir())]
    for folder in candidates:
        if (folder / "sat_images_patches").is_dir() and (folder / "ground_images_jpg").is_dir():
            return folder
    listed = sorted(p.name for p in source.iterdir())[:10]
    raise DatasetNotFoundError(
        f"root={str(source)!r} is not in the MM-GAG layout: expected ground_images_jpg/, "
        f"sat_images_patches/<photo>/sat_{{r}}_{{c}}.jpg and coords_captions.csv; found "
        f"{', '.join(listed) or 'an empty folder'}"
    )


def _column(headers: list[str], names: tuple[str, ...]) -> str | None:
    lowered = {h.strip().lower(): h for h in headers}
    for name in names:
        if name in lowered:
            return lowered[name]
    return None


def read_table(path: Path, need_caption: bool) -> dict[str, dict[str, Any]]:
    """Rows of a CSV by file stem: ``{"caption"?, "lat"?, "lon"?}``, columns found by header."""
    try:
        with open(path, encoding="utf-8-sig", newline="") as handle:
            reader = csv.DictReader(handle)
            headers = list(reader.fieldnames or [])
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetFormatError(f"cannot read {path}: {exc}") from None
    name_col = _column(headers, FILENAME_COLUMNS)
    if name_col is None:
        raise DatasetFormatError(
            f"{path} has no file-name column (headers: {', '.join(headers) or 'none'}); expected "
            f"one of {', '.join(FILENAME_COLUMNS)}"
        )
    caption_col = _column(headers, ("caption",))
    if need_caption and caption_col is None:
        raise DatasetFormatError(
            f"{path} has no caption column (headers: {', '.join(headers) or 'none'}); the "
            f"public release names it 'Caption': restore the file from the release"
        )
    lat_col, lon_col = _column(headers, LAT_COLUMNS), _column(headers, LON_COLUMNS)
    out: dict[str, dict[str, Any]] = {}
    for row in rows:
        name = (row.get(name_col) or "").strip()
        if not name:
            continue
        record: dict[str, Any] = {}
        if caption_col is not None:
            record["caption"] = (row.get(caption_col) or "").strip()
        for key, col in (("lat", lat_col), ("lon", lon_col)):
            if col is not None:
                try:
                    record[key] = float(row.get(col) or "nan")
                except ValueError:
                    record[key] = None
        out.setdefault(Path(name).stem, record)
    return out


@dataclass(frozen=True)
class MmgagPhoto:
    stem: str
    photo: str
    folder: str
    caption: str
    lat: float | None
    lon: float | None


def discover(root: Path) -> tuple[list[MmgagPhoto], list[dict[str, Any]], dict[str, str]]:
    """Complete photos, the ones left out, and the checksums of the CSV files."""
    captions_csv = root / "coords_captions.csv"
    if not captions_csv.is_file():
        raise DatasetNotFoundError(
            f"{captions_csv} is missing; it holds the text goals (column 'Caption'): restore it "
            f"from the release"
        )
    captions = read_table(captions_csv, need_caption=True)
    coords: dict[str, dict[str, Any]] = {}
    sources = {"coords_captions.csv": sha256_file(captions_csv)}
    if (root / "coordinates.csv").is_file():
        coords = read_table(root / "coordinates.csv", need_caption=False)
        sources["coordinates.csv"] = sha256_file(root / "coordinates.csv")
    photos = {
        p.stem: p
        for p in sorted((root / "ground_images_jpg").iterdir())
        if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES
    }
    folders = {
        Path(p.name).stem: p for p in sorted((root / "sat_images_patches").iterdir()) if p.is_dir()
    }
    wanted = [f"sat_{r}_{c}.jpg" for r in range(PATCH_GRID) for c in range(PATCH_GRID)]
    found: list[MmgagPhoto] = []
    skipped: list[dict[str, Any]] = []
    for stem in sorted(set(photos) | set(folders)):
        reason = None
        if stem not in photos:
            reason = (
                f"sat_images_patches/{folders[stem].name}/ has no photo "
                f"ground_images_jpg/{stem}.jpg"
            )
        elif stem not in folders:
            reason = (
                f"ground_images_jpg/{photos[stem].name} has no folder sat_images_patches/{stem}.*/"
            )
        elif not captions.get(stem, {}).get("caption"):
            reason = f"ground_images_jpg/{photos[stem].name} has no caption in coords_captions.csv"
        else:
            missing = [n for n in wanted if not (folders[stem] / n).is_file()]
            if missing:
                reason = (
                    f"sat_images_patches/{folders[stem].name}/ lacks {len(missing)} of "
                    f"{len(wanted)} patches ({', '.join(missing[:3])}"
                    f"{', ...' if len(missing) > 3 else ''})"
                )
        if reason:
            skipped.append({"scene": stem, "reason": reason})
            continue
        where = {**captions.get(stem, {}), **{k: v for k, v in coords.get(stem, {}).items()}}
        found.append(
            MmgagPhoto(
                stem,
                photos[stem].relative_to(root).as_posix(),
                folders[stem].relative_to(root).as_posix(),
                captions[stem]["caption"],
                where.get("lat"),
                where.get("lon"),
            )
        )
    return found, skipped, sources


# -- worker ----------------------------------------------------------------------------------------
def _check_jpeg(data: bytes, name: str, draft: bool = False) -> tuple[int, int]:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            size = img.size
            if draft:
                img.draft("RGB", (512, 512))
            img.load()
            return size[1], size[0]
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise SceneError(
            f"{name} cannot be decoded (not an image, or truncated)", str(exc)
        ) from None


def process_photo(job: dict[str, Any]) -> SceneResult:
    """Read and check one photo and its 121 patches (runs in a worker process)."""
    stem, root = job["stem"], Path(job["root"])
    names = [f"sat_{r}_{c}.jpg" for r in range(PATCH_GRID) for c in range(PATCH_GRID)]
    files: dict[str, bytes] = {}
    try:
        for name in names:
            files[name] = (root / job["folder"] / name).read_bytes()
        files["ground" + Path(job["photo"]).suffix.lower()] = (root / job["photo"]).read_bytes()
    except OSError as exc:
        return skip(stem, SceneError(f"{job['folder']} cannot be read", str(exc)))
    sources = {f"{stem}/{Path(k).stem}": sha256_bytes(v) for k, v in files.items()}
    cache = SceneCache(Path(job["cache"]) if job["cache"] else None)
    key = cache_key("mmgag", job["params"], *sorted(sources.items()))
    hit = cache.get(key, stem)
    if hit is not None:
        return hit
    try:
        sizes = {_check_jpeg(files[n], f"{job['folder']}/{n}") for n in names}
        photo_px = _check_jpeg(
            files[next(k for k in files if k.startswith("ground"))], job["photo"], True
        )
        result = SceneResult(
            scene=stem,
            files=files,
            record={"patch_px": sorted(list(s) for s in sizes), "photo_px": list(photo_px)},
            sources=sources,
        )
    except SceneError as exc:
        result = skip(stem, exc, sources)
    cache.put(key, result)
    return result


def window_for_goal(goal: tuple[int, int], centre: int) -> tuple[int, int]:
    """Top-left of the agent's window that puts the area's centre cell on ``goal``."""
    return centre - goal[0], centre - goal[1]


# -- builder ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MmgagBuilder:
    """Build the MM-GAG manifest (evaluation only) with aerial, ground and text goals.

    Args:
        source: The release folder, or a hub id such as ``Gomaa-Geo/MM-GAG``.
        grid: Cells per side of the agent's window (5; at most 6 fits the 11 x 11 grid).
        cell_px: Cell size the patches are served at (256, their size in the release).
        revision: Hub revision, when ``source`` is a hub id.
        protocol_seed: Seed of the per-(area, C) episode streams.
        k: Episodes per area and distance.
        version: Manifest version.
        workers: Processes checking photos.
        cache_dir: Resume cache folder.
        keep_cache: Keep the resume cache after success.
        strict: Fail instead of skipping an incomplete photo.
    """

    source: str
    grid: int = 5
    cell_px: int = 256
    revision: str | None = None
    protocol_seed: int = DEFAULT_PROTOCOL_SEED
    k: int = DEFAULT_K
    version: int = 1
    workers: int = 1
    cache_dir: str | None = None
    keep_cache: bool = False
    strict: bool = False

    name: ClassVar[str] = "mmgag"
    summary: ClassVar[str] = "MM-GAG photos, captions and 11x11 patches (--source DIR|HUB_ID)"
    licence: ClassVar[str] = (
        "As stated on the dataset card of the release (Hugging Face dataset Gomaa-Geo/MM-GAG); "
        "the satellite patches are subject to their imagery provider's terms, the captions were "
        "generated with LLaVA-1.5-7b"
    )
    licence_id: ClassVar[str] = "other"
    citation: ClassVar[str] = GOMAA_GEO_BIBTEX
    homepage: ClassVar[str] = "https://huggingface.co/datasets/Gomaa-Geo/MM-GAG"
    examples: ClassVar[tuple[str, ...]] = (
        "agl-bench build mmgag --source ~/data/MM-GAG",
        f"agl-bench build mmgag --source {HUB_ID}        # downloads through huggingface_hub",
        "agl-bench run --agent random --manifest mmgag-5x5-v1 --modality text",
    )

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--source", required=True, help=f"release folder or hub id ({HUB_ID})")
        parser.add_argument("--grid", type=int, default=5, help="agent's grid (default 5)")
        parser.add_argument("--cell-px", type=int, default=256, help="cell size (default 256)")
        parser.add_argument("--revision", help="hub revision (with a hub id)")
        g = parser.add_argument_group("build")
        g.add_argument("--workers", type=int, default=1, help="processes (default 1)")
        g.add_argument("--cache-dir", help="resume cache (default under --out)")
        g.add_argument("--keep-cache", action="store_true", help="keep the resume cache")
        g.add_argument("--strict", action="store_true", help="fail instead of skipping a photo")
        add_common_arguments(parser)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> MmgagBuilder:
        return cls(
            source=args.source,
            grid=args.grid,
            cell_px=args.cell_px,
            revision=args.revision,
            **build_fields(args, images=False),
        )

    def params(self) -> dict[str, Any]:
        return {
            "grid": self.grid,
            "cell_px": self.cell_px,
            "protocol_seed": self.protocol_seed,
            "k": self.k,
            "version": self.version,
        }

    def resolve_source(self) -> Path:
        path = Path(self.source).expanduser()
        if not path.exists() and HUB_ID_RE.match(self.source):
            return fetch_hub(self.source, revision=self.revision)
        return path

    def build(self, root: str | os.PathLike[str], progress: bool = True) -> tuple[Path, bool]:
        """Write the manifest under ``root``; returns ``(path, created)``."""
        from tqdm import tqdm

        grid = Grid.square(self.grid)
        centre = PATCH_GRID // 2
        if not (grid.rows - 1 <= centre and grid.rows <= PATCH_GRID - centre):
            raise AglError(
                f"--grid {self.grid} does not fit the {PATCH_GRID}x{PATCH_GRID} patch grid with "
                f"the centre cell on every goal; use --grid {PATCH_GRID - centre} or smaller"
            )
        if self.cell_px < 8 or self.workers < 1:
            raise AglError(
                f"need --cell-px >= 8 and --workers >= 1, got {self.cell_px}, {self.workers}"
            )
        source = find_root(self.resolve_source())
        photos, skipped, csv_sources = discover(source)
        distances = default_distances(grid.rows)
        writer = ManifestWriter(
            root,
            dataset="mmgag",
            version=self.version,
            grid=grid,
            distances=distances,
            k=self.k,
            seed=self.protocol_seed,
            modalities=("aerial", "ground", "text"),
            builder={
                "name": "mmgag",
                "params": self.params(),
                "policies": {
                    "window": "per episode, the window that puts the centre patch (5, 5) on the "
                    "goal cell (PROTOCOL.md)",
                    "images": "patches and photos stored as released (no re-encoding)",
                    "split": "evaluation only: every photo is a test area",
                },
                "agl_bench": __version__,
            },
        )
        cache = SceneCache(cache_folder(root, writer.id, self.cache_dir))
        jobs = [
            {
                "stem": p.stem,
                "root": str(source),
                "folder": p.folder,
                "photo": p.photo,
                "params": {"cell_px": self.cell_px},
                "cache": str(cache.folder),
            }
            for p in photos
        ]
        by_stem = {p.stem: p for p in photos}
        areas: list[Area] = []
        episodes: list[Episode] = []
        details: dict[str, str] = {}
        with writer:
            for name, digest in csv_sources.items():
                writer.add_source(name, digest)
            results = stream_results(process_photo, jobs, self.workers)
            bar = tqdm(results, total=len(jobs), desc="mmgag", unit="photo", disable=not progress)
            for result in bar:
                if result.skipped is not None:
                    skipped.append({"scene": result.scene, "reason": result.skipped})
                    details[result.scene] = result.detail
                    continue
                photo = by_stem[result.scene]
                area_id = f"mmgag-{result.scene}"
                for name in sorted(result.sources):
                    writer.add_source(name, result.sources[name])
                patches = tuple(
                    writer.add_file(
                        f"patches/{area_id}/sat_{r}_{c}.jpg", result.files[f"sat_{r}_{c}.jpg"]
                    )
                    for r in range(PATCH_GRID)
                    for c in range(PATCH_GRID)
                )
                ground_name = next(k for k in result.files if k.startswith("ground"))
                ground = writer.add_file(
                    f"ground/{area_id}{Path(ground_name).suffix}", result.files[ground_name]
                )
                areas.append(
                    Area(
                        area_id=area_id,
                        scene=result.scene,
                        split="test",
                        cells=(PATCH_GRID, PATCH_GRID),
                        cell_px=(self.cell_px, self.cell_px),
                        patches=patches,
                        meta={
                            "photo": photo.photo,
                            "sat_folder": photo.folder,
                            "lat": photo.lat,
                            "lon": photo.lon,
                            "caption": photo.caption,
                            "centre": [centre, centre],
                            "gsd_m": 0.6,
                            **result.record,
                        },
                    )
                )
                for ep in draw_area_episodes(
                    grid, area_id, "test", distances, self.k, self.protocol_seed
                ):
                    episodes.append(
                        dataclasses.replace(
                            ep,
                            window=window_for_goal(ep.goal, centre),
                            ground=ground,
                            text=photo.caption,
                        )
                    )
            skipped.sort(key=lambda s: s["scene"])
            check_skips("mmgag", skipped, self.strict, len(areas))
            writer.add_split("test", areas, episodes)
            writer.doc["builder"]["skipped"] = skipped
            out = writer.finish()
        report_skips("mmgag", skipped, details)
        if not self.keep_cache:
            cache.remove()
        return out
