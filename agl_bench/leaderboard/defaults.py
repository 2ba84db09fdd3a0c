"""Regenerate the packaged leaderboard (a maintainer's tool).

The packaged ``leaderboard.json`` holds the paper's reported rows (:mod:`.reported`) and the known
dataset versions: the default synthetic manifests, built here in the data home. Run::

    python -m agl_bench.leaderboard.defaults            # rewrite the packaged board
    python -m agl_bench.leaderboard.defaults --check    # exit 1 if it is out of date

after the synthetic world or the reported rows change. The board keeps no verified entries.
Earlier default versions the packaged board already knows (``synthetic-5x5-v2``) stay known, so
results on them can still be submitted; they are listed beside the current ones.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agl_bench.data.io import atomic_write_bytes
from agl_bench.data.manifest import Manifest
from agl_bench.leaderboard.board import PACKAGED_BOARD, check_board, serialise
from agl_bench.leaderboard.reported import reported_entries
from agl_bench.leaderboard.schema import LEADERBOARD_SCHEMA_VERSION
from agl_bench.leaderboard.submit import manifest_record

DEFAULT_MANIFESTS = ("synthetic-5x5-v3", "synthetic-10x10-v3", "synthetic-search-8x8-v3")
#: Earlier default versions kept known (results on them stay submittable).
EARLIER_MANIFESTS = ("synthetic-5x5-v2", "synthetic-10x10-v2", "synthetic-search-8x8-v2")
TITLE = "agl-bench leaderboard"


def default_board(manifests: Sequence[Manifest]) -> dict[str, Any]:
    """The packaged board for these known manifests."""
    doc = {
        "schema_version": LEADERBOARD_SCHEMA_VERSION,
        "title": TITLE,
        "known_manifests": {m.sha256: manifest_record(m) for m in manifests},
        "entries": reported_entries(),
    }
    return check_board(doc, "the default leaderboard")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m agl_bench.leaderboard.defaults", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", default=str(PACKAGED_BOARD), help="board to write")
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if it differs")
    args = parser.parse_args(argv)
    from agl_bench.data.datasets import resolve_manifest

    manifests = [resolve_manifest(spec) for spec in (*DEFAULT_MANIFESTS, *EARLIER_MANIFESTS)]
    data = serialise(default_board(manifests))
    if args.check:
        target = Path(args.out)
        same = target.exists() and target.read_bytes() == data
        print(f"{args.out}: {'up to date' if same else 'out of date: regenerate it'}")
        return 0 if same else 1
    atomic_write_bytes(args.out, data)
    for m in manifests:
        print(f"{m.id}: {m.sha256}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
