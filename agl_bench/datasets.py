"""Where manifests live, which datasets can be built, and how a ``--manifest`` is resolved.

Manifests are kept under ``$AGL_BENCH_HOME/manifests`` (default ``~/.agl-bench/manifests``).
``--manifest`` accepts a folder, a ``manifest.json``, or a manifest id such as
``synthetic-5x5-v1``. With no ``--manifest``, commands use the embedded synthetic world for the
grid asked for, and build it on first use.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Any

from agl_bench.errors import ManifestError
from agl_bench.manifest import Manifest, load_manifest, manifest_id
from agl_bench.protocol import Grid
from agl_bench.registry import Registry

#: Dataset builders, by dataset name. Targets are imported only when used.
DATASETS: Registry[Any] = Registry("dataset")
DATASETS.add(
    "synthetic",
    "agl_bench.dataset_builders.synthetic:SyntheticBuilder",
    "procedural aerial world, built offline (the default)",
)
DATASETS.add("masa", "agl_bench.dataset_builders.masa:MasaBuilder", "Massachusetts Buildings")
DATASETS.add("xbd", "agl_bench.dataset_builders.xbd:XbdBuilder", "xBD pre/post-disaster pairs")
DATASETS.add("mmgag", "agl_bench.dataset_builders.mmgag:MmgagBuilder", "MM-GAG ground/text/aerial")

DEFAULT_DATASET = "synthetic"
SYNTHETIC_VERSION = 1


def data_home() -> Path:
    """``$AGL_BENCH_HOME`` or ``~/.agl-bench``."""
    return Path(os.environ.get("AGL_BENCH_HOME", Path.home() / ".agl-bench")).expanduser()


def manifests_dir() -> Path:
    return data_home() / "manifests"


def default_manifest_path(grid: Grid) -> Path:
    return manifests_dir() / manifest_id(DEFAULT_DATASET, grid, SYNTHETIC_VERSION)


def ensure_default_manifest(grid: Grid, quiet: bool = False) -> Path:
    """The synthetic manifest for ``grid``, built on first use."""
    path = default_manifest_path(grid)
    if not (path / "manifest.json").exists():
        from agl_bench.dataset_builders.synthetic import SyntheticBuilder

        if not quiet:
            print(
                f"Building the default synthetic world for {grid.label()} into {path} "
                "(once; `agl-bench build` does the same)...",
                file=sys.stderr,
            )
        SyntheticBuilder(grid=grid.rows).build(manifests_dir(), progress=not quiet)
    return path


def reference_hashes() -> dict[str, str]:
    """Manifest id -> sha256 of the default manifests as this release builds them (from the
    packaged leaderboard's known dataset versions)."""
    import json
    from importlib import resources

    try:
        text = resources.files("agl_bench.leaderboard").joinpath("leaderboard.json").read_text()
        known = json.loads(text).get("known_manifests", {})
    except (OSError, ValueError, ModuleNotFoundError):
        return {}
    return {str(rec.get("id")): sha for sha, rec in known.items() if isinstance(rec, dict)}


_warned: set[str] = set()


def warn_if_stale(manifest: Manifest) -> None:
    """Say once when a default manifest differs from the one this release builds.

    A manifest built by an older world generator keeps its id; results on it are not comparable
    with the leaderboard's. (Other numpy / Pillow builds can also change the bytes.)
    """
    expected = reference_hashes().get(manifest.id)
    if expected and expected != manifest.sha256 and manifest.id not in _warned:
        _warned.add(manifest.id)
        print(
            f"warning: {manifest.path} (sha256 {manifest.sha256[:12]}) is not the {manifest.id} "
            f"this release builds ({expected[:12]}); it may come from an older agl-bench. "
            f"Results on it are not comparable with the leaderboard's: move it away and run "
            f"`agl-bench build` to rebuild it.",
            file=sys.stderr,
        )


def resolve_manifest(spec: str | None, grid: Grid | None = None, quiet: bool = False) -> Manifest:
    """Turn a ``--manifest`` value (or None: the default) into a loaded manifest."""
    if spec is None:
        manifest = load_manifest(ensure_default_manifest(grid or Grid.square(5), quiet=quiet))
        warn_if_stale(manifest)
        return manifest
    path = Path(spec).expanduser()
    if path.exists():
        return load_manifest(path)
    if os.sep not in spec and "/" not in spec.strip("/"):
        candidate = manifests_dir() / spec
        if candidate.exists():
            return load_manifest(candidate)
        # The default synthetic manifests (any square grid) are built on first use, by id.
        match = re.fullmatch(rf"{DEFAULT_DATASET}-(\d+)x\1-v{SYNTHETIC_VERSION}", spec)
        if match:
            default_grid = Grid.square(int(match.group(1)))
            manifest = load_manifest(ensure_default_manifest(default_grid, quiet=quiet))
            warn_if_stale(manifest)
            return manifest
    root = manifests_dir()
    built = sorted(p.parent.name for p in root.glob("*/manifest.json")) if root.exists() else []
    raise ManifestError(
        f"no manifest at {spec!r}: not a folder, and no manifest of that id in {root} "
        f"(built: {', '.join(built) or 'none yet'}); build one with `agl-bench build`"
    )
