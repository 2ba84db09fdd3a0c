"""How much does a cell's content say about where in its area it lies?

Trains the position probe (``agl_bench.worlds.probe``: logistic regression on colour statistics
or on an encoder's cached vectors) on the train split's cells and scores the test split's::

    python scripts/position_probe.py --manifest synthetic-5x5-v3
    python scripts/position_probe.py --manifest synthetic-search-8x8-v3 --features encoder

It prints top-1 against chance and the mean Manhattan error against the best constant guess.
"""

from __future__ import annotations

import argparse
import json
import sys


def main(argv: list[str] | None = None) -> int:
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.worlds.probe import manifest_cells, probe_positions

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--manifest", default=None, help="manifest id or folder (default 5x5)")
    parser.add_argument("--features", choices=["colour", "encoder"], default="colour")
    parser.add_argument("--encoder", default="default", help="encoder spec (features=encoder)")
    parser.add_argument("--train-split", default="train")
    parser.add_argument("--test-split", default="test")
    args = parser.parse_args(argv)
    manifest = resolve_manifest(args.manifest)
    encoder = None
    if args.features == "encoder":
        from agl_bench.encoders.base import make_encoder

        encoder = make_encoder(args.encoder, device="cpu")
    train_x, train_y = manifest_cells(manifest, args.train_split, args.features, encoder)
    test_x, test_y = manifest_cells(manifest, args.test_split, args.features, encoder)
    grid = manifest.grid
    result = probe_positions(train_x, train_y, test_x, test_y, grid.rows, grid.cols)
    doc = {"manifest": manifest.id, "features": args.features, **result.to_json()}
    print(json.dumps(doc))
    print(
        f"{manifest.id} ({args.features}): top-1 {result.top1:.4f} = {result.ratio:.2f}x chance "
        f"({result.chance:.4f}); mean Manhattan error {result.manhattan:.3f} vs "
        f"{result.constant_manhattan:.3f} for the best constant guess",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
