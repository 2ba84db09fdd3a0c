"""``agl-bench matrix``, and the ``--backend`` / ``--address`` / ``--workers`` flags of ``embed``,
``run`` and ``sweep``. Nothing heavy (and no Ray) is imported here."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

ParserFactory = Callable[..., argparse.ArgumentParser]


def add_backend_arguments(p: argparse.ArgumentParser, workers: str | None = None) -> None:
    """``--backend local|ray``, ``--address`` and (with ``workers``: its help) ``--workers``."""
    g = p.add_argument_group("backend")
    g.add_argument(
        "--backend",
        default="local",
        choices=["local", "ray"],
        help='local: this process (default); ray: a Ray cluster (pip install "agl-bench[ray]"), '
        "same files",
    )
    g.add_argument(
        "--address",
        default=None,
        metavar="HOST:PORT",
        help="Ray cluster to join, e.g. 10.0.0.5:6379 or ray://10.0.0.5:10001 (default: the one "
        "started on this machine with `ray start`, else a new local one)",
    )
    if workers is not None:
        g.add_argument("--workers", type=int, default=None, metavar="N", help=workers)


def check_backend_args(args: argparse.Namespace) -> None:
    """``--address`` / ``--workers`` only mean something with ``--backend ray``."""
    from agl_bench.core.errors import AglError

    if args.backend != "ray":
        if args.address is not None:
            raise AglError("--address names a Ray cluster; add --backend ray")
        if getattr(args, "workers", None) is not None:
            raise AglError("--workers sets the Ray workers; add --backend ray")


def cmd_matrix(args: argparse.Namespace) -> int:
    from agl_bench.distributed.matrix import load_matrix, run_matrix
    from agl_bench.score.tables import f4, table

    check_backend_args(args)
    cells = load_matrix(args.file, quiet=args.quiet)
    if args.dry_run:
        for cell in cells:
            print(cell.id)
        print(f"{len(cells)} cells")
        return 0
    done = [0]

    def report(result: Any) -> None:
        done[0] += 1
        if not args.quiet:
            note = f" (re-ran: {result.note})" if result.note else ""
            print(
                f"[{done[0]}/{len(cells)}] {result.status} {result.cell.id}{note}",
                file=sys.stderr,
            )

    results = run_matrix(
        cells, args.out_dir, backend=args.backend, address=args.address, on_result=report
    )
    rows = []
    for r in results:
        c, sr = r.cell, r.doc["metrics"].get("sr")
        rows.append([c.agent, c.manifest_id, c.track, c.budget, c.seed, f4(sr), r.status])
    print(table(["agent", "manifest", "track", "B", "seed", "SR", "cell"], rows, "lllrrrl"))
    ran = sum(r.status == "ran" for r in results)
    print(
        f"{len(results)} cells: {ran} ran, {len(results) - ran} kept (complete and valid); "
        f"results and index.json in {args.out_dir}"
    )
    return 0


def add_subcommands(sub: Any, make_parser: ParserFactory) -> None:
    """Add ``matrix`` to the ``agl-bench`` parser."""
    p = make_parser(
        sub,
        "matrix",
        "run agents x manifests x tracks x budgets x seeds from a TOML or JSON file: one results "
        "file per cell and an index.json; cells already complete and valid are kept",
        [
            "agl-bench matrix matrix.toml --out-dir runs/matrix",
            "agl-bench matrix matrix.toml --out-dir runs/matrix --backend ray",
            "agl-bench matrix matrix.json --out-dir runs/m --backend ray --address 10.0.0.5:6379",
            "agl-bench matrix matrix.toml --dry-run            # list the cells",
            "",
            "matrix.toml:",
            '  agents = ["random", "blind"]',
            '  manifests = ["synthetic-5x5-v3"]    # default: each track\'s synthetic world',
            '  tracks = ["paper"]                  # default: the manifests\' tracks',
            '  budgets = ["default", 12]           # "default": the track\'s budget',
            "  seeds = [0, 1]",
            '  split = "test"                      # also: distances, modality, trials, mode, grid',
        ],
    )
    p.add_argument("file", help="matrix file (.toml or .json)")
    p.add_argument("--out-dir", default="matrix", help="folder for the cells (default ./matrix)")
    p.add_argument("--dry-run", action="store_true", help="list the cells and stop")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    add_backend_arguments(p)
    p.set_defaults(func=cmd_matrix)


def sweep_runner(args: argparse.Namespace, manifest: Any, budgets: list[int]) -> Any:
    """Run ``agl-bench sweep``'s budgets as cells (Ray tasks, ``--out-dir`` files) and return a
    stand-in for :func:`agl_bench.run.runner.run_agent` that hands back each budget's results."""
    from agl_bench.distributed.matrix import run_matrix, sweep_cells

    cells = sweep_cells(
        args.agent,
        manifest,
        args.distance,
        budgets,
        args.split,
        args.modality,
        args.trials,
        args.seed,
        getattr(args, "salt", None),
    )
    done = run_matrix(cells, args.out_dir, backend=args.backend, address=args.address)
    docs = {r.cell.budget: r.doc for r in done}

    def results_of(agent: Any, manifest: Any, budget: int, **_: Any) -> dict[str, Any]:
        return docs[budget]

    return results_of


def ray_runner(args: argparse.Namespace) -> Any:
    """``agl-bench run --backend ray``: check the agent's name, join the cluster, and return
    :func:`agl_bench.distributed.run.run_agent` bound to the flags' cluster."""
    import functools

    from agl_bench.distributed.cluster import connect
    from agl_bench.distributed.run import check_agent_name, run_agent

    check_agent_name(args.agent)
    connect(args.address)  # an unreachable cluster fails here, before any manifest is built
    return functools.partial(run_agent, backend="ray", address=args.address, workers=args.workers)
