"""The embedded default dataset: a procedural aerial world, built offline from a seed.

Format: each area is a PNG of ``grid * cell_px`` pixels square with a text description per cell;
see ``docs/synthetic_world.md`` for how it is generated. Licence: the generated images are
released with agl-bench (MIT). Citation: cite agl-bench.

Tracks (``docs/protocol.md``, "Tracks"):

* ``paper`` (default): world v1; 300 / 48 / 48 areas for train / val / test on 5 x 5
  (100 / 48 / 48 on 10 x 10); K = 5 episodes per area and C; on 5 x 5 the distance set is 4..8,
  on 10 x 10 it is 12..16. Id ``synthetic-5x5-v3``.
* ``search``: world v2, 8 x 8; 400 / 504 / 504 areas; K = 8 episodes per area, ordered pairs of
  distinct cells; the distance set is every C (1..14). Id ``synthetic-search-8x8-v3``.

Version 3 (the default) draws val and test from the balanced design
(:func:`~agl_bench.data.episodes.draw_balanced_split`): on 5 x 5, 48 areas x K = 5 hold every pair
at
each C equally often; on 8 x 8, 504 areas x K = 8 = 4,032 slots hold every ordered pair of
distinct cells exactly once. ``--version 2`` (or 1) rebuilds the earlier manifests, byte for byte:
each area's episodes drawn on their own, 300 / 50 / 50 and 400 / 100 / 500 areas at K = 5.

Cells of 64 px, protocol seed 0.
"""

from __future__ import annotations

import argparse
import io
import os
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from PIL import Image
from tqdm import tqdm

from agl_bench._version import __version__
from agl_bench.core.errors import AglError, unknown
from agl_bench.core.protocol import Grid
from agl_bench.core.specs import Area, Episode
from agl_bench.core.tracks import PAPER, TRACKS, Track, get_track
from agl_bench.data.datasets import SYNTHETIC_VERSION
from agl_bench.data.episodes import (
    BALANCED,
    DEFAULT_K,
    DEFAULT_PROTOCOL_SEED,
    DESIGNS,
    INDEPENDENT,
    draw_balanced_split,
    draw_track_episodes,
    stream,
)
from agl_bench.data.manifest import ManifestWriter
from agl_bench.dataset_builders._run import already_built, build_lock
from agl_bench.dataset_builders.base import GOMAA_GEO_BIBTEX, add_common_arguments
from agl_bench.worlds.synthetic import generate_area

SPLIT_ORDER = ("train", "val", "test")
#: The first synthetic manifest version whose val and test episodes are balanced by default.
BALANCED_SINCE = 3
#: Episodes per area on the search track from version 3: 504 areas x 8 = 4,032 slots, every
#: ordered pair of distinct cells of the 8 x 8 grid once.
SEARCH_K_V3 = 8
WORLDS = ("v1", "v2")


def png_bytes(image: np.ndarray) -> bytes:
    """Deterministic PNG bytes (no metadata, fixed compression)."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=6)
    return buffer.getvalue()


def _area_seed(world_seed: int, grid: int, index: int) -> int:
    return int(stream(world_seed, "synthetic-area", grid, index).integers(0, 2**63 - 1))


def _render(
    job: tuple[int, int, int, int, str],
) -> tuple[int, bytes, tuple[str, ...], dict[str, Any]]:
    index, seed, grid, cell_px, world = job
    # The paper track's world is called exactly as before tracks existed.
    area = (
        generate_area(seed, grid=grid, cell_px=cell_px)
        if world == "v1"
        else generate_area(seed, grid=grid, cell_px=cell_px, world=world)
    )
    meta = {"seed": seed, "cells": list(area.cell_semantics), "area": area.area_semantics}
    return index, png_bytes(area.image), area.cell_text, meta


@dataclass(frozen=True)
class SyntheticBuilder:
    """Build the synthetic world manifest.

    Args:
        grid: Cells per side (default the track's: 5 for paper, 8 for search; 5 and 10 are the
            paper track's grids; any >= 2 works).
        n_train: Training areas (paper: default 300 on 5 x 5; 100 on other grids, which serve
            the grid-generalisation evaluation of models trained on 5 x 5; search: 400).
        n_val: Validation areas (version 3: paper 48, search 504; versions 1-2: paper 50,
            search 100).
        n_test: Test areas (version 3: paper 48, search 504; versions 1-2: 50 and 500).
        cell_px: Cell size in pixels.
        world_seed: Seed of the world generator.
        protocol_seed: Seed of the episode streams (per (area, C) or per area and track).
        k: Episodes per area and distance (paper) or per area (search); 0: the default (5;
            version 3 search: 8).
        version: Manifest version.
        workers: Processes rendering areas (1 = in this process).
        track: ``paper`` or ``search``: which episodes, distance set and id.
        world: Synthetic world version, ``v1`` or ``v2`` (default: the track's, v1 for paper and
            v2 for search).
        design: How the val and test episodes are drawn: ``independent`` (each area on its
            own, versions 1 and 2) or ``balanced`` (every pair equally often over the split:
            :func:`~agl_bench.data.episodes.draw_balanced_split`; exactly when the split's slots are
            a multiple of the pairs, e.g. 48 paper areas, or 504 search areas at ``k = 8``);
            "": the version's (balanced from version 3).
    """

    grid: int = 0  # 0: the track's grid (5 for paper, 8 for search)
    n_train: int = -1  # -1: the default for the track and grid (see above)
    n_val: int = -1
    n_test: int = -1
    cell_px: int = 64
    world_seed: int = 0
    protocol_seed: int = DEFAULT_PROTOCOL_SEED
    k: int = 0  # 0: the default for the track and version
    version: int = SYNTHETIC_VERSION
    workers: int = field(default_factory=lambda: min(4, os.cpu_count() or 1))
    track: str = PAPER.name
    world: str = ""  # "": the track's world
    design: str = ""  # "": the version's (balanced from version 3)

    name: ClassVar[str] = "synthetic"
    summary: ClassVar[str] = "procedural aerial world, built offline (the default)"
    licence: ClassVar[str] = (
        "MIT: the generated images are released with agl-bench, under its licence"
    )
    licence_id: ClassVar[str] = "mit"
    citation: ClassVar[str] = GOMAA_GEO_BIBTEX  # the task; the world itself is agl-bench's
    homepage: ClassVar[str] = ""
    examples: ClassVar[tuple[str, ...]] = (
        "agl-bench build synthetic",
        "agl-bench build synthetic --grid 10",
        "agl-bench build synthetic --track search          # synthetic-search-8x8-v3",
        "agl-bench build synthetic --areas 20,5,5 --out /tmp/manifests --version 4",
        "agl-bench build synthetic --version 2             # the earlier synthetic-5x5-v2",
    )

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--track",
            default=PAPER.name,
            choices=sorted(TRACKS),
            help="paper (default: the GOMAA-Geo protocol, 5x5) or search (8x8, B=14, uniform "
            "pairs, pooled SR)",
        )
        parser.add_argument(
            "--grid", type=int, default=None, help="cells per side (default: 5 paper, 8 search)"
        )
        parser.add_argument(
            "--world",
            choices=WORLDS,
            default=None,
            help="synthetic world version (default: v1 for paper, v2 for search)",
        )
        parser.add_argument(
            "--areas",
            help="TRAIN,VAL,TEST area counts (paper: 300,48,48; 100,48,48 if not 5x5; search: "
            "400,504,504; versions 1-2: 300,50,50 and 400,100,500)",
        )
        parser.add_argument("--cell-px", type=int, default=64, help="cell size in px (default 64)")
        parser.add_argument(
            "--design",
            choices=DESIGNS,
            default="",
            help="val/test episodes: every pair equally often over the split (balanced, the "
            "default from version 3: exact with 48 paper areas, or 504 search areas at K 8) or "
            "each area on its own (independent, versions 1 and 2)",
        )
        parser.add_argument(
            "--k",
            type=int,
            default=None,
            help=f"episodes per area and C (search: per area; default {DEFAULT_K}, search "
            f"version 3: {SEARCH_K_V3})",
        )
        parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
        parser.add_argument(
            "--workers", type=int, default=None, help="processes (default: cores, at most 4)"
        )
        add_common_arguments(parser, version=SYNTHETIC_VERSION)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SyntheticBuilder:
        counts: dict[str, int] = {}
        if args.areas:
            try:
                train, val, test = (int(x) for x in args.areas.split(","))
            except ValueError:
                raise AglError(
                    f"--areas wants TRAIN,VAL,TEST counts such as 300,50,50; got {args.areas!r}"
                ) from None
            counts = {"n_train": train, "n_val": val, "n_test": test}
        return cls(
            grid=args.grid or 0,
            track=args.track,
            world=args.world or "",
            cell_px=args.cell_px,
            world_seed=args.seed,
            protocol_seed=args.protocol_seed,
            design=args.design or "",
            k=args.k or 0,  # None: the default (`--k 0` is refused by the CLI's bounds first)
            version=args.version,
            **({"workers": args.workers} if args.workers else {}),
            **counts,
        )

    def __post_init__(self) -> None:
        track = get_track(self.track)
        if not self.world:
            object.__setattr__(self, "world", track.world)
        if self.world not in WORLDS:
            raise unknown("world", self.world, WORLDS)
        balanced_default = self.version >= BALANCED_SINCE
        if not self.design:
            object.__setattr__(self, "design", BALANCED if balanced_default else INDEPENDENT)
        if self.design not in DESIGNS:
            raise unknown("episode design", self.design, DESIGNS)
        search = track.episodes == "uniform-pairs"
        if not self.k:
            k = SEARCH_K_V3 if search and balanced_default else DEFAULT_K
            object.__setattr__(self, "k", k)
        from agl_bench.core.limits import CLI_BOUNDS

        low, high = CLI_BOUNDS["k"]
        if not low <= self.k <= high:
            raise AglError(f"--k must be {low}..{high} episodes per area, got k={self.k}")
        if not self.grid:
            object.__setattr__(self, "grid", track.grid.rows)
        n_train = 400 if search else (300 if self.grid == 5 else 100)
        if balanced_default:  # every pair exactly equally often in val and test
            defaults = (n_train, 504, 504) if search else (n_train, 48, 48)
        else:
            defaults = (n_train, 100, 500) if search else (n_train, 50, 50)
        for name, value in zip(("n_train", "n_val", "n_test"), defaults, strict=True):
            if getattr(self, name) == -1:
                object.__setattr__(self, name, value)

    def params(self) -> dict[str, Any]:
        out = asdict(self)
        out.pop("workers")  # does not change the content
        if self.design == INDEPENDENT:  # versions 1 and 2: the parameters (and hash) they had
            out.pop("design")
        if self.track == PAPER.name and self.world == PAPER.world:
            # The paper track's v1 world: the parameters (and so the hash) of before tracks.
            out.pop("track")
            out.pop("world")
        return out

    def _jobs(self) -> list[tuple[str, int, tuple[int, int, int, int, str]]]:
        jobs = []
        counts = {"train": self.n_train, "val": self.n_val, "test": self.n_test}
        index = 0
        for split in SPLIT_ORDER:
            for _ in range(counts[split]):
                seed = _area_seed(self.world_seed, self.grid, index)
                jobs.append((split, index, (index, seed, self.grid, self.cell_px, self.world)))
                index += 1
        return jobs

    def _rendered(self, jobs: list[tuple[int, int, int, int, str]]) -> Iterator[Any]:
        if self.workers <= 1 or len(jobs) < 16:  # a pool costs more than it saves here
            yield from map(_render, jobs)
            return
        from agl_bench.dataset_builders._run import _die_with

        # Workers end with this process, even when it is killed (SIGKILL runs no clean-up).
        pool = ProcessPoolExecutor(
            max_workers=self.workers, initializer=_die_with, initargs=(os.getpid(),)
        )
        with pool:
            yield from pool.map(_render, jobs, chunksize=4)

    def build(self, root: str | os.PathLike[str], progress: bool = True) -> tuple[Path, bool]:
        """Write the manifest under ``root``; returns ``(path, created)``."""
        for name in ("n_train", "n_val", "n_test"):
            if getattr(self, name) < 0:
                raise AglError(f"{name} must be >= 0, got {name}={getattr(self, name)}")
        if self.n_val + self.n_test == 0:
            raise AglError("the synthetic world needs at least one val or test area")
        grid = Grid.square(self.grid)
        track = get_track(self.track)
        distances = track.distances_for(grid)
        writer = ManifestWriter(
            root,
            dataset="synthetic",
            version=self.version,
            grid=grid,
            distances=distances,
            k=self.k,
            seed=self.protocol_seed,
            modalities=("aerial", "text"),
            builder={"name": "synthetic", "params": self.params(), "agl_bench": __version__},
            track=track,
            design=self.design,
        )
        with build_lock(root, writer.id, wait=True):  # a concurrent first use: wait, reuse
            if already_built(writer):  # same options and code, every file intact: no rendering
                return writer.target, False
            return self._write(writer, grid, track, distances, progress)

    def _write(
        self, writer: ManifestWriter, grid: Grid, track: Track, distances: Any, progress: bool
    ) -> tuple[Path, bool]:
        jobs = self._jobs()
        split_of = {index: split for split, index, _ in jobs}
        areas: dict[str, list[Area]] = {s: [] for s in SPLIT_ORDER}
        episodes: dict[str, list[Episode]] = {s: [] for s in SPLIT_ORDER}
        with writer:
            bar = tqdm(
                self._rendered([j for _, _, j in jobs]),
                total=len(jobs),
                desc=f"synthetic {grid.label()}",
                unit="area",
                disable=not progress,
            )
            for index, png, texts, meta in bar:
                split = split_of[index]
                area_id = f"syn{self.grid}-{index:04d}"
                image = writer.add_file(f"images/{split}/{area_id}.png", png)
                area = Area(
                    area_id=area_id,
                    scene=area_id,
                    split=split,
                    cells=(grid.rows, grid.cols),
                    cell_px=(self.cell_px, self.cell_px),
                    image=image,
                    cell_text=tuple(texts),
                    meta=meta,
                )
                areas[split].append(area)
                if split != "train":
                    episodes[split].extend(
                        draw_track_episodes(
                            track, grid, area_id, split, distances, self.k, self.protocol_seed
                        )
                    )
            for split in SPLIT_ORDER:
                if self.design == BALANCED and split != "train":
                    ids = [a.area_id for a in areas[split]]
                    episodes[split] = draw_balanced_split(
                        track, grid, ids, split, distances, self.k, self.protocol_seed
                    )
                if areas[split]:
                    eps = episodes[split] if split != "train" else None
                    writer.add_split(split, areas[split], eps)
            return writer.finish()
