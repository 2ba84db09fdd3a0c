#!/usr/bin/env python3
"""Benchmark the Masa builder against rasterio's bare decode of the same scenes.

Generates ``--scenes`` Masa-size scenes (1500 x 1500 RGB ``uint8`` GeoTIFF in EPSG:26986, with a
single-band 0/255 building map each) in the official layout twice: uncompressed and stripped, as
the official Masa files are, and LZW-compressed and tiled, as many mirrors and re-exports are.
Then, for ``--rounds`` rounds, interleaved (the order rotates each round, so that a change of
load on a shared machine falls on every variant alike), each in a fresh process:

* ``decode``: rasterio alone reads every scene and map (``rasterio.open(path).read()``), one
  process: the floor, reading the data at all;
* ``build wN``: ``MasaBuilder(source=...)`` with the CLI's default options (``agl-bench build masa
  --source DIR``) and ``--workers N`` for N in ``--workers`` (default 1 and 2), the build call
  timed inside the process (interpreter start and imports excluded), peak memory measured.

Printed per compression: the median wall time of each run over the rounds, and the median over
rounds of the per-round ratio build / decode (the goal: <= 1.5 with the default workers, and
``--workers 2`` never slower than 1).

With ``--baseline-pythonpath P`` the same builds also run with ``PYTHONPATH=P`` (another
checkout of agl-bench, e.g. the previous release), interleaved too, so that before / after
numbers come from one run.

Usage: ``python benchmarks/bench_build.py [--scenes 40] [--rounds 3] [--workers 1,2]
[--baseline-pythonpath P] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIDE = 1500
COMPRESSIONS = ("none", "lzw")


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


def generate(root: Path, n: int, compress: str, seed: int = 0) -> list[tuple[Path, Path]]:
    """``n`` scenes and maps under ``root/train/{sat,map}``; returns their paths."""
    import rasterio
    from affine import Affine

    rng = np.random.default_rng(seed)
    bases = _textures(rng, 6)
    (root / "train/sat").mkdir(parents=True, exist_ok=True)
    (root / "train/map").mkdir(parents=True, exist_ok=True)
    common: dict[str, object] = {"driver": "GTiff", "width": SIDE, "height": SIDE}
    common["crs"] = "EPSG:26986"
    if compress == "lzw":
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


DECODE = """
import json, resource, sys, time
from pathlib import Path
import rasterio
root = Path(sys.argv[1])
sats = sorted((root / "train/sat").iterdir())
pairs = [(p, root / "train/map" / (p.stem + ".tif")) for p in sats]
with rasterio.open(pairs[0][0]) as ds:  # GDAL's first open, outside the timing
    ds.read(1, window=((0, 1), (0, 1)))
start, cpu = time.perf_counter(), time.process_time()
for sat, mp in pairs:
    with rasterio.open(sat) as ds:
        ds.read()
    with rasterio.open(mp) as ds:
        ds.read(1)
seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
me = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"seconds": seconds, "cpu_s": cpu, "self_mb": me.ru_maxrss / 1024}))
"""

BUILD = """
import json, resource, sys, time
from agl_bench.dataset_builders.masa import MasaBuilder
source, out, workers = sys.argv[1], sys.argv[2], int(sys.argv[3])
builder = MasaBuilder(source=source, workers=workers)  # the CLI's defaults otherwise
start = time.perf_counter()
path, _ = builder.build(out, progress=False)
seconds = time.perf_counter() - start
me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
print(json.dumps({"seconds": seconds, "cpu_s": cpu, "self_mb": me.ru_maxrss / 1024,
                  "worker_mb": kids.ru_maxrss / 1024, "manifest": str(path)}))
"""


def child(code: str, *argv: str, pythonpath: str | None = None) -> dict[str, float]:
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath
    proc = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, check=False, env=env
    )
    if proc.returncode != 0:
        raise SystemExit(f"benchmark child failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--workers", default="1,2", help="worker counts to build with")
    parser.add_argument("--baseline-pythonpath", help="also build with this PYTHONPATH")
    parser.add_argument("--dir", help="work folder (default: a temporary one, removed)")
    parser.add_argument("--json", help="write the numbers here")
    args = parser.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    work = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="agl-bench-build-"))
    runs = [(c, "decode", 0) for c in COMPRESSIONS]
    runs += [(c, f"build w{w}", w) for c in COMPRESSIONS for w in counts]
    kinds = [f"build w{w}" for w in counts]
    if args.baseline_pythonpath is not None:
        runs += [(c, f"baseline w{w}", w) for c in COMPRESSIONS for w in counts]
        kinds += [f"baseline w{w}" for w in counts]
    times: dict[tuple[str, str], list[dict[str, float]]] = {(c, k): [] for c, k, _ in runs}
    try:
        t0 = time.perf_counter()
        for compress in COMPRESSIONS:
            generate(work / compress, args.scenes, compress)
        print(
            f"generated {args.scenes} scenes of {SIDE}x{SIDE} (+ maps), uncompressed and LZW, "
            f"in {time.perf_counter() - t0:.1f} s; {os.cpu_count()} CPUs; "
            f"load average {os.getloadavg()[0]:.1f}"
        )
        for r in range(args.rounds):
            order = runs[r % len(runs) :] + runs[: r % len(runs)]
            for compress, kind, workers in order:
                source = str(work / compress)
                if kind == "decode":
                    result = child(DECODE, source)
                else:
                    out = work / f"out-{compress}-{workers}"
                    shutil.rmtree(out, ignore_errors=True)
                    path = args.baseline_pythonpath if kind.startswith("baseline") else None
                    result = child(BUILD, source, str(out), str(workers), pythonpath=path)
                times[(compress, kind)].append(result)
            print(f"round {r + 1}/{args.rounds} done (load average {os.getloadavg()[0]:.1f})")
        summary: dict[str, object] = {
            "scenes": args.scenes,
            "rounds": args.rounds,
            "cpus": os.cpu_count(),
        }
        for compress in COMPRESSIONS:
            decode = [t["seconds"] for t in times[(compress, "decode")]]
            print(
                f"\n{compress}: rasterio decode alone {statistics.median(decode):.2f} s "
                f"(median of {len(decode)})"
            )
            row: dict[str, object] = {"decode_s": decode}
            for kind in kinds:
                builds = times[(compress, kind)]
                walls = [t["seconds"] for t in builds]
                ratios = [b / d for b, d in zip(walls, decode, strict=True)]
                row[kind] = {"seconds": walls, "ratios": ratios, "runs": builds}
                print(
                    f"  {kind}: {statistics.median(walls):6.2f} s, "
                    f"{statistics.median(ratios):.2f} x decode wall (rounds: "
                    f"{', '.join(f'{x:.2f}' for x in ratios)}), peak RSS main "
                    f"{max(t['self_mb'] for t in builds):.0f} MB, largest worker "
                    f"{max(t['worker_mb'] for t in builds):.0f} MB"
                )
            for prefix in ("build", "baseline"):
                if (compress, f"{prefix} w1") not in times or 2 not in counts:
                    continue
                w1 = [t["seconds"] for t in times[(compress, f"{prefix} w1")]]
                w2 = [t["seconds"] for t in times[(compress, f"{prefix} w2")]]
                speedup = [a / b for a, b in zip(w1, w2, strict=True)]
                row[f"{prefix} w1/w2"] = speedup
                print(
                    f"  {prefix} --workers 2 vs 1: {statistics.median(speedup):.2f} x faster "
                    f"(rounds: {', '.join(f'{x:.2f}' for x in speedup)})"
                )
            summary[compress] = row
        if args.json:
            Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    finally:
        if not args.dir:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
