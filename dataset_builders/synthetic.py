"""The embedded default dataset: a procedural aerial world, built offline from a seed.

Format: each area is a PNG of ``grid * cell_px`` pixels square with a text description per cell;
see ``docs/synthetic_world.md`` for how it is generated. Licence: the generated images are
released with agl-bench (MIT). Citation: cite agl-bench.

Defaults: 300 / 50 / 50 areas for train / val / test on 5 x 5 (100 / 50 / 50 on 10 x 10), cells of
64 px, protocol seed 0, K = 5.
On 5 x 5 the distance set is 4..8, on 10 x 10 it is 12..16.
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

from agl_bench import __version__
from agl_bench.dataset_builders.base import add_common_arguments
from agl_bench.episodes import DEFAULT_K, DEFAULT_PROTOCOL_SEED, draw_area_episodes, stream
from agl_bench.errors import AglError
from agl_bench.manifest import ManifestWriter
from agl_bench.protocol import Grid, default_distances
from agl_bench.specs import Area, Episode
from agl_bench.worlds.synthetic import generate_area

SPLIT_ORDER = ("train", "val", "test")


def png_bytes(image: np.ndarray) -> bytes:
    """Deterministic PNG bytes (no metadata, fixed compression)."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=6)
    return buffer.getvalue()


def _area_seed(world_seed: int, grid: int, index: int) -> int:
    return int(stream(world_seed, "synthetic-area", grid, index).integers(0, 2**63 - 1))


def _render(job: tuple[int, int, int, int]) -> tuple[int, bytes, tuple[str, ...], dict[str, Any]]:
    index, seed, grid, cell_px = job
    area = generate_area(seed, grid=grid, cell_px=cell_px)
    meta = {"seed": seed, "cells": list(area.cell_semantics), "area": area.area_semantics}
    return index, png_bytes(area.image), area.cell_text, meta


@dataclass(frozen=True)
class SyntheticBuilder:
    """Build the synthetic world manifest.

    Args:
        grid: Cells per side (5 or 10 are the protocol's grids; any >= 2 works).
        n_train: Training areas (default 300 on 5 x 5; 100 on other grids, which serve the
            grid-generalisation evaluation of models trained on 5 x 5).
        n_val: Validation areas.
        n_test: Test areas.
        cell_px: Cell size in pixels.
        world_seed: Seed of the world generator.
        protocol_seed: Seed of the per-(area, C) episode streams.
        k: Episodes per area and distance.
        version: Manifest version.
        workers: Processes rendering areas (1 = in this process).
    """

    grid: int = 5
    n_train: int = -1  # -1: the default for the grid (300 on 5x5, 100 otherwise)
    n_val: int = 50
    n_test: int = 50
    cell_px: int = 64
    world_seed: int = 0
    protocol_seed: int = DEFAULT_PROTOCOL_SEED
    k: int = DEFAULT_K
    version: int = 1
    workers: int = field(default_factory=lambda: min(4, os.cpu_count() or 1))

    name: ClassVar[str] = "synthetic"
    summary: ClassVar[str] = "procedural aerial world, built offline (the default)"
    examples: ClassVar[tuple[str, ...]] = (
        "agl-bench build synthetic",
        "agl-bench build synthetic --grid 10",
        "agl-bench build synthetic --areas 20,5,5 --out /tmp/manifests --version 2",
    )

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--grid", type=int, default=5, help="cells per side (default 5)")
        parser.add_argument(
            "--areas", help="TRAIN,VAL,TEST area counts (default 300,50,50; 100,50,50 if not 5x5)"
        )
        parser.add_argument("--cell-px", type=int, default=64, help="cell size in px (default 64)")
        parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
        parser.add_argument(
            "--workers", type=int, default=None, help="processes (default: cores, at most 4)"
        )
        add_common_arguments(parser)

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
            grid=args.grid,
            cell_px=args.cell_px,
            world_seed=args.seed,
            protocol_seed=args.protocol_seed,
            version=args.version,
            **({"workers": args.workers} if args.workers else {}),
            **counts,
        )

    def __post_init__(self) -> None:
        if self.n_train == -1:
            object.__setattr__(self, "n_train", 300 if self.grid == 5 else 100)

    def params(self) -> dict[str, Any]:
        out = asdict(self)
        out.pop("workers")  # does not change the content
        return out

    def _jobs(self) -> list[tuple[str, int, tuple[int, int, int, int]]]:
        jobs = []
        counts = {"train": self.n_train, "val": self.n_val, "test": self.n_test}
        index = 0
        for split in SPLIT_ORDER:
            for _ in range(counts[split]):
                seed = _area_seed(self.world_seed, self.grid, index)
                jobs.append((split, index, (index, seed, self.grid, self.cell_px)))
                index += 1
        return jobs

    def _rendered(self, jobs: list[tuple[int, int, int, int]]) -> Iterator[Any]:
        if self.workers <= 1 or len(jobs) < 16:  # a pool costs more than it saves here
            yield from map(_render, jobs)
            return
        with ProcessPoolExecutor(max_workers=self.workers) as pool:
            yield from pool.map(_render, jobs, chunksize=4)

    def build(self, root: str | os.PathLike[str], progress: bool = True) -> tuple[Path, bool]:
        """Write the manifest under ``root``; returns ``(path, created)``."""
        for name in ("n_train", "n_val", "n_test"):
            if getattr(self, name) < 0:
                raise AglError(f"{name} must be >= 0, got {name}={getattr(self, name)}")
        if self.n_val + self.n_test == 0:
            raise AglError("the synthetic world needs at least one val or test area")
        grid = Grid.square(self.grid)
        distances = default_distances(grid.rows)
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
        )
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
                        draw_area_episodes(
                            grid, area_id, split, distances, self.k, self.protocol_seed
                        )
                    )
            for split in SPLIT_ORDER:
                if areas[split]:
                    eps = episodes[split] if split != "train" else None
                    writer.add_split(split, areas[split], eps)
            return writer.finish()
