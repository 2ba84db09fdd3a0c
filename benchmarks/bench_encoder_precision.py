"""What float64 costs the default encoder, side by side with the float32 it replaced.

The default encoder computes in float64 so that its cached float16 vectors are the same on every
CPU, thread count and batch (docs/protocol.md, "Reproducibility"). This encodes the same cell
patches and cell texts of a small synthetic test split with the shipped encoder (float64) and
with the same weights in float32, interleaved round by round, and reports CPU seconds of this
process, the ratio, and the share of float16 elements on which the two precisions differ.

Usage::

    python benchmarks/bench_encoder_precision.py --areas 20 --rounds 2
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from typing import Any

import numpy as np
import torch

from agl_bench.data.areas import AreaStore
from agl_bench.data.manifest import load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.encoders.default import DefaultEncoder


def _float32(encoder: DefaultEncoder) -> DefaultEncoder:
    encoder.model.float()
    encoder.sentence.model.float()
    encoder.dtype = torch.float32
    return encoder


def _cpu(fn: Any, *args: Any) -> tuple[float, np.ndarray]:
    start = time.process_time()
    out = np.asarray(fn(*args)).astype(np.float16)
    return time.process_time() - start, out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--areas", type=int, default=20, help="test areas (25 cells each)")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        builder = SyntheticBuilder(n_train=1, n_val=1, n_test=args.areas, workers=1)
        manifest = load_manifest(builder.build(tmp, progress=False)[0])
        store = AreaStore(manifest)
        areas = list(manifest.areas("test").values())
        patches = np.concatenate(
            [np.asarray(store.cells(a.area_id)).reshape(-1, 64, 64, 3) for a in areas]
        )
        texts = [t for a in areas for t in (a.cell_text or ())]
    e64, e32 = DefaultEncoder(), _float32(DefaultEncoder())
    times: dict[str, list[float]] = {k: [] for k in ("p64", "p32", "t64", "t32")}
    outs: dict[str, np.ndarray] = {}
    for _ in range(args.rounds):
        for key, enc, fn, items in (
            ("p64", e64, "encode_aerial", patches),
            ("p32", e32, "encode_aerial", patches),
            ("t64", e64, "encode_text", texts),
            ("t32", e32, "encode_text", texts),
        ):
            seconds, outs[key] = _cpu(getattr(enc, fn), items)
            times[key].append(seconds)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{len(patches)} patches, {len(texts)} texts, torch threads {torch.get_num_threads()}")
    print("| what | float64 CPU s | float32 CPU s | ratio | float16 elements that differ |")
    print("|---|---:|---:|---:|---:|")
    for name, a, b in (("patches", "p64", "p32"), ("texts", "t64", "t32")):
        differ = float(np.mean(outs[a] != outs[b]))
        print(f"| {name} | {med[a]:.2f} | {med[b]:.2f} | {med[a] / med[b]:.2f}x | {differ:.2%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
