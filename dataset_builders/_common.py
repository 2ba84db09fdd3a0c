"""What the real-data builders (Masa, xBD, MM-GAG) share.

* optional dependencies, imported inside functions so that ``agl-bench --help`` stays fast;
* :class:`SceneResult`, the one thing a worker hands back per scene (files, record, sources,
  or the reason it was skipped);
* :class:`SceneCache`: finished per-scene outputs on disk, keyed by the source checksums and the
  build parameters, so that an interrupted build resumes and ends at the same manifest hash;
* :func:`stream_results`: scenes processed in order, in parallel, with a bounded number in flight
  so that memory does not grow with the number of scenes;
* deterministic image encoding, seeded scene splits and the skip report.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import multiprocessing
import os
import shutil
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

import numpy as np

from agl_bench import __version__
from agl_bench.episodes import stream
from agl_bench.errors import AglError, DependencyError
from agl_bench.io import canonical_json, sha256_bytes

#: Bumped whenever a worker's output for the same input and parameters changes.
CACHE_FORMAT = 1
SPLIT_ORDER = ("train", "val", "test")
IMAGE_FORMATS = {"jpeg": ".jpg", "png": ".png"}

GEO_INSTALL = 'pip install "agl-bench[geo]"'
HF_INSTALL = 'pip install "agl-bench[hf]"'


# -- optional dependencies -------------------------------------------------------------------------
def require(module: str, install: str, why: str) -> ModuleType:
    """Import ``module`` or raise :class:`DependencyError` holding the ``pip install`` command."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise DependencyError(
            f"{why} needs the Python package {module.split('.')[0]!r}, which is not installed "
            f"({exc}); install it with: {install}"
        ) from None


def require_geo(why: str) -> None:
    """Check that rasterio, shapely and pyproj import (the ``geo`` extra)."""
    for module in ("rasterio", "shapely", "pyproj"):
        require(module, GEO_INSTALL, why)


# -- per-scene results ---------------------------------------------------------------------------
class SceneError(Exception):
    """A scene that cannot be used. ``reason`` goes into the manifest (so it names no absolute
    path and no library message); ``detail`` is printed in the build report only."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


@dataclass
class SceneResult:
    """What a worker returns for one scene.

    Attributes:
        scene: Scene id.
        files: Derived files by short name (``image.jpg``...), stored into the manifest.
        record: Builder-specific JSON facts (area meta, sizes...).
        sources: Source checksums by source name.
        skipped: Why the scene was left out (fixed text, recorded in the manifest), or None.
        detail: Library message behind a skip, for the report only.
        cached: True when the result came from the resume cache.
    """

    scene: str
    files: dict[str, bytes] = field(default_factory=dict)
    record: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    skipped: str | None = None
    detail: str = ""
    cached: bool = False


def skip(scene: str, error: SceneError, sources: dict[str, str] | None = None) -> SceneResult:
    return SceneResult(
        scene=scene, sources=dict(sources or {}), skipped=error.reason, detail=error.detail
    )


# -- resume cache ----------------------------------------------------------------------------------
def cache_key(builder: str, params: dict[str, Any], *parts: object) -> str:
    """The cache key of one scene: builder, parameters, source checksums, code versions."""
    doc = {
        "builder": builder,
        "cache_format": CACHE_FORMAT,
        "agl_bench": __version__,
        "params": params,
        "parts": [str(p) for p in parts],
    }
    return sha256_bytes(canonical_json(doc).encode("utf-8"))


@dataclass(frozen=True)
class SceneCache:
    """Finished per-scene outputs of one build, so that an interrupted build resumes.

    ``<key>.json`` is written last, after every payload file, so an entry whose JSON exists is
    complete; payloads are checked against the sha256 the JSON lists before use.

    Args:
        folder: Cache folder, or None for no cache.
    """

    folder: Path | None

    def get(self, key: str, scene: str) -> SceneResult | None:
        if self.folder is None:
            return None
        index = self.folder / f"{key}.json"
        try:
            doc = json.loads(index.read_text(encoding="utf-8"))
            files: dict[str, bytes] = {}
            for name, digest in doc["files"].items():
                data = (self.folder / f"{key}.{name}").read_bytes()
                if sha256_bytes(data) != digest:
                    return None
                files[name] = data
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return SceneResult(
            scene=scene,
            files=files,
            record=doc["record"],
            sources=doc["sources"],
            skipped=doc["skipped"],
            detail=doc.get("detail", ""),
            cached=True,
        )

    def put(self, key: str, result: SceneResult) -> None:
        if self.folder is None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        for name, data in result.files.items():
            _write_quick(self.folder / f"{key}.{name}", data)
        doc = {
            "files": {name: sha256_bytes(data) for name, data in result.files.items()},
            "record": result.record,
            "sources": result.sources,
            "skipped": result.skipped,
            "detail": result.detail,
        }
        _write_quick(self.folder / f"{key}.json", canonical_json(doc).encode("utf-8"))

    def remove(self) -> None:
        """Delete the cache (and its ``.build-cache`` parent once empty)."""
        if self.folder is None or not self.folder.exists():
            return
        shutil.rmtree(self.folder, ignore_errors=True)
        if self.folder.parent.name == ".build-cache":
            with contextlib.suppress(OSError):  # other builds' caches are still there
                self.folder.parent.rmdir()


def _write_quick(path: Path, data: bytes) -> None:
    """Write through a temporary name and a rename, without fsync: a cache entry that a crash
    leaves incomplete fails its sha256 check and is recomputed."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def cache_folder(root: str | os.PathLike[str], manifest_id: str, cache_dir: str | None) -> Path:
    """``--cache-dir`` or ``<root>/.build-cache/<manifest id>``."""
    if cache_dir:
        return Path(cache_dir).expanduser() / manifest_id
    return Path(root) / ".build-cache" / manifest_id


# -- parallel, ordered, bounded ------------------------------------------------------------------
J = TypeVar("J")
R = TypeVar("R")


def stream_results(fn: Callable[[J], R], jobs: Sequence[J], workers: int) -> Iterator[R]:
    """``map(fn, jobs)`` in job order, in ``workers`` processes with at most ``2 * workers`` jobs
    in flight, so that finished results never pile up in memory.

    ``fn`` must be a module-level function (workers are started with ``spawn``).
    """
    if workers <= 1:
        for job in jobs:
            yield fn(job)
        return
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)
    pending: deque[Future[R]] = deque()
    queue = iter(jobs)
    try:
        for job in queue:
            pending.append(pool.submit(fn, job))
            if len(pending) >= 2 * workers:
                break
        while pending:
            result = pending.popleft().result()
            for job in queue:
                pending.append(pool.submit(fn, job))
                break
            yield result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# -- images ----------------------------------------------------------------------------------------
def encode_image(image: Any, fmt: str, quality: int) -> bytes:
    """Deterministic bytes of an RGB image (Pillow image or ``(H, W, 3)`` uint8 array): JPEG
    (4:2:0, no metadata) or PNG."""
    from PIL import Image

    buffer = io.BytesIO()
    pil = image if isinstance(image, Image.Image) else Image.fromarray(np.ascontiguousarray(image))
    if fmt == "jpeg":
        pil.save(buffer, format="JPEG", quality=int(quality), subsampling=2, optimize=False)
    elif fmt == "png":
        pil.save(buffer, format="PNG", compress_level=6)
    else:
        raise AglError(f"image format must be one of {sorted(IMAGE_FORMATS)}, got {fmt!r}")
    return buffer.getvalue()


def image_format_record(fmt: str, quality: int) -> dict[str, Any]:
    """How derived images are stored, as recorded in the manifest."""
    if fmt == "jpeg":
        return {"format": "jpeg", "quality": int(quality), "subsampling": "4:2:0"}
    return {"format": "png", "lossless": True}


def check_image_args(fmt: str, quality: int) -> None:
    if fmt not in IMAGE_FORMATS:
        raise AglError(f"--image-format must be one of {sorted(IMAGE_FORMATS)}, got {fmt!r}")
    if not 1 <= int(quality) <= 100:
        raise AglError(f"--quality must be 1..100, got quality={quality}")


def cell_fractions(mask: np.ndarray, rows: int, cols: int, cell_px: int) -> np.ndarray:
    """Per-cell mean of a ``(rows * cell_px, cols * cell_px)`` boolean mask, ``(rows, cols)``."""
    if not mask.any():
        return np.zeros((rows, cols))
    blocks = mask.reshape(rows, cell_px, cols, cell_px)
    counts = blocks.sum(axis=3, dtype=np.int64).sum(axis=1)
    return np.asarray(counts / float(cell_px * cell_px))


def r6(value: float) -> float:
    """Round a fraction for the manifest (stable text across platforms)."""
    return round(float(value), 6)


# -- splits ----------------------------------------------------------------------------------------
def paper_splits(
    scenes: Iterable[str], seed: int, fractions: tuple[float, float, float] = (0.70, 0.15, 0.15)
) -> dict[str, str]:
    """Assign scenes to train / val / test in the given proportions, by a seeded permutation of
    the sorted scene ids. ``val`` and ``test`` get ``round(fraction * n)`` scenes each, at least
    one test scene once there are two scenes; train gets the rest."""
    ordered = sorted(set(scenes))
    n = len(ordered)
    n_val = int(np.floor(fractions[1] * n + 0.5))
    n_test = int(np.floor(fractions[2] * n + 0.5))
    if n >= 2:
        n_test = max(n_test, 1)
    n_val = min(n_val, max(n - n_test, 0))
    order = stream(seed, "scene-split").permutation(n)
    out: dict[str, str] = {}
    for rank, index in enumerate(order):
        if rank < n_test:
            split = "test"
        elif rank < n_test + n_val:
            split = "val"
        else:
            split = "train"
        out[ordered[int(index)]] = split
    return out


# -- CLI bits --------------------------------------------------------------------------------------
def add_build_arguments(parser: argparse.ArgumentParser, image_format: str = "jpeg") -> None:
    """Flags the real-data builders share (besides :func:`base.add_common_arguments`)."""
    g = parser.add_argument_group("build")
    g.add_argument("--workers", type=int, default=1, help="processes decoding scenes (default 1)")
    g.add_argument(
        "--image-format",
        default=image_format,
        choices=sorted(IMAGE_FORMATS),
        help=f"how derived area images are stored (default {image_format})",
    )
    g.add_argument("--quality", type=int, default=95, help="JPEG quality (default 95)")
    g.add_argument(
        "--cache-dir",
        help="resume cache (default: <out>/.build-cache/<manifest id>, removed after success)",
    )
    g.add_argument(
        "--keep-cache", action="store_true", help="keep the resume cache after a successful build"
    )
    g.add_argument(
        "--strict", action="store_true", help="fail instead of skipping a scene that cannot be used"
    )


def build_fields(args: argparse.Namespace, images: bool = True) -> dict[str, Any]:
    """Builder fields set by the shared flags (``add_common_arguments`` and, for the scene
    builders, :func:`add_build_arguments`; ``images=False`` for builders without image flags)."""
    fields: dict[str, Any] = {
        "protocol_seed": args.protocol_seed,
        "version": args.version,
        "workers": args.workers,
        "cache_dir": args.cache_dir,
        "keep_cache": args.keep_cache,
        "strict": args.strict,
    }
    if images:
        fields.update(image_format=args.image_format, quality=args.quality)
    return fields


def report_skips(dataset: str, skipped: list[dict[str, Any]], details: dict[str, str]) -> None:
    """Print the skipped scenes on stderr (they are also recorded in the manifest)."""
    if not skipped:
        return
    print(f"{dataset}: skipped {len(skipped)} scene(s), recorded in the manifest:", file=sys.stderr)
    for item in skipped:
        extra = details.get(item["scene"], "")
        line = f"  {item['scene']}: {item['reason']}"
        print(line + (f" [{extra}]" if extra else ""), file=sys.stderr)


def check_skips(dataset: str, skipped: list[dict[str, Any]], strict: bool, built: int) -> None:
    """Fail when nothing could be built, or on any skip under ``--strict``."""
    if strict and skipped:
        first = skipped[0]
        raise AglError(
            f"{dataset}: {len(skipped)} scene(s) cannot be used (--strict), first "
            f"{first['scene']}: {first['reason']}; fix or remove those files, or drop --strict "
            f"to skip them"
        )
    if built == 0:
        reasons = sorted({s["reason"] for s in skipped})
        raise AglError(
            f"{dataset}: no scene could be built, so no manifest was written; reasons: "
            f"{'; '.join(reasons) if reasons else 'no scene found'}"
        )


def split_key(split: str, scene: str) -> tuple[int, str]:
    return SPLIT_ORDER.index(split), scene


# -- size policy -----------------------------------------------------------------------------------
SIZE_POLICIES = ("crop", "resize")
MAX_UPSCALE = 2.0


@dataclass(frozen=True)
class Fit:
    """How a scene of ``source`` pixels becomes one square area of ``side`` pixels.

    ``crop``: the centred ``side x side`` window, pixels untouched; scenes with a side under
    ``side`` are too small. ``resize``: scaled (bicubic, aspect kept) so that the shorter side is
    ``side``, then the centred window; scenes that would need more than ``MAX_UPSCALE`` times
    enlargement are too small.
    """

    policy: str
    source: tuple[int, int]
    resized: tuple[int, int]
    offset: tuple[int, int]
    side: int

    def record(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "source_px": list(self.source),
            "resized_px": list(self.resized),
            "window": [self.offset[0], self.offset[1], self.side, self.side],
        }

    def image(self, image: np.ndarray) -> np.ndarray:
        """Apply to ``(H, W, 3)`` uint8 pixels (bicubic) or an ``(H, W)`` bool mask (nearest)."""
        from PIL import Image

        if self.resized != self.source:
            if image.dtype == bool:
                pil = Image.fromarray(image.astype(np.uint8) * 255)
                pil = pil.resize((self.resized[1], self.resized[0]), Image.Resampling.NEAREST)
                image = np.asarray(pil) > 127
            else:
                pil = Image.fromarray(np.ascontiguousarray(image))
                pil = pil.resize((self.resized[1], self.resized[0]), Image.Resampling.BICUBIC)
                image = np.asarray(pil)
        y, x = self.offset
        return np.ascontiguousarray(image[y : y + self.side, x : x + self.side])

    def pil(self, image: Any) -> Any:
        """Apply to a Pillow image (bicubic resize, then the centred window)."""
        from PIL import Image

        if self.resized != self.source:
            image = image.resize((self.resized[1], self.resized[0]), Image.Resampling.BICUBIC)
        y, x = self.offset
        if (y, x) == (0, 0) and image.size == (self.side, self.side):
            return image
        return image.crop((x, y, x + self.side, y + self.side))

    def transform(self, t: tuple[float, ...]) -> tuple[float, float, float, float, float, float]:
        """The affine transform of the area image, given the source image's."""
        a, b, c, d, e, f = t
        sy = self.source[0] / self.resized[0]
        sx = self.source[1] / self.resized[1]
        y0, x0 = self.offset
        # area pixel (x, y) -> source pixel ((x + x0) * sx, (y + y0) * sy)
        return (
            a * sx,
            b * sy,
            a * sx * x0 + b * sy * y0 + c,
            d * sx,
            e * sy,
            d * sx * x0 + e * sy * y0 + f,
        )

    def points(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Source pixel coordinates to area pixel coordinates."""
        sy = self.resized[0] / self.source[0]
        sx = self.resized[1] / self.source[1]
        return x * sx - self.offset[1], y * sy - self.offset[0]


def plan_fit(height: int, width: int, rows: int, cols: int, cell_px: int, policy: str) -> Fit:
    """The :class:`Fit` of a scene, or :class:`SceneError` when it is too small for the grid."""
    if rows != cols:
        raise AglError(f"real-data builders use square grids, got {rows}x{cols}")
    side = rows * cell_px
    if policy not in SIZE_POLICIES:
        raise AglError(f"size policy must be one of {SIZE_POLICIES}, got {policy!r}")
    too_small = SceneError(
        f"scene of {width}x{height} px is too small for a {rows}x{cols} grid of {cell_px} px "
        f"cells ({side}x{side} px) under --size-policy {policy}"
    )
    if policy == "crop":
        if min(height, width) < side:
            raise too_small
        offset = ((height - side) // 2, (width - side) // 2)
        return Fit(policy, (height, width), (height, width), offset, side)
    scale = side / min(height, width)
    if scale > MAX_UPSCALE:
        raise too_small
    if height <= width:
        resized = (side, max(side, round(width * scale)))
    else:
        resized = (max(side, round(height * scale)), side)
    offset = ((resized[0] - side) // 2, (resized[1] - side) // 2)
    return Fit(policy, (height, width), resized, offset, side)
