"""The ``agl-bench download`` and ``agl-bench export`` subcommands.

Wired into the CLI by :func:`add_subcommands`; every heavy import happens inside the handlers.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from agl_bench.core.errors import AglError, unknown

DOWNLOADABLE = ("masa", "mmgag", "xbd")


def cmd_download(args: argparse.Namespace) -> int:
    if args.dataset not in DOWNLOADABLE:
        raise unknown("dataset", args.dataset, DOWNLOADABLE)
    if args.dataset == "xbd":
        raise AglError(
            "xBD cannot be downloaded automatically: its terms need a registration at "
            "https://xview2.org (Download page). Download and extract the archives there, then "
            "run `agl-bench build xbd --source DIR`"
        )
    if args.dataset == "mmgag":
        from agl_bench.dataset_builders.mmgag import HUB_ID, fetch_hub

        repo = args.repo or HUB_ID
        path = fetch_hub(repo, local_dir=args.to, revision=args.revision)
        print(f"{repo}: in {path}\nnext: agl-bench build mmgag --source {path}")
        return 0
    from agl_bench.dataset_builders.download import MasaDownload

    splits = tuple(s.strip() for s in args.splits.split(",") if s.strip())
    job = MasaDownload(
        to=args.to,
        base_url=args.base_url,
        checksums=args.checksums,
        splits=splits,
        maps=not args.no_maps,
    )
    counts = job.run(
        retries=args.retries, backoff=args.backoff, timeout=args.timeout, progress=not args.quiet
    )
    print(
        f"masa: {counts['downloaded']} downloaded, {counts['resumed']} resumed, "
        f"{counts['present']} already present in {args.to}\n"
        f"next: agl-bench build masa --source {args.to}"
    )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.dataset_builders.export import export_manifest, push_to_hub

    manifest = resolve_manifest(args.manifest, quiet=True)
    tables = export_manifest(
        manifest,
        args.to,
        overwrite=args.overwrite,
        progress=not args.quiet,
        patches=not args.no_patches,
    )
    print(
        f"{manifest.id}: exported to {args.to} (card README.md; "
        f"datasets.load_dataset(DIR, CONFIG) or datasets.load_from_disk(DIR/CONFIG) reads it)"
    )
    for config, dd in tables.items():
        for split, part in dd.items():
            print(f"  {config:<14} {split:<11} {part.num_rows:>6} rows")
    if args.push_to_hub:
        url = push_to_hub(args.to, args.push_to_hub, private=args.private)
        print(f"pushed to {url}")
    return 0


def add_subcommands(sub: Any, make_parser: Callable[..., argparse.ArgumentParser]) -> None:
    """Add ``download`` and ``export`` to the CLI's subparsers."""
    p = make_parser(
        sub,
        "download",
        "download a dataset's source files (masa: official per-file; mmgag: the hub)",
        [
            "agl-bench download masa --to ~/data/masa",
            "agl-bench download masa --to ~/data/masa --splits test --checksums files.json",
            "agl-bench download mmgag --to ~/data/MM-GAG",
        ],
    )
    p.add_argument("dataset", help="masa or mmgag (xbd needs a registration: see the message)")
    p.add_argument("--to", required=True, help="target folder")
    g = p.add_argument_group("masa")
    g.add_argument("--base-url", help="override the official base URL (mirrors, tests)")
    g.add_argument("--checksums", help="file list with sizes and sha256 (JSON or sha256sum)")
    g.add_argument("--splits", default="train,valid,test", help="official folders to fetch")
    g.add_argument("--no-maps", action="store_true", help="skip the building maps")
    g.add_argument("--retries", type=int, default=3, help="retries per file (default 3)")
    g.add_argument("--backoff", type=float, default=1.0, help="first retry wait, s (doubles)")
    g.add_argument("--timeout", type=float, default=60.0, help="socket timeout, s (default 60)")
    g.add_argument("--quiet", action="store_true", help="no per-file lines")
    g = p.add_argument_group("mmgag")
    g.add_argument("--repo", help="hub dataset id (default Gomaa-Geo/MM-GAG)")
    g.add_argument("--revision", help="hub revision")
    p.set_defaults(func=cmd_download)

    p = make_parser(
        sub,
        "export",
        "export a manifest as a Hugging Face dataset (configs areas / episodes, splits train / "
        "validation / test, a dataset card), optionally pushed",
        [
            "agl-bench export synthetic-5x5-v3 --to ~/exports/synthetic",
            "agl-bench export masa-5x5-v2 --to ~/exports/masa --no-patches",
            "agl-bench export ~/.agl-bench/manifests/mmgag-5x5-v1 --to out --push-to-hub me/mmgag",
        ],
    )
    p.add_argument("manifest", help="manifest folder or id")
    p.add_argument("--to", required=True, help="folder to write the export into")
    p.add_argument(
        "--no-patches",
        action="store_true",
        help="do not cut areas stored whole into per-cell PNG patches (smaller; `image` holds "
        "every pixel)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --to")
    p.add_argument("--push-to-hub", metavar="REPO_ID", help="also push to this hub dataset repo")
    p.add_argument("--private", action="store_true", help="make the pushed repo private")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_export)
