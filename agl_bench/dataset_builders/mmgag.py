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

import csv
import dataclasses
import io
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from agl_bench.core.errors import AglError, DatasetFormatError, DatasetNotFoundError
from agl_bench.core.specs import Area, Episode
from agl_bench.core.tracks import UNIFORM_PAIRS
from agl_bench.data.io import sha256_file
from agl_bench.data.manifest import ManifestWriter
from agl_bench.dataset_builders._common import (
    HF_INSTALL,
    Scene,
    SceneError,
    SceneResult,
    Skip,
    require,
)
from agl_bench.dataset_builders._files import JUNK_RULE, list_dirs, list_files, listing
from agl_bench.dataset_builders._options import option
from agl_bench.dataset_builders._run import SceneJob
from agl_bench.dataset_builders.base import GOMAA_GEO_BIBTEX, Discovery, SceneBuilder

HUB_ID = "Gomaa-Geo/MM-GAG"
HUB_ID_RE = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")
PATCH_GRID = 11
PATCH_NAMES = tuple(f"sat_{r}_{c}" for r in range(PATCH_GRID) for c in range(PATCH_GRID))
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
    for folder in (source, *list_dirs(source)):
        if (folder / "sat_images_patches").is_dir() and (folder / "ground_images_jpg").is_dir():
            return folder
    raise DatasetNotFoundError(
        f"root={str(source)!r} is not in the MM-GAG layout: expected ground_images_jpg/, "
        f"sat_images_patches/<photo>/sat_{{r}}_{{c}}.jpg and coords_captions.csv; found "
        f"{listing(source)}"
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


def discover(root: Path) -> tuple[list[Scene], list[Skip], dict[str, str]]:
    """Complete photos, the ones left out, and the checksums of the CSV files. Paths in reasons
    are relative to the dataset root."""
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
    photos = {p.stem: p for p in list_files(root / "ground_images_jpg", PHOTO_SUFFIXES)}
    folders = {Path(p.name).stem: p for p in list_dirs(root / "sat_images_patches")}
    found: list[Scene] = []
    skipped: list[Skip] = []
    patches: dict[str, dict[str, str]] = {}  # per photo stem: patch name -> file name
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
            # ``sat_0_0.JPG`` is as good as ``sat_0_0.jpg`` (photos are matched the same way).
            have = {p.stem: p.name for p in list_files(folders[stem], PHOTO_SUFFIXES)}
            patches[stem] = have
            missing = [f"{n}.jpg" for n in PATCH_NAMES if n not in have]
            if missing:
                reason = (
                    f"sat_images_patches/{folders[stem].name}/ lacks {len(missing)} of "
                    f"{len(PATCH_NAMES)} patches ({', '.join(missing[:3])}"
                    f"{', ...' if len(missing) > 3 else ''})"
                )
        if reason:
            skipped.append(Skip(stem, reason))
            continue
        where = {**captions.get(stem, {}), **coords.get(stem, {})}
        folder = folders[stem].relative_to(root).as_posix()
        photo = photos[stem].relative_to(root).as_posix()
        files = {name: f"{folder}/{patches[stem][name]}" for name in PATCH_NAMES}
        files["ground"] = photo
        info = {
            "photo": photo,
            "sat_folder": folder,
            "caption": captions[stem]["caption"],
            "lat": where.get("lat"),
            "lon": where.get("lon"),
        }
        found.append(Scene(stem, files, "test", info))
    return found, skipped, sources


# -- worker ----------------------------------------------------------------------------------------
def _jpeg_size(data: bytes, name: str, draft: bool = False) -> tuple[int, int]:
    """``(height, width)`` of a JPEG, decoded in full (so a truncated file fails here)."""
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


def derive_photo(job: SceneJob, blobs: dict[str, bytes]) -> SceneResult:
    """Check one photo and its 121 patches (runs in a worker process): every patch decodes and
    is ``cell_px`` square, as the environment serves it."""
    cell = job.params["cell_px"]
    sizes = {n: _jpeg_size(blobs[n], job.scene.files[n]) for n in PATCH_NAMES}
    wrong = [n for n in PATCH_NAMES if sizes[n] != (cell, cell)]
    if wrong:
        h, w = sizes[wrong[0]]
        raise SceneError(
            f"{job.scene.files[wrong[0]]} is {w}x{h} px, not --cell-px {cell} square ({len(wrong)} "
            f"of {len(PATCH_NAMES)} patches differ); pass --cell-px with the release's patch size"
        )
    photo_px = _jpeg_size(blobs["ground"], job.scene.info["photo"], True)
    files = {f"{n}.jpg": blobs[n] for n in PATCH_NAMES}
    files["ground" + Path(job.scene.files["ground"]).suffix.lower()] = blobs["ground"]
    return SceneResult(
        scene=job.scene.scene,
        files=files,
        record={"patch_px": [[cell, cell]], "photo_px": list(photo_px)},
    )


def window_for_goal(goal: tuple[int, int], centre: int) -> tuple[int, int]:
    """Top-left of the agent's window that puts the area's centre cell on ``goal``."""
    return centre - goal[0], centre - goal[1]


# -- builder ---------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class MmgagBuilder(SceneBuilder):
    """Build the MM-GAG manifest (evaluation only) with aerial, ground and text goals.

    Options (flags ``--name-with-dashes``): ``source`` (the release folder, or a hub id such as
    ``Gomaa-Geo/MM-GAG``), ``grid`` (the agent's window, 5; at most 6 fits the 11 x 11 grid),
    ``cell_px`` (256: the patches' size in the release; patches of another size are skipped),
    ``revision`` (hub revision), and those of
    :class:`~agl_bench.dataset_builders.base.SceneBuilder`.
    """

    source: str = option(help=f"release folder or hub id ({HUB_ID})", record=False)
    grid: int = option(0, help="agent's grid", scene=True, shown="5; search track 8")
    cell_px: int = option(256, help="patch size in px (the release's: 256)", scene=True)
    revision: str | None = option(None, help="hub revision (with a hub id)", record=False)

    name: ClassVar[str] = "mmgag"
    summary: ClassVar[str] = "MM-GAG photos, captions and 11x11 patches (--source DIR|HUB_ID)"
    unit: ClassVar[str] = "photo"
    split_names: ClassVar[tuple[str, ...]] = ("test",)
    modalities: ClassVar[tuple[str, ...]] = ("aerial", "ground", "text")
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
        "agl-bench run --agent random --manifest mmgag-5x5-v2 --modality text",
        "agl-bench build mmgag --source ~/data/MM-GAG --track search  # aerial goals only",
    )
    derive = staticmethod(derive_photo)

    @property
    def searching(self) -> bool:
        return self.protocol.episodes == UNIFORM_PAIRS

    def manifest_modalities(self) -> tuple[str, ...]:
        # Ground and text goals exist only at the photo's cell: on the search track the goal
        # is uniform over the window, so only aerial goals (any patch) can serve it.
        return ("aerial",) if self.searching else self.modalities

    def fixed_window(self) -> tuple[int, int]:
        """The search track's one window per area: the grid centred on the 11 x 11 patches
        (top-left ``(11 - grid) // 2`` in each axis; ``(1, 1)`` for 8 x 8, holding the photo's
        patch (5, 5))."""
        top = (PATCH_GRID - self.grid) // 2
        return top, top

    def policies(self) -> dict[str, Any]:
        if self.searching:
            top = self.fixed_window()[0]
            window = (
                f"search track: one {self.grid}x{self.grid} window per area, patches "
                f"{top}..{top + self.grid - 1} in each axis of the {PATCH_GRID}x{PATCH_GRID} "
                "grid; goals uniform over it, aerial only (ground and text goals exist only at "
                "the photo's patch, docs/datasets.md)"
            )
        else:
            window = (
                "per episode, the window that puts the centre patch (5, 5) on the goal cell "
                "(PROTOCOL.md)"
            )
        return {
            "window": window,
            "images": "patches and photos stored as released (no re-encoding); patches must be "
            f"{self.cell_px} px square",
            "split": "evaluation only: every photo is a test area",
            "files": JUNK_RULE,
        }

    def check(self) -> None:
        super().check()
        centre = PATCH_GRID // 2
        if self.searching:
            if self.grid > PATCH_GRID:
                raise AglError(
                    f"--grid {self.grid} is larger than the {PATCH_GRID}x{PATCH_GRID} patch "
                    f"grid; use --grid {PATCH_GRID} or smaller"
                )
            return
        if not (self.grid - 1 <= centre and self.grid <= PATCH_GRID - centre):
            raise AglError(
                f"--grid {self.grid} does not fit the {PATCH_GRID}x{PATCH_GRID} patch grid with "
                f"the centre cell on every goal; use --grid {PATCH_GRID - centre} or smaller"
            )

    def prepare(self) -> Path:
        path = Path(self.source).expanduser()
        if not path.exists() and HUB_ID_RE.match(self.source):
            path = fetch_hub(self.source, revision=self.revision)
        return find_root(path)

    def discover(self, source: Path) -> Discovery:
        photos, skipped, sources = discover(source)
        return Discovery(source, photos, skipped, sources)

    def area(self, writer: ManifestWriter, result: SceneResult, split: str, scene: Scene) -> Area:
        area_id = f"mmgag-{result.scene}"
        patches = tuple(
            writer.add_file(f"patches/{area_id}/{n}.jpg", result.files[f"{n}.jpg"])
            for n in PATCH_NAMES
        )
        ground_name = next(k for k in result.files if k.startswith("ground"))
        writer.add_file(f"ground/{area_id}{Path(ground_name).suffix}", result.files[ground_name])
        centre = PATCH_GRID // 2
        return Area(
            area_id=area_id,
            scene=result.scene,
            split="test",
            cells=(PATCH_GRID, PATCH_GRID),
            cell_px=(self.cell_px, self.cell_px),
            patches=patches,
            meta={
                "photo": scene.info["photo"],
                "sat_folder": scene.info["sat_folder"],
                "lat": scene.info["lat"],
                "lon": scene.info["lon"],
                "caption": scene.info["caption"],
                "centre": [centre, centre],
                "gsd_m": 0.6,
                **result.record,
            },
        )

    def decorate(self, area: Area, scene: Scene, episodes: list[Episode]) -> list[Episode]:
        if self.searching:
            window = self.fixed_window()
            return [dataclasses.replace(ep, window=window) for ep in episodes]
        centre = PATCH_GRID // 2
        ground = f"ground/{area.area_id}{Path(scene.files['ground']).suffix.lower()}"
        return [
            dataclasses.replace(
                ep,
                window=window_for_goal(ep.goal, centre),
                ground=ground,
                text=area.meta["caption"],
            )
            for ep in episodes
        ]
