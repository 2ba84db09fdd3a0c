"""What every dataset builder provides, so that ``agl-bench build NAME`` can drive it, and the one
skeleton the real-data builders share.

A builder is a class with:

* ``name`` and ``summary`` class attributes;
* ``add_arguments(parser)``: its own command-line flags (keep imports of heavy libraries such as
  rasterio inside methods, so that ``agl-bench --help`` stays fast);
* ``from_args(args)``: build an instance from parsed flags;
* ``build(root, progress=True) -> (path, created)``: write the manifest under ``root`` with
  :class:`agl_bench.data.manifest.ManifestWriter` (atomic, immutable versions) and return its folder
  and whether it was new.

Optional metadata, read by ``agl-bench export`` for the dataset card (``licence``: the terms in
words, as the dataset states them; ``licence_id``: the Hugging Face licence identifier, ``other``
when none fits; ``citation``: BibTeX; ``homepage``). A builder without them exports with the
licence ``unknown``.

:class:`SceneBuilder` is that, for datasets made of scenes on disk (Masa, xBD, MM-GAG). A
subclass declares its options once, as :func:`._options.option` fields (flags, parsed values and
recorded parameters follow from them), and its file knowledge: :meth:`~SceneBuilder.discover`
(the dataset root to scenes and skips), ``derive`` (one scene's source bytes to its stored files
and record, in a worker) and :meth:`~SceneBuilder.area` (a result to its manifest area). The
skeleton owns the loop: splits, the resume cache, the ordered parallel stream, skips and warnings,
episodes, the atomic write and the clean-up of a killed build.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

from agl_bench._version import __version__
from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid
from agl_bench.core.specs import Area, Episode
from agl_bench.core.tracks import PAPER, TRACKS, UNIFORM_PAIRS, Track
from agl_bench.data.episodes import (
    BALANCED,
    DEFAULT_K,
    DEFAULT_PROTOCOL_SEED,
    DESIGNS,
    INDEPENDENT,
    draw_balanced_split,
    draw_track_episodes,
)
from agl_bench.data.manifest import ManifestWriter
from agl_bench.dataset_builders._common import Scene, SceneResult, Skip
from agl_bench.dataset_builders._options import (
    _options,
    add_option_arguments,
    option,
    options_from_args,
    recorded,
)
from agl_bench.dataset_builders._run import (
    SceneCache,
    SceneJob,
    build_lock,
    cache_folder,
    run_job,
    sigterm_as_exit,
    stream_results,
)

SPLIT_ORDER = ("train", "val", "test")
SPLIT_FRACTIONS = (0.70, 0.15, 0.15)
#: Episodes per area of a real build on the search track: 25, as many as the paper track's
#: K = 5 at each of its five distances, so both tracks rest on the same number per area.
SEARCH_K_REAL = 25


@runtime_checkable
class DatasetBuilder(Protocol):
    name: ClassVar[str]
    summary: ClassVar[str]
    # Optional (see the module docstring): licence, licence_id, citation, homepage.

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None: ...

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> DatasetBuilder: ...

    def build(self, root: str | os.PathLike[str], progress: bool = True) -> tuple[Path, bool]: ...


def add_common_arguments(parser: argparse.ArgumentParser, version: int = 1) -> None:
    """Flags every builder shares: ``--out``, ``--version`` (default ``version``),
    ``--protocol-seed``, ``--quiet``."""
    parser.add_argument("--out", help="folder that will hold the manifest (default: the data home)")
    parser.add_argument(
        "--version", type=int, default=version, help=f"manifest version (default {version})"
    )
    parser.add_argument("--protocol-seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


#: The paper that defines the task (the GOMAA-Geo protocol), as BibTeX.
GOMAA_GEO_BIBTEX = """@inproceedings{sarkar2024gomaa,
  title     = {GOMAA-Geo: GOal Modality Agnostic Active Geo-localization},
  author    = {Sarkar, Anindya and Sastry, Srikumar and Pirinen, Aleksis and Zhang, Chongjie and
               Jacobs, Nathan and Vorobeychik, Yevgeniy},
  booktitle = {Advances in Neural Information Processing Systems (NeurIPS)},
  year      = {2024}
}"""


# -- splits ----------------------------------------------------------------------------------------
def stable_split(
    scene: str, seed: int, fractions: tuple[float, float, float] = SPLIT_FRACTIONS
) -> str:
    """The split of one scene from its id and the seed alone: the first 8 bytes of
    ``sha256("agl-bench-split:<seed>:<scene>")`` as a number u in [0, 1); test when
    u < test fraction, val when u < test + val fraction, else train. No other scene, present,
    missing or skipped, can move it."""
    digest = hashlib.sha256(f"agl-bench-split:{int(seed)}:{scene}".encode()).digest()
    u = int.from_bytes(digest[:8], "big") / 2.0**64
    if u < fractions[2]:
        return "test"
    if u < fractions[2] + fractions[1]:
        return "val"
    return "train"


def paper_splits(scenes: Iterable[str], seed: int) -> dict[str, str]:
    """:func:`stable_split` of each scene (70 / 15 / 15 in expectation)."""
    return {scene: stable_split(scene, seed) for scene in sorted(set(scenes))}


def split_key(split: str, scene: str) -> tuple[int, str]:
    return SPLIT_ORDER.index(split), scene


# -- skips and warnings ---------------------------------------------------------------------------
def check_skips(dataset: str, skipped: list[Skip], strict: bool, built: int) -> None:
    """Fail when nothing could be built, or on any skip under ``--strict`` (naming the first
    skipped scene by id)."""
    if strict and skipped:
        first = min(skipped, key=lambda s: s.scene)
        raise AglError(
            f"{dataset}: {len(skipped)} scene(s) cannot be used (--strict), first "
            f"{first.scene}: {first.reason}; fix or remove those files, or drop --strict "
            f"to skip them"
        )
    if built == 0:
        reasons = sorted({s.reason for s in skipped})
        raise AglError(
            f"{dataset}: no scene could be built, so no manifest was written; reasons: "
            f"{'; '.join(reasons) if reasons else 'no scene found'}"
        )


def report(dataset: str, skipped: list[Skip], warnings: list[dict[str, str]]) -> None:
    """Print the skipped scenes and the warnings on stderr (both are in the manifest too)."""
    if skipped:
        print(
            f"{dataset}: skipped {len(skipped)} scene(s), recorded in the manifest:",
            file=sys.stderr,
        )
        for item in skipped:
            line = f"  {item.scene}: {item.reason}"
            print(line + (f" [{item.detail}]" if item.detail else ""), file=sys.stderr)
    if warnings:
        print(f"{dataset}: {len(warnings)} warning(s), recorded in the manifest:", file=sys.stderr)
        for w in warnings:
            print(f"  {w['scene']}: {w['warning']}", file=sys.stderr)


# -- the skeleton ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Discovery:
    """What :meth:`SceneBuilder.discover` found: the dataset root, the usable scenes, the ones
    left out, and checksums of dataset-level source files (tables) by name."""

    root: Path
    scenes: list[Scene]
    skipped: list[Skip]
    sources: dict[str, str] = field(default_factory=dict)


def default_workers() -> int:
    """One worker per core, at most 4."""
    return max(1, min(4, os.cpu_count() or 1))


#: Fewer scenes than this build in this process alone by default: a pool's start-up (a spawned
#: interpreter importing rasterio per worker) is not repaid. Measured with
#: ``benchmarks/bench_build.py`` on 2 cores, ``--workers 2`` against 1: 0.72x to 0.84x at 20
#: scenes, 0.97x to 1.01x at 40, 1.07x to 1.16x at 80 (docs/datasets.md).
POOL_MIN_SCENES = 64


def auto_workers(scenes: int) -> int:
    """The default ``--workers`` for a build of ``scenes`` scenes: 1 below
    :data:`POOL_MIN_SCENES`, else :func:`default_workers`, so that the default is never slower
    than one worker where it was measured."""
    return 1 if scenes < POOL_MIN_SCENES else default_workers()


@dataclass(frozen=True, kw_only=True)
class SceneBuilder:
    """The loop every real-data builder shares (see the module doc). Options below are common;
    a subclass adds its own with :func:`option` and overrides the file-knowledge hooks."""

    source: str = option(help="dataset folder", record=False)
    track: str = option(
        PAPER.name,
        help="the protocol whose episodes the manifest holds: paper (K pairs per area and C "
        "of the paper's distance set) or search (8 x 8, B = 14, K = 25 ordered pairs per area "
        "uniform among all pairs of distinct cells; docs/protocol.md, docs/datasets.md)",
        choices=tuple(TRACKS),
        group="manifest",
    )
    grid: int = option(0, help="cells per side", scene=True, shown="the track's: 5, search 8")
    cell_px: int = option(
        0, help="cell size in px", scene=True, shown="300, search: the dataset's (docs/datasets.md)"
    )
    protocol_seed: int = option(DEFAULT_PROTOCOL_SEED, help="episode seed", group="manifest")
    k: int = option(0, help=None)  # 0: the track's (paper K = 5 per C, search 25 per area)
    design: str = option(
        BALANCED,
        help="val/test episodes: every pair at each C equally often over the split (balanced, "
        "the default since manifest version 2; docs/protocol.md) or each area on its own "
        "(independent, as version 1 drew them)",
        choices=DESIGNS,
        group="manifest",
    )
    #: 2 since the balanced design (version 1: each area's episodes drawn on its own; rebuild it
    #: with ``--design independent --version 1``).
    version: int = option(2, help="manifest version", group="manifest")
    workers: int = option(
        0,
        help="processes decoding scenes",
        shown=f"one per core, at most 4, for {POOL_MIN_SCENES} scenes or more; else 1",
        record=False,
        group="build",
    )
    cache_dir: str | None = option(
        None,
        help="resume cache (default: <out>/.build-cache/<manifest id>, removed after success)",
        record=False,
        group="build",
    )
    keep_cache: bool = option(
        False, help="keep the resume cache after a successful build", record=False, group="build"
    )
    strict: bool = option(
        False,
        help="fail instead of skipping a scene that cannot be used",
        record=False,
        group="build",
    )

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    examples: ClassVar[tuple[str, ...]] = ()
    unit: ClassVar[str] = "scene"
    modalities: ClassVar[tuple[str, ...]] = ("aerial",)
    #: Cell size in px when ``--cell-px`` is not given: the paper track's, and the search
    #: track's (the largest that cuts the track's grid from the dataset's scenes; 0: none).
    paper_cell_px: ClassVar[int] = 300
    search_cell_px: ClassVar[int] = 0
    #: The splits the dataset's split policy fills (an evaluation-only dataset: test).
    split_names: ClassVar[tuple[str, ...]] = SPLIT_ORDER

    def __post_init__(self) -> None:
        # Defaults that depend on the track, resolved once; an unknown track is check()'s.
        track = TRACKS.get(self.track, PAPER)
        search = track.episodes == UNIFORM_PAIRS
        if self.grid == 0:
            object.__setattr__(self, "grid", track.grid.rows)
        if self.cell_px == 0:
            cell = self.search_cell_px if search else self.paper_cell_px
            object.__setattr__(self, "cell_px", cell or self.paper_cell_px)
        if self.k == 0:
            object.__setattr__(self, "k", SEARCH_K_REAL if search else DEFAULT_K)

    @property
    def protocol(self) -> Track:
        """The track whose episodes this build writes."""
        return TRACKS[self.track]

    def manifest_modalities(self) -> tuple[str, ...]:
        """The goal modalities the manifest's episodes serve (default: the dataset's)."""
        return self.modalities

    @staticmethod
    def derive(job: SceneJob, blobs: dict[str, bytes]) -> SceneResult:
        """One scene's source bytes by role to its stored files and record; runs in workers, so
        a subclass sets it to a module-level function: ``derive = staticmethod(fn)``."""
        raise NotImplementedError

    # -- options -----------------------------------------------------------------------------------
    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        add_option_arguments(parser, cls)
        parser.add_argument(
            "--out", help="folder that will hold the manifest (default: the data home)"
        )
        parser.add_argument("--quiet", action="store_true", help="no progress bar")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SceneBuilder:
        return cls(**options_from_args(cls, args))

    @property
    def dataset(self) -> str:
        return self.name

    def scene_params(self) -> dict[str, Any]:
        """Options that change a scene's derived files (part of the resume-cache key)."""
        return recorded(self, scene_only=True)

    def params(self) -> dict[str, Any]:
        """Options recorded in the manifest (everything that changes its content)."""
        out = recorded(self)
        if self.design == INDEPENDENT:  # manifests from before designs keep their hash
            out.pop("design", None)
        if self.track == PAPER.name:  # paper builds keep the hash they had before tracks
            out.pop("track", None)
        return out

    def policies(self) -> dict[str, Any]:
        """The documented rules this build applied, in words, for the manifest."""
        return {}

    def check(self) -> None:
        """Refuse option values that cannot work, before any file is read."""
        if self.grid < 2:
            raise AglError(f"--grid must be >= 2, got grid={self.grid}")
        if self.cell_px < 8:
            raise AglError(f"--cell-px must be >= 8, got cell_px={self.cell_px}")
        if self.workers < 0:  # 0: chosen by the build's size (auto_workers)
            raise AglError(f"--workers must be >= 1, got workers={self.workers}")
        for f in _options(type(self)):  # every option declared with choices, in one place
            choices = f.metadata["choices"]
            value = getattr(self, f.name)
            if choices and value not in choices:
                flag = f.name.replace("_", "-")
                raise AglError(f"--{flag} must be one of {tuple(choices)}, got {f.name}={value!r}")

    # -- file knowledge (per dataset) --------------------------------------------------------------
    def prepare(self) -> Path:
        """Check the optional dependencies; return the folder (or download) to discover."""
        return Path(self.source).expanduser()

    def discover(self, source: Path) -> Discovery:
        raise NotImplementedError

    def split_of(self, scene: Scene) -> str:
        """The split of a scene (default: the one its layout gives, else test)."""
        return scene.split or "test"

    def area(self, writer: ManifestWriter, result: SceneResult, split: str, scene: Scene) -> Area:
        """Store a built scene's files with ``writer`` and return its area."""
        raise NotImplementedError

    def episodes(self, grid: Grid, area: Area, scene: Scene) -> list[Episode]:
        """The fixed evaluation episodes of an area (not called for train)."""
        track = self.protocol
        drawn = draw_track_episodes(
            track,
            grid,
            area.area_id,
            area.split,
            track.distances_for(grid),
            self.k,
            self.protocol_seed,
        )
        return self.decorate(area, scene, drawn)

    def decorate(self, area: Area, scene: Scene, episodes: list[Episode]) -> list[Episode]:
        """What a dataset adds to an area's drawn episodes (windows, photos, texts); none."""
        return episodes

    def balanced(
        self, grid: Grid, split: str, areas: list[Area], scenes: dict[str, Scene]
    ) -> list[Episode]:
        """A split's episodes from the balanced design, decorated per area."""
        drawn = draw_balanced_split(
            self.protocol,
            grid,
            [a.area_id for a in areas],
            split,
            self.protocol.distances_for(grid),
            self.k,
            self.protocol_seed,
        )
        by_area: dict[str, list[Episode]] = {}
        for e in drawn:
            by_area.setdefault(e.area_id, []).append(e)
        return [
            e for a in areas for e in self.decorate(a, scenes[a.scene], by_area.get(a.area_id, []))
        ]

    # -- the loop ----------------------------------------------------------------------------------
    def writer(self, root: str | os.PathLike[str]) -> ManifestWriter:
        grid = Grid.square(self.grid)
        return ManifestWriter(
            root,
            dataset=self.dataset,
            version=self.version,
            grid=grid,
            distances=self.protocol.distances_for(grid),
            k=self.k,
            seed=self.protocol_seed,
            modalities=self.manifest_modalities(),
            builder={
                "name": self.name,
                "params": self.params(),
                "policies": self.policies(),
                "agl_bench": __version__,
            },
            design=self.design,
            track=self.protocol,
        )

    def build(self, root: str | os.PathLike[str], progress: bool = True) -> tuple[Path, bool]:
        """Write the manifest under ``root``; returns ``(path, created)``."""
        self.check()
        found = self.discover(self.prepare())
        split_of = {s.scene: self.split_of(s) for s in found.scenes}
        writer = self.writer(root)
        with sigterm_as_exit(), build_lock(root, writer.id):
            cache = SceneCache(cache_folder(root, writer.id, self.cache_dir))
            out = self._run(writer, found, split_of, cache, progress)
        if not self.keep_cache:
            cache.remove()
        return out

    def _run(
        self,
        writer: ManifestWriter,
        found: Discovery,
        split_of: dict[str, str],
        cache: SceneCache,
        progress: bool,
    ) -> tuple[Path, bool]:
        from tqdm import tqdm

        grid = Grid.square(self.grid)
        params = self.scene_params()
        scenes = {s.scene: s for s in found.scenes}
        ordered = sorted(found.scenes, key=lambda s: split_key(split_of[s.scene], s.scene))
        resume = cache.folder is not None and any(cache.folder.glob("*.json"))
        jobs = [
            SceneJob(
                builder=self.name,
                scene=s,
                root=str(found.root),
                params=params,
                cache=str(cache.folder) if cache.folder else None,
                resume=resume,
                derive=type(self).derive,
            )
            for s in ordered
        ]
        areas: dict[str, list[Area]] = {s: [] for s in SPLIT_ORDER}
        episodes: dict[str, list[Episode]] = {s: [] for s in SPLIT_ORDER}
        skipped = list(found.skipped)
        warnings: list[dict[str, str]] = []
        with writer:
            for name in sorted(found.sources):
                writer.add_source(name, found.sources[name])
            workers = self.workers or auto_workers(len(jobs))
            results = stream_results(run_job, jobs, workers)
            bar = tqdm(
                results, total=len(jobs), desc=self.dataset, unit=self.unit, disable=not progress
            )
            for result in bar:
                if result.skipped is not None:
                    skipped.append(Skip(result.scene, result.skipped, result.detail))
                    continue
                split = split_of[result.scene]
                for name in sorted(result.sources):
                    writer.add_source(name, result.sources[name])
                area = self.area(writer, result, split, scenes[result.scene])
                areas[split].append(area)
                if split != "train":
                    episodes[split].extend(self.episodes(grid, area, scenes[result.scene]))
                warnings.extend({"scene": result.scene, "warning": w} for w in result.warnings)
            skipped.sort(key=lambda s: (s.scene, s.reason))
            check_skips(self.dataset, skipped, self.strict, sum(len(a) for a in areas.values()))
            for split in SPLIT_ORDER:
                if self.design == BALANCED and split != "train" and areas[split]:
                    episodes[split] = self.balanced(grid, split, areas[split], scenes)
                if areas[split]:
                    evaluation = episodes[split] if split != "train" else None
                    writer.add_split(split, areas[split], evaluation)
            writer.doc["builder"]["skipped"] = [s.record() for s in skipped]
            held = {s: len(areas[s]) for s in SPLIT_ORDER}
            for split in self.split_names:
                if not areas[split]:  # said, never silent: `run --split` would find nothing
                    counts = ", ".join(f"{s} {n}" for s, n in held.items())
                    warnings.append(
                        {
                            "scene": "(all)",
                            "warning": f"the {split} split is empty (areas: {counts}); build "
                            f"from more scenes or with another split policy to evaluate on it",
                        }
                    )
            if warnings:
                writer.doc["builder"]["warnings"] = warnings
            out = writer.finish()
        report(self.dataset, skipped, warnings)
        return out
