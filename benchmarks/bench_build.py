#!/usr/bin/env python3
"""Benchmark the Masa builder against rasterio's own decode time, and check that memory is flat.

Generates ``--scenes`` Masa-size scenes (1500 x 1500 RGB ``uint8`` GeoTIFF, LZW, tiled, EPSG:26986,
with a single-band building map each) in the official layout, then in the same run:

1. decodes every scene and map with rasterio alone (the floor: reading the data at all);
2. builds the manifest with ``--workers 1`` and with ``--workers N`` (default: every core), each
   in a fresh process whose peak resident memory (its own and its workers') is measured;
3. builds a subset of ``--small`` scenes the same way, to compare peak memory at two scene counts.

Goal: builder time <= 1.5 x decode time; peak memory flat in the number of scenes.

Usage: ``python benchmarks/bench_build.py [--scenes 150] [--small 30] [--workers N] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIDE = 1500


def _textures(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """A few aerial-looking base images ``(3, SIDE, SIDE)`` to derive scenes from."""
    from PIL import Image

    out = []
    for _ in range(n):
        coarse = rng.integers(30, 225, size=(94, 94, 3)).astype(np.uint8)
        big = np.asarray(Image.fromarray(coarse).resize((SIDE, SIDE), Image.Resampling.BICUBIC))
        noise = rng.integers(-12, 12, size=big.shape, dtype=np.int16)
        out.append(
            np.clip(big.astype(np.int16) + noise, 0, 255).astype(np.uint8).transpose(2, 0, 1)
        )
    return out


def generate(root: Path, n: int, seed: int = 0) -> list[tuple[Path, Path]]:
    """``n`` scenes and maps under ``root/train/{sat,map}``; returns their paths."""
    import rasterio
    from affine import Affine

    rng = np.random.default_rng(seed)
    bases = _textures(rng, 6)
    (root / "train/sat").mkdir(parents=True, exist_ok=True)
    (root / "train/map").mkdir(parents=True, exist_ok=True)
    common = {"driver": "GTiff", "width": SIDE, "height": SIDE, "crs": "EPSG:26986"}
    common.update(compress="lzw", tiled=True, blockxsize=256, blockysize=256)
    paths = []
    for i in range(n):
        name = f"{20000000 + i}_15"
        base = bases[i % len(bases)]
        shift = tuple(int(v) for v in rng.integers(0, SIDE, size=2))
        pixels = np.roll(base, shift, axis=(1, 2))
        pixels[:, i % SIDE, :] = 255 - pixels[:, i % SIDE, :]  # every scene distinct
        transform = Affine(
            1.0, 0.0, 200000.0 + 1500.0 * (i % 40), 0.0, -1.0, 900000.0 - 1500.0 * (i // 40)
        )
        sat, mp = root / f"train/sat/{name}.tiff", root / f"train/map/{name}.tif"
        with rasterio.open(sat, "w", count=3, dtype="uint8", transform=transform, **common) as dst:
            dst.write(pixels)
        buildings = ((pixels[0] > 170) * 255).astype(np.uint8)[None]
        with rasterio.open(mp, "w", count=1, dtype="uint8", transform=transform, **common) as dst:
            dst.write(buildings)
        paths.append((sat, mp))
    return paths


def decode_all(paths: list[tuple[Path, Path]]) -> tuple[float, float]:
    """Wall and CPU seconds rasterio takes to decode every scene and map (reads included)."""
    import rasterio

    start, cpu = time.perf_counter(), time.process_time()
    for sat, mp in paths:
        with rasterio.open(sat) as ds:
            ds.read()
        with rasterio.open(mp) as ds:
            ds.read(1)
    return time.perf_counter() - start, time.process_time() - cpu


CHILD = """
import json, resource, sys, time
from agl_bench.dataset_builders.masa import MasaBuilder
source, out, workers = sys.argv[1], sys.argv[2], int(sys.argv[3])
start = time.perf_counter()
builder = MasaBuilder(source=source, split_policy="official", workers=workers)
path, _ = builder.build(out, progress=False)
seconds = time.perf_counter() - start
me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
print(json.dumps({"seconds": seconds, "cpu_s": cpu, "self_mb": me.ru_maxrss / 1024,
                  "worker_mb": kids.ru_maxrss / 1024, "manifest": str(path)}))
"""


def build_once(source: Path, out: Path, workers: int) -> dict[str, float]:
    shutil.rmtree(out, ignore_errors=True)
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(source), str(out), str(workers)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def subset(root: Path, paths: list[tuple[Path, Path]], n: int) -> Path:
    """A second source folder holding links to the first ``n`` scenes."""
    for kind in ("sat", "map"):
        (root / "train" / kind).mkdir(parents=True, exist_ok=True)
    for sat, mp in paths[:n]:
        os.symlink(sat, root / "train/sat" / sat.name)
        os.symlink(mp, root / "train/map" / mp.name)
    return root


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=150)
    parser.add_argument("--small", type=int, default=30, help="second scene count (memory)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--dir", help="work folder (default: a temporary one, removed)")
    parser.add_argument("--json", help="write the numbers here")
    args = parser.parse_args()
    work = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="agl-bench-build-"))
    try:
        t0 = time.perf_counter()
        paths = generate(work / "big", args.scenes)
        print(
            f"generated {args.scenes} scenes of {SIDE}x{SIDE} in {time.perf_counter() - t0:.1f} s"
        )
        small = subset(work / "small", paths, args.small)
        decode_all(paths[:3])  # warm up GDAL
        decode, decode_cpu = decode_all(paths)
        share = args.small / args.scenes
        results: dict[str, object] = {
            "scenes": args.scenes,
            "cpus": os.cpu_count(),
            "decode_s": decode,
            "decode_cpu_s": decode_cpu,
        }
        print(
            f"rasterio decode alone: {decode:.2f} s wall, {decode_cpu:.2f} s CPU "
            f"({args.scenes / decode:.1f} scenes/s)"
        )
        rows = []
        for label, source, n, workers in (
            ("big-w1", work / "big", args.scenes, 1),
            (f"big-w{args.workers}", work / "big", args.scenes, args.workers),
            (f"small-w{args.workers}", small, args.small, args.workers),
            ("small-w1", small, args.small, 1),
        ):
            r = build_once(source, work / f"out-{label}", workers)
            scale = 1.0 if n == args.scenes else share
            r.update(
                n=n,
                workers=workers,
                ratio=r["seconds"] / (decode * scale),
                cpu_ratio=r["cpu_s"] / (decode_cpu * scale),
                rate=n / r["seconds"],
            )
            results[label] = r
            rows.append(r)
            print(
                f"build {n:>4} scenes, workers {workers}: {r['seconds']:6.2f} s "
                f"({r['rate']:5.1f} scenes/s), {r['ratio']:.2f} x decode wall, CPU "
                f"{r['cpu_s']:.1f} s = {r['cpu_ratio']:.2f} x decode CPU, peak RSS main "
                f"{r['self_mb']:.0f} MB, largest worker/child {r['worker_mb']:.0f} MB"
            )
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    finally:
        if not args.dir:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
