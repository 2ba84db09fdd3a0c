"""The ``submit`` and ``leaderboard`` subcommands of ``agl-bench``.

Handlers raise :class:`~agl_bench.core.errors.AglError` subclasses for user mistakes; the CLI prints
the message and exits with status 1.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from agl_bench.core.errors import LeaderboardError

MakeParser = Callable[[Any, str, str, Sequence[str]], argparse.ArgumentParser]


def cmd_submit(args: argparse.Namespace) -> int:
    from agl_bench.leaderboard.submit import register_manifest, submit

    if args.register_manifest is not None:
        if args.results is not None or args.name is not None or args.reproduce or args.evaluate:
            raise LeaderboardError(
                "--register-manifest adds a dataset version and takes no RESULTS, --name or "
                "--reproduce; run `agl-bench submit RESULTS.json` separately"
            )
        manifest, board, added = register_manifest(args.register_manifest, args.leaderboard)
        if args.json:
            from agl_bench.app.cli_support import print_json

            print_json(
                {
                    "action": "registered" if added else "already-known",
                    "written": bool(added),
                    "manifest_id": manifest.id,
                    "manifest_sha256": manifest.sha256,
                    "leaderboard": str(board),
                }
            )
            return 0
        state = "registered" if added else "already known (nothing changed)"
        print(f"{manifest.id} ({manifest.sha256[:12]}): {state}\n  leaderboard {board}")
        return 0
    if args.results is None:
        raise LeaderboardError(
            "give a results file to submit (agl-bench submit RESULTS.json), or "
            "--register-manifest PATH to add a dataset version"
        )
    if args.checkpoint is not None and not args.reproduce:
        raise LeaderboardError("--checkpoint is for the re-run of --reproduce; add --reproduce")
    if args.isolate is not None and not args.evaluate:
        raise LeaderboardError("--isolate names the sandbox of --evaluate; add --evaluate")

    def say(line: str) -> None:
        if not args.json:
            print(line, file=sys.stderr, flush=True)

    outcome = submit(
        args.results,
        leaderboard=args.leaderboard,
        name=args.name,
        manifest=args.manifest,
        dry_run=args.dry_run,
        reproduce=args.reproduce,
        checkpoint=args.checkpoint,
        evaluate=args.evaluate,
        isolate=args.isolate or "auto",
        say=say,
    )
    if args.json:
        from agl_bench.app.cli_support import print_json

        if outcome.upgraded:
            action = "upgraded" if outcome.written else "would-upgrade"
        else:
            action = "accepted" if outcome.written else "checked"
        print_json(
            {
                "action": action,
                "written": bool(outcome.written),
                "rank": outcome.rank,
                "of": outcome.of,
                "tier": outcome.entry.get("tier", "self-reported"),
                "entry": outcome.entry,
                "leaderboard": str(outcome.board),
                "notes": list(outcome.notes),
            }
        )
        return 0
    for note in outcome.notes:
        print(f"note: {note}", file=sys.stderr)
    e = outcome.entry
    protocol = e["track"].get("protocol_track") or {"name": "paper", "version": 1}
    where = (
        f"{e['track']['manifest_id']} {e['track']['split']}, B={e['track']['budget']}, "
        f"{e['track']['modality']} goals, {protocol['name']} track v{protocol['version']}"
    )
    if outcome.rank is None:
        place = (
            f"privileged section (not ranked), {outcome.of} entr{'y' if outcome.of == 1 else 'ies'}"
        )
    else:
        place = f"rank {outcome.rank} of {outcome.of}"
    tier = e.get("tier", "self-reported")
    if outcome.upgraded:
        verb = f"upgraded to {tier}" if outcome.written else "would upgrade (dry run)"
    else:
        verb = "checked (dry run, nothing written)" if not outcome.written else "accepted"
    if tier == "evaluated":
        ev = e["evaluation"]
        tier += (
            f" (evaluated here, isolated ({ev['isolation']}), {len(ev['checks'])} checks passed)"
        )
        for r in ev["runs"]:
            flag = "" if r["what"] not in ev["submitted_outside"] else "  << submitted SR outside"
            ref = f", blind {r['blind']:.4f}" if isinstance(r.get("blind"), float) else ""
            if isinstance(r.get("normalized"), float):
                ref += f", normalized {r['normalized']:.4f}"
            tier += (
                f"\n    {r['what']}: SR {r['sr']:.4f} [{r['sr_ci_low']:.4f}, "
                f"{r['sr_ci_high']:.4f}]{ref}, {r['episodes']} episodes x {r['trials']}{flag}"
            )
    elif tier == "reproduced":
        tier += f" ({e['reproduction']['records']} records identical on a re-run)"
    else:
        tier += " (not re-run; add --reproduce to re-run it, --evaluate to evaluate it here)"
    print(
        f"{verb}: {e['name']!r}, SR {e['sr']:.4f}, {place} on {where}\n  tier {tier}\n"
        f"  entry {e['id']}, results {e['results_sha256'][:12]}\n  leaderboard {outcome.board}"
    )
    return 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from agl_bench.data.io import atomic_write_text
    from agl_bench.leaderboard.board import board_for_reading
    from agl_bench.leaderboard.views import build_view, render

    board, _ = board_for_reading(args.leaderboard)
    view = build_view(board, dataset=args.dataset, modality=args.modality)
    text = render(view, args.format)
    if args.out:
        out = Path(args.out)
        if out.is_symlink():
            raise LeaderboardError(
                f"--out {out} is a symbolic link; give the file itself (agl-bench never writes "
                f"through a link, which would replace the file it points to)"
            )
        if out.is_dir():
            raise LeaderboardError(f"--out {out} is a folder; give a file such as board.html")
        atomic_write_text(out, text)
        print(f"wrote {out}")
    else:
        sys.stdout.write(text)
    return 0


def add_subcommands(sub: Any, make_parser: MakeParser) -> None:
    """Add ``submit`` and ``leaderboard`` to the ``agl-bench`` subparsers."""
    p = make_parser(
        sub,
        "submit",
        "check a results file (schema, dataset version, episodes, metrics) and add it to a "
        "leaderboard",
        [
            "agl-bench submit results.json             # to $AGL_BENCH_HOME/leaderboard.json",
            "agl-bench submit results.json --name 'my-agent v2' --leaderboard board.json",
            "agl-bench submit results.json --dry-run   # check only, write nothing",
            "agl-bench submit results.json --reproduce # re-run it: the reproduced tier",
            "agl-bench submit results.json --evaluate  # private episodes: the evaluated tier",
            "agl-bench submit ppo.json --reproduce --checkpoint downloaded/ppo",
            "agl-bench submit results.json --manifest ~/manifests/synthetic-5x5-v3",
            "agl-bench submit --register-manifest synthetic-10x10-v3   # maintainers",
            "agl-bench submit results.json --dry-run --json   # one JSON object",
        ],
    )
    p.add_argument("results", nargs="?", help="results file written by `agl-bench run`")
    p.add_argument(
        "--leaderboard",
        metavar="PATH",
        help="leaderboard file to add to (default $AGL_BENCH_HOME/leaderboard.json, created from "
        "the packaged board on first use)",
    )
    p.add_argument(
        "--name",
        help="display name (default: the agent's name); no path separators or control characters",
    )
    p.add_argument(
        "--manifest",
        metavar="PATH|ID",
        help="manifest the run used (default: the results file's dataset.manifest_id)",
    )
    p.add_argument("--dry-run", action="store_true", help="run every check but write nothing")
    p.add_argument(
        "--reproduce",
        action="store_true",
        help="re-run the agent under the recorded protocol first; the entry enters the "
        "reproduced tier if every per-episode record is identical, and is refused otherwise "
        "(without it: self-reported)",
    )
    p.add_argument(
        "--evaluate",
        action="store_true",
        help="evaluate the recorded agent here, isolated, after the agent checker, on private "
        "episodes (and, for a synthetic manifest, a private world of fresh areas): the "
        "evaluated tier; refused when a check fails",
    )
    p.add_argument(
        "--isolate",
        choices=["auto", "bwrap", "unshare"],
        default=None,
        help="with --evaluate: the sandbox (default auto: bwrap, else unshare)",
    )
    p.add_argument(
        "--checkpoint",
        metavar="DIR",
        help="with --reproduce: load this checkpoint folder instead of the recorded path (its "
        "sha256 must match)",
    )
    p.add_argument(
        "--register-manifest",
        metavar="PATH|ID",
        help="instead of submitting: verify a manifest and add it to the known dataset versions",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (action, written, rank, of, tier, entry, leaderboard, notes)",
    )
    p.set_defaults(func=cmd_submit)

    from agl_bench.leaderboard.views import FORMATS

    p = make_parser(
        sub,
        "leaderboard",
        "show a leaderboard: verified, privileged and reported entries, ranked by mean SR",
        [
            "agl-bench leaderboard",
            "agl-bench leaderboard --dataset masa --modality aerial",
            "agl-bench leaderboard --format md --out LEADERBOARD.md",
            "agl-bench leaderboard --format html --out leaderboard.html",
            "agl-bench leaderboard --leaderboard board.json --format json",
        ],
    )
    p.add_argument(
        "--leaderboard",
        metavar="PATH",
        help="leaderboard file (default $AGL_BENCH_HOME/leaderboard.json if it exists, else the "
        "packaged board)",
    )
    p.add_argument(
        "--dataset", help="only this dataset or manifest id (e.g. masa, synthetic-5x5-v3)"
    )
    p.add_argument("--modality", help="only this goal modality: aerial, ground or text")
    p.add_argument(
        "--format", default="table", choices=FORMATS, help="table (default), md, json or html"
    )
    p.add_argument("--out", metavar="PATH", help="write to a file instead of stdout")
    p.set_defaults(func=cmd_leaderboard)
