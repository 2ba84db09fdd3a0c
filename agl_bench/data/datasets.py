"""Where manifests live, which datasets can be built, and how a ``--manifest`` is resolved.

Manifests are kept under ``$AGL_BENCH_HOME/manifests`` (default ``~/.agl-bench/manifests``).
``--manifest`` accepts a folder, a ``manifest.json``, or a manifest id such as
``synthetic-5x5-v3``. With no ``--manifest``, commands use the embedded synthetic world for the
grid (and track) asked for, and build it on first use; so do the default ids
(``synthetic-5x5-v3``, ``synthetic-10x10-v3``, ``synthetic-search-8x8-v3``, any square grid) and
the earlier portable version 2 of each (``synthetic-5x5-v2``: the same areas, each area's
episodes drawn on its own).
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Any

from agl_bench.core.errors import ManifestError
from agl_bench.core.protocol import Grid
from agl_bench.core.registry import Registry
from agl_bench.core.tracks import PAPER, TRACKS, Track
from agl_bench.data.manifest import Manifest, load_manifest, manifest_id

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
#: Version of the default synthetic manifests. 2: the world's bytes are the same on every CPU
#: (``agl_bench.worlds._portable``); version 1's depended on the SIMD kernels of the machine.
#: 3: val and test come from the balanced design (every pair equally often over the split), so
#: the public test sample holds no prior beyond the track's (docs/protocol.md).
SYNTHETIC_VERSION = 3
#: Earlier default versions still built on first use by id (same bytes on every CPU).
SYNTHETIC_VERSIONS = (2, 3)


def data_home() -> Path:
    """``$AGL_BENCH_HOME`` or ``~/.agl-bench``."""
    return Path(os.environ.get("AGL_BENCH_HOME", Path.home() / ".agl-bench")).expanduser()


def manifests_dir() -> Path:
    return data_home() / "manifests"


def default_manifest_path(
    grid: Grid, track: Track = PAPER, version: int = SYNTHETIC_VERSION
) -> Path:
    return manifests_dir() / manifest_id(DEFAULT_DATASET, grid, version, track.name)


def default_builder(grid: Grid, track: Track = PAPER, version: int = SYNTHETIC_VERSION) -> Any:
    """The builder of the default synthetic manifest of ``grid`` and ``track`` (found through the
    dataset registry, so this layer imports no builder)."""
    builder = DATASETS.get(DEFAULT_DATASET)
    return builder(grid=grid.rows, track=track.name, version=version)


#: How long the first use of a default world takes on 2 shared CPU cores (measured: a fresh data
#: home, `agl-bench run --agent belief` and `--track search`; README "Quick start"), by track and
#: grid side.
FIRST_BUILD_TIME: dict[tuple[str, int], str] = {
    ("paper", 5): "about 20 s",
    ("search", 8): (
        "about 3 min; a learned agent's first run then embeds the test split, about 3.5 min "
        "more, under a bar of its own"
    ),
}


def ensure_default_manifest(
    grid: Grid, quiet: bool = False, track: Track = PAPER, version: int = SYNTHETIC_VERSION
) -> Path:
    """The synthetic manifest for ``grid`` and ``track``, built on first use."""
    path = default_manifest_path(grid, track, version)
    if not (path / "manifest.json").exists():
        if not quiet:
            what = "" if track.name == PAPER.name else f" ({track.name} track)"
            flag = "" if track.name == PAPER.name else f" --track {track.name}"
            took = FIRST_BUILD_TIME.get((track.name, grid.rows))
            usual = f", {took} on 2 CPU cores" if took and grid.rows == grid.cols else ""
            print(
                f"Building the default synthetic world for {grid.label()}{what} into {path} "
                f"(once{usual}; `agl-bench build{flag}` does the same)...",
                file=sys.stderr,
            )
        default_builder(grid, track, version).build(manifests_dir(), progress=not quiet)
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


def resolve_manifest(
    spec: str | None,
    grid: Grid | None = None,
    quiet: bool = False,
    track: Track | None = None,
) -> Manifest:
    """Turn a ``--manifest`` value (or None: the default of ``track``, the paper track unless
    given, on ``grid``, the track's grid unless given) into a loaded manifest."""
    if spec is None:
        track = track or PAPER
        path = ensure_default_manifest(grid or track.grid, quiet=quiet, track=track)
        manifest = load_manifest(path)
        warn_if_stale(manifest)
        return manifest
    path = Path(spec).expanduser()
    if path.exists():
        return load_manifest(path)
    if os.sep not in spec and "/" not in spec.strip("/"):
        candidate = manifests_dir() / spec
        if candidate.exists():
            return load_manifest(candidate)
        # The default synthetic manifests (any square grid, any track) are built on first use,
        # by id: synthetic-5x5-v3 (paper), synthetic-search-8x8-v3 (search), and their v2.
        others = "|".join(re.escape(t) for t in sorted(TRACKS) if t != PAPER.name)
        versions = "|".join(str(v) for v in SYNTHETIC_VERSIONS)
        match = re.fullmatch(
            rf"{DEFAULT_DATASET}-(?:(?P<track>{others})-)?(?P<n>\d+)x(?P=n)-v(?P<v>{versions})",
            spec,
        )
        if match:
            default_grid = Grid.square(int(match.group("n")))
            default_track = TRACKS[match.group("track") or PAPER.name]
            known = reference_hashes()
            if known and spec not in known:
                # A typo (synthetic-7x7-v3 for synthetic-5x5-v3) must not build a new world.
                n = match.group("n")
                flag = "" if default_track.name == PAPER.name else f" --track {default_track.name}"
                raise ManifestError(
                    f"unknown manifest id {spec!r}: the default worlds built on first use by id "
                    f"are {', '.join(sorted(known))}; a world of another grid is built by "
                    f"`agl-bench build synthetic --grid {n}{flag}` first (then --manifest "
                    f"{spec}), or run with --grid {n}{flag} in place of --manifest"
                )
            path = ensure_default_manifest(
                default_grid, quiet=quiet, track=default_track, version=int(match.group("v"))
            )
            manifest = load_manifest(path)
            warn_if_stale(manifest)
            return manifest
    raise no_manifest(spec)


def no_manifest(spec: str) -> ManifestError:
    """The error for a ``--manifest`` that names nothing: what is built, and what to do."""
    root = manifests_dir()
    built = sorted(p.parent.name for p in root.glob("*/manifest.json")) if root.exists() else []
    hint = "build one with `agl-bench build`"
    old = re.fullmatch(rf"({DEFAULT_DATASET}-(?:[a-z]+-)?(\d+)x\2)-v1", spec)
    if old and SYNTHETIC_VERSION > 1:
        hint = (
            f"{spec} was the default world of agl-bench releases before manifest version 2, "
            f"whose bytes depended on the CPU that built it; this release builds "
            f"{old.group(1)}-v{SYNTHETIC_VERSION} (the same world up to a few pixels, the same "
            f"bytes on every CPU, balanced test episodes) and {old.group(1)}-v2 (its episodes "
            f"drawn as v1's were): use one of those ids"
        )
    return ManifestError(
        f"no manifest at {spec!r}: not a folder, and no manifest of that id in {root} "
        f"(built: {', '.join(built) or 'none yet'}); {hint}"
    )


def locate_manifest(spec: str) -> Path:
    """The folder of a built manifest given as ``--manifest`` takes it (a folder, a
    ``manifest.json``, ``~`` expanded, or an id under the data home), without loading or
    building it (``agl-bench verify`` checks what is on disk)."""
    path = Path(spec).expanduser()
    if path.exists():
        return path
    if os.sep not in spec and "/" not in spec.strip("/"):
        candidate = manifests_dir() / spec
        if candidate.exists():
            return candidate
    raise no_manifest(spec)
