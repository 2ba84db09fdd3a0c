"""What the portable elementary functions cost the world generator, side by side.

The synthetic world computes ``sin``, ``cos``, ``exp``, ``log``, ``tanh``, ``atan``/``atan2``,
``hypot``, interpolation and its Gaussian filter with ``agl_bench.worlds._portable`` (IEEE-exact
operations only, the same bits on every CPU). This times ``generate_area`` as shipped against
the same code with those functions swapped for numpy's SIMD ufuncs and scipy's filter (fast,
but machine-dependent), interleaved round by round on the same seeds; CPU time of this process,
medians per area.

Usage::

    python benchmarks/bench_world.py --rounds 3 --seeds 12
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from scipy import ndimage

from agl_bench.worlds import _portable as P
from agl_bench.worlds.synthetic import generate_area


def _np_sincos(x: Any) -> tuple[Any, Any]:
    return np.sin(x), np.cos(x)


def _np_pow(x: Any, y: float) -> Any:
    return np.power(x, y)


def _np_gauss(image: np.ndarray, sigma: float, truncate: float = 4.0) -> np.ndarray:
    out: np.ndarray = ndimage.gaussian_filter(image, sigma, truncate=truncate)
    return out


FAST = {
    "sincos": _np_sincos,
    "sin": np.sin,
    "cos": np.cos,
    "exp": np.exp,
    "log": np.log,
    "pow": _np_pow,
    "tanh": np.tanh,
    "atan": np.arctan,
    "atan2": np.arctan2,
    "hypot": np.hypot,
    "interp": np.interp,
    "gaussian_filter": _np_gauss,
}


@contextlib.contextmanager
def numpy_functions() -> Iterator[None]:
    saved = {k: getattr(P, k) for k in FAST}
    try:
        for k, fn in FAST.items():
            setattr(P, k, fn)
        yield
    finally:
        for k, fn in saved.items():
            setattr(P, k, fn)


def _time(seeds: range, grid: int, world: str) -> list[float]:
    out = []
    for s in seeds:
        t = time.process_time()
        generate_area(s, grid=grid, cell_px=64, world=world)
        out.append(time.process_time() - t)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=12)
    args = parser.parse_args()
    seeds = range(args.seeds)
    print("| world | portable (ms / area) | numpy ufuncs (ms / area) | ratio |")
    print("|---|---:|---:|---:|")
    for grid, world in ((5, "v1"), (8, "v2")):
        portable: list[float] = []
        fast: list[float] = []
        for _ in range(args.rounds):
            portable += _time(seeds, grid, world)
            with numpy_functions():
                fast += _time(seeds, grid, world)
        a, b = statistics.median(portable) * 1e3, statistics.median(fast) * 1e3
        print(f"| {grid} x {grid}, world {world} | {a:.1f} | {b:.1f} | {a / b:.2f}x |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
