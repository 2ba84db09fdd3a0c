"""``agl-bench embed`` and ``agl-bench train-encoder``.

Nothing heavy is imported here: torch and the encoder backends load inside the commands.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agl_bench.core.errors import AglError

ParserFactory = Callable[..., argparse.ArgumentParser]


def _add_device(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("compute")
    g.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if present)")
    g.add_argument("--half", action="store_true", help="compute in float16")
    g.add_argument("--batch-size", type=int, default=256, help="items per forward pass (256)")


def cmd_embed(args: argparse.Namespace) -> int:
    from agl_bench.app.cli_support import quiet_libraries

    with quiet_libraries(args.quiet):  # also transformers' / huggingface_hub's bars
        return _embed(args)


def _embed(args: argparse.Namespace) -> int:
    from agl_bench.data.cache import EmbeddingCache, SplitEmbeddings
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.encoders.base import make_encoder

    manifest = resolve_manifest(args.manifest, quiet=args.quiet)
    splits = args.split or list(manifest.splits)
    modalities = args.modality or list(manifest.modalities)
    for m in modalities:
        if m not in manifest.modalities:
            raise AglError(
                f"manifest {manifest.id} has no {m!r} goals; it has "
                f"{', '.join(manifest.modalities)}"
            )
    for s in splits:
        manifest.check_split(s)
    from agl_bench.app.distributed_commands import check_backend_args

    check_backend_args(args)
    t0 = time.perf_counter()
    cache: Any
    if args.backend == "ray":  # a Ray Data actor pool encodes; this process writes the files
        from agl_bench.distributed.embed import RayEmbeddingCache

        cache = RayEmbeddingCache(
            args.encoder,
            args.device,
            args.half,
            args.batch_size,
            root=args.cache_dir,
            progress=not args.quiet,
            address=args.address,
            workers=args.workers,
        )
        cache.prefetch(manifest, splits, modalities)
        encoder = cache.encoder
    else:
        encoder = make_encoder(args.encoder, args.device, args.half, args.batch_size)
        cache = EmbeddingCache(encoder, args.cache_dir, progress=not args.quiet)
        t0 = time.perf_counter()
    for split in splits:
        for modality in modalities:
            SplitEmbeddings(cache, manifest, split, modality)
    seconds = time.perf_counter() - t0
    print(
        f"{manifest.id} with encoder {encoder.describe()}\n"
        f"  cache   {cache.manifest_folder(manifest)}\n"
        f"  splits  {', '.join(splits)}; goals: {', '.join(modalities)}\n"
        f"  items   {cache.encoded} encoded, {cache.reused} read from the cache "
        f"({cache.misses} cache file(s) written, {cache.hits} found) in {seconds:.1f} s"
    )
    return 0


def cmd_train_default(args: argparse.Namespace) -> int:
    from agl_bench.app.cli_support import quiet_libraries

    with quiet_libraries(args.quiet):  # also transformers' / huggingface_hub's bars
        return _train_default(args)


def _train_default(args: argparse.Namespace) -> int:
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.encoders.train import default_target, train_default

    manifest = resolve_manifest(args.manifest, quiet=args.quiet)
    target = args.target or default_target(manifest)
    summary = train_default(
        manifest,
        args.out,
        epochs=args.epochs,
        areas_per_batch=args.areas_per_batch,
        lr=args.lr,
        seed=args.seed,
        max_areas=args.max_areas,
        device=args.device,
        progress=not args.quiet,
        log=(lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr)),
        target=target,
    )
    if target == "aerial":
        print(
            f"wrote {args.out}\n  trained on {summary['train_pairs']} (observed cell, goal cell) "
            f"pairs of {manifest.id} in {summary['seconds']} s\n  best {summary['val_split']} "
            f"goal->cell top-1 within an area: {summary['best_val_top1']:.3f} (chance "
            f"{summary['val_chance']:.3f}); text goals are refused by this encoder"
        )
        return 0
    print(
        f"wrote {args.out}\n  trained on {summary['train_pairs']} (cell, text) pairs of "
        f"{manifest.id} in {summary['seconds']} s\n  best {summary['val_split']} text->cell "
        f"top-1 within an area: {summary['best_val_top1']:.3f}"
    )
    return 0


def cmd_train_satellite(args: argparse.Namespace) -> int:
    from agl_bench.app.cli_support import quiet_libraries

    with quiet_libraries(args.quiet):  # also transformers' / huggingface_hub's bars
        return _train_satellite(args)


def _train_satellite(args: argparse.Namespace) -> int:
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.encoders.openclip import OpenClipEncoder
    from agl_bench.encoders.train import satellite_pairs, train_satellite

    manifest = resolve_manifest(args.manifest, quiet=args.quiet)
    clip = OpenClipEncoder(
        args.model, args.pretrained, device=args.device, batch_size=args.batch_size
    )
    aerial, targets = satellite_pairs(manifest, args.split, args.target, clip.image_size[0])
    out = Path(args.out)
    summary = train_satellite(
        clip,
        aerial,
        targets,
        args.target,
        out,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        progress=not args.quiet,
        extra_info={"manifest_id": manifest.id, "manifest_sha256": manifest.sha256},
    )
    spec: dict[str, Any] = {
        "encoder": "openclip",
        "model": args.model,
        "pretrained": args.pretrained,
        "satellite": out.name,
    }
    spec_path = out.with_name(out.name.split(".")[0] + ".encoder.json")
    spec_path.write_text(json.dumps(spec, indent=2) + "\n", encoding="utf-8")
    print(
        f"wrote {out} ({summary['pairs']} pairs, {summary['epochs']} epochs, final loss "
        f"{summary['history'][-1]['loss']:.3f})\n  use it with --encoder {spec_path}"
    )
    return 0


def add_subcommands(sub: Any, make_parser: ParserFactory) -> None:
    """Add ``embed`` and ``train-encoder`` to the ``agl-bench`` parser."""
    p = make_parser(
        sub,
        "embed",
        "encode a manifest's cells and goals into the on-disk embedding cache",
        [
            "agl-bench embed --manifest synthetic-5x5-v3",
            "agl-bench embed --manifest synthetic-5x5-v3 --split test --modality text",
            "agl-bench embed --manifest M --encoder 'openclip:ViT-B-16@openai'",
            "agl-bench embed --manifest M --encoder sat.encoder.json --device cuda --half",
            "agl-bench embed --manifest M --backend ray          # a Ray Data actor pool",
            "agl-bench embed --manifest M --encoder 'openclip:ViT-L-14@openai' --backend ray "
            "--address 10.0.0.5:6379   # one GPU per actor",
        ],
    )
    p.add_argument("--manifest", metavar="PATH|ID", help="manifest (default: the synthetic world)")
    p.add_argument(
        "--encoder",
        default="default",
        help="encoder spec: default, openclip:MODEL@PRETRAINED[?satellite=PATH], or an "
        "encoder JSON file (default: default)",
    )
    p.add_argument("--split", action="append", help="split to embed (repeatable; default: all)")
    p.add_argument(
        "--modality", action="append", help="goal modality to embed (repeatable; default: all)"
    )
    p.add_argument("--cache-dir", default=None, help="cache folder (default: DATA_HOME/embeddings)")
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bars (the weight-loading bars of transformers and huggingface_hub too)",
    )
    _add_device(p)
    from agl_bench.app.distributed_commands import add_backend_arguments

    add_backend_arguments(p, "Ray encoder actors (default: one per GPU, else one per CPU)")
    p.set_defaults(func=cmd_embed)

    p = make_parser(
        sub,
        "train-encoder",
        "train an encoder tower with InfoNCE (the default encoder, or a CLIP satellite tower)",
        [
            "agl-bench train-encoder default --manifest synthetic-5x5-v3 --out default.safetensors",
            "agl-bench train-encoder satellite --model ViT-B-16 --pretrained openai "
            "--manifest mmgag-5x5-v1 --split train --out sat.safetensors",
            "agl-bench train-encoder satellite --model ViT-B-32 --pretrained ckpt.pt "
            "--manifest synthetic-5x5-v3 --target text --out sat.safetensors",
        ],
    )
    kinds = p.add_subparsers(dest="kind", metavar="KIND")
    kinds.required = True

    d = kinds.add_parser(
        "default",
        help="the embedded synthetic-world encoder (CNN + all-MiniLM-L6-v2 projection)",
        description="Train the default encoder on (cell patch, cell text) pairs of a train split, "
        "or, on a manifest without cell texts (Masa, xBD), its image tower on (observed cell, goal "
        "cell) pairs (--target aerial).",
        epilog="examples:\n  agl-bench train-encoder default --out default.safetensors\n"
        "  agl-bench train-encoder default --manifest masa-search-8x8-v3 --out masa.safetensors"
        "\n  agl-bench train --agent belief --manifest masa-search-8x8-v3 "
        "--encoder 'default:masa.safetensors'",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    d.add_argument("--manifest", metavar="PATH|ID", help="manifest (default: the synthetic world)")
    d.add_argument("--out", required=True, help="safetensors file to write")
    d.add_argument("--epochs", type=int, default=8, help="epochs (default 8)")
    d.add_argument("--areas-per-batch", type=int, default=10, help="areas per batch (default 10)")
    d.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (default 2e-3)")
    d.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    d.add_argument("--max-areas", type=int, default=120, help="train areas used (default 120)")
    d.add_argument("--device", default=None, help="cpu or cuda (default: cuda if present)")
    d.add_argument(
        "--target",
        choices=("text", "aerial"),
        default=None,
        help="what cells are matched to: their texts, or their goal view (aerial; default: text "
        "when the manifest has texts, else aerial)",
    )
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_train_default)

    s = kinds.add_parser(
        "satellite",
        help="a CLIP-architecture satellite tower against the frozen CLIP towers",
        description=(
            "Train a satellite tower (a copy of the CLIP image tower) with InfoNCE so that aerial "
            "patches land on the frozen CLIP embedding of their co-located ground photo "
            "(--target ground, the paper's objective) or of their cell text (--target text)."
        ),
        epilog="example:\n  agl-bench train-encoder satellite --model ViT-B-16 --pretrained "
        "openai --manifest M --out sat.safetensors",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument("--model", required=True, help="open_clip model name, or local-dir:FOLDER")
    s.add_argument("--pretrained", default=None, help="pretrained tag or checkpoint file")
    s.add_argument("--manifest", metavar="PATH|ID", help="manifest with the training pairs")
    s.add_argument("--split", default="train", help="split the pairs come from (default train)")
    s.add_argument(
        "--target",
        default="ground",
        choices=["ground", "text"],
        help="what aerial patches align to",
    )
    s.add_argument("--out", required=True, help="safetensors file to write")
    s.add_argument("--epochs", type=int, default=10, help="epochs (the paper: 300; default 10)")
    s.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (default 1e-4)")
    s.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    s.add_argument("--batch-size", type=int, default=256, help="batch size (default 256)")
    s.add_argument("--device", default=None, help="cpu or cuda (default: cuda if present)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_train_satellite)
