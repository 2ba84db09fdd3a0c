"""The ``agl-bench`` command line.

Exit status: 0 success, 1 a user error (the message says what to fix), 2 a usage error, 130
interrupted. Any other exception is turned into one line on stderr by :func:`main`'s guard (the
full traceback with ``--debug``). Heavy modules are imported inside each command, so
``agl-bench --help`` is quick.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from agl_bench._version import __version__
from agl_bench.app.cli_support import (
    AglArgumentParser,
    LazySubParsersAction,
    print_json,
    refuse_overwrite,
)
from agl_bench.core.errors import AglError, missing_extra

Handler = Callable[[argparse.Namespace], int]
JSON_HELP = "print one JSON object instead of the table (keys: docs/cli.md)"

#: Modules that add subcommands with ``add_subcommands(sub, make_parser)``; each imports nothing
#: heavy at module level.
PLUGGED_COMMANDS = (
    "agl_bench.app.leaderboard_commands",
    "agl_bench.app.build_commands",
    "agl_bench.app.encoder_commands",
    "agl_bench.app.agent_commands",
    "agl_bench.app.distributed_commands",
)


def _examples(*lines: str) -> str:
    return "examples:\n" + "\n".join(f"  {line}" for line in lines)


def _parser(sub: Any, name: str, help: str, examples: Sequence[str]) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        name,
        help=help,
        description=help.replace("%%", "%"),
        epilog=_examples(*examples),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    return parser


def _add_track(g: Any, default: str | None, help: str) -> None:
    from agl_bench.core.tracks import TRACKS

    g.add_argument("--track", default=default, choices=sorted(TRACKS), help=help)


def _add_protocol(p: argparse.ArgumentParser, with_budget: bool = True) -> None:
    g = p.add_argument_group("protocol")
    g.add_argument(
        "--manifest",
        metavar="PATH|ID",
        help="manifest folder or id (default: the synthetic world for --track and --grid, built "
        "on first use)",
    )
    _add_track(
        g,
        None,
        "paper or search: the default manifest's track (default paper; with --manifest it must "
        "be the manifest's)",
    )
    g.add_argument("--split", default="test", help="split to evaluate (default: test)")
    g.add_argument(
        "--grid", type=int, default=None, help="grid size (default: the manifest's, or 5)"
    )
    if with_budget:
        g.add_argument(
            "--budget",
            type=int,
            default=None,
            help="step budget B (default: the track's, 10 on the paper track's 5x5, 14 on the "
            "search track's 8x8)",
        )
    g.add_argument("--distances", default=None, help="distances C, e.g. 4-8 (default: manifest's)")
    g.add_argument(
        "--modality",
        default="aerial",
        help="goal modality: aerial, ground or text (default aerial)",
    )


def _add_agent_args(g: Any) -> None:
    g.add_argument(
        "--agent-args",
        metavar="JSON",
        help='constructor arguments of the agent as a JSON object, e.g. \'{"path": '
        '"model.zip"}\' (the agent is built as AgentClass(**ARGS); results record them)',
    )


def agent_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The agent's constructor arguments: ``--agent-args`` JSON, plus ``--checkpoint DIR`` as
    ``checkpoint=DIR`` (the learned agents' argument)."""
    import json

    kwargs: dict[str, Any] = {}
    text = getattr(args, "agent_args", None)
    if text:
        try:
            kwargs = json.loads(text)
        except json.JSONDecodeError as exc:
            raise AglError(
                f'--agent-args must be a JSON object such as \'{{"path": "model.zip"}}\', '
                f"got {text!r} ({exc})"
            ) from None
        if not isinstance(kwargs, dict):
            raise AglError(
                f"--agent-args must be a JSON object of keyword arguments, got "
                f"{type(kwargs).__name__}"
            )
    checkpoint = getattr(args, "checkpoint", None)
    if checkpoint:
        if "checkpoint" in kwargs and kwargs["checkpoint"] != checkpoint:
            raise AglError("--checkpoint and --agent-args both set checkpoint; give it once")
        kwargs["checkpoint"] = checkpoint
    return kwargs


# -- build / verify / datasets --------------------------------------------------------------------
def cmd_build(args: argparse.Namespace) -> int:
    from agl_bench.data.datasets import manifests_dir
    from agl_bench.data.manifest import load_manifest

    builder = args.builder_cls.from_args(args)
    root = Path(args.out) if args.out else manifests_dir()
    path, created = builder.build(root, progress=not args.quiet)
    m = load_manifest(path)
    state = "built" if created else "already up to date (same content)"
    print(f"{m.id}: {state}\n  path   {path}\n  sha256 {m.sha256}")
    order = {"train": 0, "val": 1, "test": 2}
    for split, info in sorted(m.splits.items(), key=lambda kv: order.get(kv[0], 9)):
        print(f"  {split:<5}  {info.n_areas:>4} areas  {info.n_episodes:>5} episodes")
    return 0


def _unavailable(args: argparse.Namespace) -> int:
    raise AglError(args.reason)


def cmd_verify(args: argparse.Namespace) -> int:
    from agl_bench.data.datasets import locate_manifest
    from agl_bench.data.manifest import verify_manifest

    report = verify_manifest(locate_manifest(args.manifest))
    if args.json:
        print_json(
            {
                "ok": bool(report.ok),
                "path": str(report.path),
                "n_files": report.n_files,
                "sha256": report.sha256,
                "problems": list(report.problems),
            }
        )
        return 0 if report.ok else 1
    if report.ok:
        print(f"OK: {report.path} ({report.n_files} files, sha256 {report.sha256})")
        return 0
    print(f"FAILED: {report.path}: first difference: {report.problems[0]}", file=sys.stderr)
    for problem in report.problems[1:]:
        print(f"  also: {problem}", file=sys.stderr)
    print("Rebuild the manifest with `agl-bench build` (same seed: same hash).", file=sys.stderr)
    return 1


def cmd_datasets(args: argparse.Namespace) -> int:
    from agl_bench.data.datasets import DATASETS, manifests_dir
    from agl_bench.score.tables import table

    root = manifests_dir()
    built = sorted(root.glob("*/manifest.json")) if root.exists() else []
    if args.json:
        print_json(
            {
                "datasets": [{"name": e.name, "summary": e.summary} for e in DATASETS.entries()],
                "manifests_dir": str(root),
                "manifests": [{"id": p.parent.name, "path": str(p.parent)} for p in built],
            }
        )
        return 0
    print(table(["dataset", "builder"], [[e.name, e.summary] for e in DATASETS.entries()]))
    print(f"\nbuilt manifests in {root}:" if built else f"\nno manifest built yet in {root}")
    for p in built:
        print(f"  {p.parent.name}")
    return 0


# -- run / show / render / plot -------------------------------------------------------------------
def _manifest_and_protocol(args: argparse.Namespace) -> tuple[Any, int, tuple[int, ...] | None]:
    from agl_bench.core.protocol import Grid, check_budget, parse_distances
    from agl_bench.core.tracks import get_track
    from agl_bench.data.datasets import resolve_manifest

    grid = Grid.square(args.grid) if args.grid is not None else None
    track = get_track(args.track) if getattr(args, "track", None) else None
    manifest = resolve_manifest(
        args.manifest, grid, quiet=getattr(args, "quiet", False), track=track
    )
    if track is not None and manifest.track.name != track.name:
        raise AglError(
            f"--track {track.name}, but manifest {manifest.id} holds {manifest.track.name}-track "
            f"episodes; drop --track or pass a {track.name}-track manifest"
        )
    if grid is not None and manifest.grid != grid:
        raise AglError(
            f"--grid {args.grid} does not match manifest {manifest.id} (grid "
            f"{manifest.grid.label()}); drop --grid or pass a {grid.label()} manifest"
        )
    budget = getattr(args, "budget", None)
    if budget is None:
        budget = manifest.track.budget_for(manifest.grid)
    check_budget(budget)
    distances = parse_distances(args.distances) if args.distances else None
    for d in distances or ():
        manifest.grid.check_distance(d)
    return manifest, budget, distances


def cmd_run(args: argparse.Namespace) -> int:
    from agl_bench.app.cli_support import claimed_output

    out = args.out or "results.json"
    with claimed_output(out, args.force):  # before the agent is built or anything evaluated
        return _run_command(args, out)


def _run_command(args: argparse.Namespace, out: str) -> int:
    from agl_bench.agent_api.registry import make_agent
    from agl_bench.app.distributed_commands import check_backend_args
    from agl_bench.run.runner import run_agent
    from agl_bench.score.results import write_results
    from agl_bench.score.tables import header_line, results_table, trials_line

    check_backend_args(args)
    kwargs = agent_kwargs(args)
    isolate = args.isolate
    if isolate is not None and args.backend == "ray":
        raise AglError("--isolate runs on the local backend only; drop --backend ray")
    if args.backend == "ray":  # the agent is built on the workers
        from agl_bench.app.distributed_commands import ray_runner

        run_agent, agent = ray_runner(args), args.agent
    elif isolate is not None:  # built inside the sandbox: never imported in this process
        from agl_bench.agent_api.registry import AGENTS, load_plugins
        from agl_bench.run.isolation import choose

        load_plugins()
        AGENTS.entry(args.agent)  # an unknown name fails here, before any build
        isolate = choose(isolate)  # no sandbox here: a message naming both, before any build
        agent = args.agent
    else:
        from agl_bench.app.cli_support import announced

        loading = f"loading agent {args.agent} (its libraries and checkpoint)"
        with announced(loading, active=not args.quiet):
            agent = make_agent(args.agent, **kwargs)  # unknown names fail here, before any build
    manifest, budget, distances = _manifest_and_protocol(args)
    from types import SimpleNamespace

    sized = SimpleNamespace(stochastic=True) if isolate is not None else agent  # 5 trials at most
    _check_run_size(args, sized, manifest, budget, distances)
    doc = run_agent(
        agent,
        manifest,
        split=args.split,
        budget=budget,
        distances=distances,
        modality=args.modality,
        trials=args.trials,
        seed=args.seed,
        mode=args.mode,
        progress=not args.quiet,
        agent_kwargs=kwargs,
        registry_name=args.agent,
        salt=args.salt,
        **({"isolate": isolate} if isolate is not None else {}),
    )
    write_results(out, doc)  # before printing: a reader that leaves (`| head`) loses nothing
    print(header_line(doc))
    print(results_table(doc))
    print(trials_line(doc))
    print(f"wrote {out} ({len(doc['episodes'])} episode records)")
    return 0


def _check_run_size(
    args: argparse.Namespace, agent: Any, manifest: Any, budget: int, distances: Any
) -> None:
    """Refuse a run whose step arrays (episodes x trials x (B + 1)) would not fit in memory."""
    from agl_bench.core.limits import MAX_STEP_SLOTS, LimitError

    info = manifest.check_split(args.split)
    if not info.episodes:
        return
    wanted = set(distances) if distances else None
    n = sum(1 for e in manifest.episodes(args.split) if wanted is None or e.distance in wanted)
    trials = args.trials or (5 if getattr(agent, "stochastic", False) else 1)
    slots = n * trials * (budget + 1)
    if slots > MAX_STEP_SLOTS:
        raise LimitError(
            f"{n} episodes x {trials} trials x (B={budget} + 1) = {slots:,} step slots, more "
            f"than the {MAX_STEP_SLOTS:,} one run may hold (limits: docs/protocol.md); lower "
            f"--trials or --budget, or pass --distances"
        )


def _show_one(path: str, doc: dict[str, Any]) -> None:
    from agl_bench.score.compare import is_sweep, setting_of
    from agl_bench.score.tables import header_line, results_table, sweep_table, trials_line

    if is_sweep(doc):
        print(f"{path}\nbudget sweep: agent {doc['agent']} | {setting_of(doc).label()}")
        print(sweep_table(doc) + "\n")
        return
    print(f"{path}\n{header_line(doc)}")
    print(results_table(doc))
    print(trials_line(doc))
    prov = doc["provenance"]
    print(
        f"provenance: agl-bench {prov.get('agl_bench_version')}, commit "
        f"{(prov.get('git_commit') or 'unknown')[:12]}, python {prov.get('python')}, torch "
        f"{prov.get('torch') or '-'}, started {prov.get('started')}, "
        f"{prov.get('duration_s')} s\n"
    )


def cmd_show(args: argparse.Namespace) -> int:
    from agl_bench.score.compare import group_runs, load_runs, split_note
    from agl_bench.score.tables import comparison_table, sweep_comparison_table

    docs, names = load_runs(args.results)
    if len(docs) == 1:
        _show_one(names[0], docs[0])
        return 0
    groups = group_runs(docs)
    note = split_note(groups, "tables")
    if note:
        print(f"note: {note}\n")
    for group in groups:
        part = [docs[i] for i in group.members]
        part_names = [names[i] for i in group.members]
        compare = sweep_comparison_table if group.setting.kind == "sweep" else comparison_table
        print(f"{group.setting.label()}\n{compare(part, part_names)}\n")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from agl_bench.run.reproduce import reproduce
    from agl_bench.score.results import load_results, write_results

    doc = load_results(args.results)
    report = reproduce(
        doc,
        args.manifest,
        checkpoint=args.checkpoint,
        progress=not args.quiet,
        where=str(args.results),
    )
    for note in report.notes:
        print(f"note: {note}", file=sys.stderr)
    if args.out:
        write_results(args.out, report.rerun)
        print(f"wrote the re-run to {args.out}")
    if report.ok:
        print(f"{args.results}: {report.summary()}")
        return 0
    print(f"agl-bench reproduce: {args.results}: {report.summary()}", file=sys.stderr)
    return 3 if report.consistent else 1


def _load_run(path: str, manifest_spec: str | None) -> tuple[dict[str, Any], Any]:
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.score.results import load_results

    doc = load_results(path)
    spec = manifest_spec or doc["dataset"]["manifest_id"]
    manifest = resolve_manifest(spec, quiet=True)
    if manifest.sha256 != doc["dataset"]["manifest_sha256"]:
        raise AglError(
            f"{path} was made on manifest {doc['dataset']['manifest_sha256'][:12]}, but "
            f"{manifest.path} has {manifest.sha256[:12]}; pass --manifest with the one it used"
        )
    return doc, manifest


def cmd_render(args: argparse.Namespace) -> int:
    from agl_bench.core.protocol import path_problem
    from agl_bench.data.areas import AreaStore
    from agl_bench.score.render import save_episode_png

    out = Path(args.out)
    if out.is_symlink():
        raise AglError(f"--out {out} is a symbolic link; give the file itself")
    if out.suffix.lower() not in (".png", ".svg", ".pdf"):
        raise AglError(f"--out {out} must end in .png, .svg or .pdf (the picture's format)")
    doc, manifest = _load_run(args.results, args.manifest)
    matches = [
        r for r in doc["episodes"] if r["episode_id"] == args.episode and r["trial"] == args.trial
    ]
    if not matches:
        from agl_bench.core.errors import closest

        ids = sorted({r["episode_id"] for r in doc["episodes"]})
        raise AglError(
            f"no episode {args.episode!r} (trial {args.trial}) in {args.results}."
            f"{closest(args.episode, ids)} It holds {len(ids)} episodes, e.g. {ids[0]}"
        )
    record = matches[0]
    episode = manifest.episode(doc["dataset"]["split"], record["episode_id"])
    budget = doc.get("protocol", {}).get("budget")
    path = record.get("path")
    if not isinstance(budget, int) or isinstance(budget, bool) or not isinstance(path, list):
        raise AglError(
            f"{args.results}: episode {args.episode!r} has no path list or the file no integer "
            f"protocol.budget; render pictures what `agl-bench run` wrote"
        )
    problem = path_problem(manifest.grid, path, episode.start, episode.goal, budget)
    if problem is not None:
        raise AglError(
            f"{args.results}: episode {args.episode!r} (trial {args.trial}) is not a legal "
            f"episode: {problem}; render draws only what an agent could have done"
        )
    store = AreaStore(manifest)
    title = f"{doc['agent']['name']} on {manifest.id} (trial {args.trial})"
    cells = store.area(episode.area_id).cells
    if args.posterior:
        return _render_posterior(args, doc, manifest, record, episode, store, title)
    if args.checkpoint:
        raise AglError("--checkpoint goes with --posterior (it re-runs a belief agent)")
    save_episode_png(
        args.out, store.image(episode.area_id), manifest.grid, record, episode, title, cells
    )
    print(f"wrote {args.out}")
    return 0


def _render_posterior(
    args: argparse.Namespace,
    doc: dict[str, Any],
    manifest: Any,
    record: dict[str, Any],
    episode: Any,
    store: Any,
    title: str,
) -> int:
    """``render --posterior``: re-run a belief agent's episode and draw its posterior."""
    from agl_bench.agent_api.registry import make_agent
    from agl_bench.agents.belief.render import (
        BELIEF_AGENTS,
        posterior_frames,
        save_posterior_png,
    )

    name = str(doc["agent"]["name"])
    if name not in BELIEF_AGENTS:
        raise AglError(
            f"--posterior draws a belief agent's posterior, but {args.results} holds {name!r}; "
            f"run one of {', '.join(BELIEF_AGENTS)} first"
        )
    kwargs: dict[str, Any] = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    agent = make_agent(name, **kwargs)
    protocol = doc["protocol"]
    rerun, frames = posterior_frames(
        agent,
        manifest,
        doc["dataset"]["split"],
        episode,
        int(protocol["budget"]),
        str(protocol.get("modality", "aerial")),
        [int(c) for c in protocol.get("distances") or ()],
    )
    if list(rerun["path"]) != list(record["path"]):
        raise AglError(
            f"re-running {name} on {episode.episode_id} gave another path than {args.results} "
            f"holds: the run used another checkpoint or encoder; pass --checkpoint DIR"
        )
    cells = store.area(episode.area_id).cells
    save_posterior_png(
        args.out, store.image(episode.area_id), manifest.grid, record, episode, frames, title, cells
    )
    print(f"wrote {args.out} ({len(frames)} steps of the posterior)")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from agl_bench.score.render import plot_results

    report = plot_results(args.results, args.out, dpi=args.dpi, reference=not args.no_reference)
    if report.note:
        print(f"note: {report.note}:", file=sys.stderr)
        for k, label in enumerate(report.panels):
            print(f"  ({chr(ord('a') + k)}) {label}", file=sys.stderr)
    print(f"wrote {args.out} ({report.format}, {report.dpi} dpi)")
    return 0


# -- reference / agents / sweep -------------------------------------------------------------------


def cmd_reference(args: argparse.Namespace) -> int:
    """``agl-bench reference random|blind``: :func:`agl_bench.score.reference.exact_reference`, as a
    table or (``--json``) its :meth:`~agl_bench.score.reference.ExactReference.to_json`."""
    import textwrap

    from agl_bench.score.reference import exact_reference
    from agl_bench.score.tables import table

    if args.agent is None:
        args.reference_parser.print_help()
        return 2
    ref = exact_reference(
        args.agent, args.track, args.grid, args.budget, args.distances or None, args.max_states
    )
    if args.json:
        print_json(ref.to_json())
        return 0
    track, grid, budget, distances = ref.track, ref.grid, ref.budget, ref.distances
    if track.pooled:
        where = (
            f"track {track.label()}, {grid.label()}, B={budget}: ordered pairs (start, goal != "
            f"start) uniform over all pairs at C = {distances[0]}..{distances[-1]}, SR pooled"
        )
        overall, total = "pooled", str(sum(ref.pairs.values()))
    else:
        where, overall, total = f"{grid.label()}, B={budget}", "mean", ""
    if ref.kind == "random":
        print(f"exact SR of the uniform-valid-action random walk, {where}")
        if track.pooled:
            print("(dynamic programming over every pair; no sampling)")
        else:
            print("(dynamic programming, averaged over all ordered pairs at each C; no sampling)")
        rows = [[k, ref.pairs[k], f"{v:.4f}"] for k, v in ref.sr.items()]
        rows.append([overall, total, f"{ref.mean:.4f}"])
        print(table(["C", "pairs", "SR"], rows))
        return 0
    what = "exact" if ref.exact else "bound"
    if track.pooled:
        print(f"blind reference ({what}), {where}:")
        print("the best SR of an agent that never looks at a patch or the goal (one fixed path per")
        print("start); per bin, the split of that one policy")
    else:
        print(f"blind reference ({what}), {where}: the best SR of an agent that")
        print(
            "never looks at a patch or the goal (one fixed path per start); C uniform, pairs "
            "uniform"
        )
    if ref.exact:
        rows = [[k, ref.pairs[k], f"{v:.4f}"] for k, v in ref.sr.items()]
        rows.append([overall, total, f"{ref.mean:.4f}"])
        print(table(["C", "pairs", "SR (exact)"], rows))
    else:
        upper = ref.upper or {}
        rows = [
            [k, ref.pairs[k], f"{v:.4f}", f"{upper.get(k, 1.0):.4f}"] for k, v in ref.sr.items()
        ]
        rows.append([overall, total, f"{ref.mean:.4f}", f"{ref.upper_mean or 1.0:.4f}"])
        print(table(["C", "pairs", "SR lower (bound)", "upper (bound)"], rows))
        print("lower: a real blind policy achieves it; upper: no blind policy exceeds it")
    print(textwrap.fill(f"method: {ref.method}", width=96, subsequent_indent="  "))
    return 0


def cmd_agents(args: argparse.Namespace) -> int:
    from agl_bench.agent_api.registry import AGENTS, describe, load_plugins
    from agl_bench.score.tables import table

    problems = load_plugins()
    if args.json:
        agents = [
            {"name": e.name, "origin": e.origin, "target": e.target, "summary": describe(e.name)}
            for e in AGENTS.entries()
        ]
        print_json({"agents": agents, "warnings": problems})
        return 0
    rows = [[e.name, e.origin, describe(e.name)] for e in AGENTS.entries()]
    print(table(["agent", "from", "what it is"], rows, "lll"))
    for problem in problems:
        print(f"warning: {problem}", file=sys.stderr)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from agl_bench.app.cli_support import claimed_output

    if not args.out:
        return _sweep_command(args)
    with claimed_output(args.out, args.force):
        return _sweep_command(args)


def _sweep_command(args: argparse.Namespace) -> int:
    from agl_bench.agent_api.registry import make_agent
    from agl_bench.app.distributed_commands import check_backend_args
    from agl_bench.data.io import atomic_write_json
    from agl_bench.run.runner import run_agent
    from agl_bench.score.compare import sweep_document
    from agl_bench.score.reference import normalized
    from agl_bench.score.tables import blind_of, sweep_table

    check_backend_args(args)
    try:  # before any build
        offsets = [int(x) for x in args.offsets.split(",")]
    except ValueError:
        raise AglError(
            f"--offsets {args.offsets!r} must be whole numbers separated by commas, e.g. 0,2,4"
        ) from None
    if args.out:
        refuse_overwrite(args.out, args.force)
    agent = make_agent(args.agent, **agent_kwargs(args))
    manifest, _, _ = _manifest_and_protocol(args)
    distance = args.distance
    manifest.grid.check_distance(distance)
    out: list[dict[str, Any]] = []
    doc: Any = {}
    if args.backend == "ray" or args.out_dir:  # one results file (and Ray task) per budget
        from agl_bench.app.distributed_commands import sweep_runner

        if agent_kwargs(args):
            raise AglError(
                "--agent-args / --checkpoint are not passed to the cells of `sweep --backend ray` "
                "or `--out-dir` yet; drop them, or run the sweep on the local backend without "
                "--out-dir"
            )
        run_agent = sweep_runner(args, manifest, [distance + off for off in offsets])
    for off in offsets:
        budget = distance + off
        doc = run_agent(
            agent,
            manifest,
            split=args.split,
            budget=budget,
            distances=(distance,),
            modality=args.modality,
            trials=args.trials,
            seed=args.seed,
            salt=args.salt,
        )
        m = doc["metrics"]["per_distance"][str(distance)]
        ref = doc["reference"]["random_walk_sr"][str(distance)]
        blind = blind_of(doc)
        b = blind["sr"][str(distance)]
        norm = m.get("normalized")
        against = blind["against"]["sr"].get(str(distance), b)
        norm = normalized(m["sr"], against) if norm is None else norm
        out.append(
            {
                "budget": budget,
                "metrics": m,
                "random_walk_sr": ref,
                "blind_sr": b,
                "blind_exact": blind["exact"],
                # The blind optimum on these episodes; norm. uses the larger of the two.
                "blind_sr_evaluated": blind["evaluated"].get(str(distance)),
                "normalized": norm,
            }
        )
    sweep = sweep_document(doc["agent"], distance, out, doc)
    print(f"budget sweep: agent {agent.name}, {manifest.id} {args.split}, C={distance}")
    print(sweep_table(sweep))
    if args.out:
        atomic_write_json(args.out, sweep)
        print(f"wrote {args.out} (agl-bench show / plot read it)")
    if args.out_dir:
        print(f"results of each budget and index.json in {args.out_dir}")
    return 0


# -- parser ---------------------------------------------------------------------------------------
def _builder_loader(name: str) -> Callable[[argparse.ArgumentParser], None]:
    """Fill the ``build NAME`` parser in from the builder class (imported only now)."""

    def load(bp: argparse.ArgumentParser) -> None:
        from agl_bench.data.datasets import DATASETS

        try:
            builder_cls = DATASETS.get(name)
        except AglError as exc:  # one broken builder must not take the whole CLI down
            bp.set_defaults(func=_unavailable, reason=str(exc))
            return
        entry = DATASETS.entry(name)
        bp.description = (builder_cls.__doc__ or entry.summary).strip().splitlines()[0]
        bp.epilog = _examples(*getattr(builder_cls, "examples", (f"agl-bench build {name}",)))
        builder_cls.add_arguments(bp)
        bp.set_defaults(func=cmd_build, builder_cls=builder_cls)

    return load


def build_parser() -> argparse.ArgumentParser:
    parser = AglArgumentParser(
        prog="agl-bench",
        description="Active geo-localization benchmark: build manifests, run agents, score them.",
        epilog=_examples(
            "agl-bench build                       # the synthetic world, 5x5",
            "agl-bench run --agent random          # Random beside its exact SR",
            "agl-bench run --agent oracle --out oracle.json",
            "agl-bench reference random --grid 5 --budget 10",
            "agl-bench agents",
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"agl-bench {__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the full traceback of an unexpected error (may also follow the command)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = _parser(
        sub,
        "build",
        "build a dataset into a versioned episode manifest (default: synthetic)",
        [
            "agl-bench build                              # synthetic, 5x5, 300/50/50 areas",
            "agl-bench build synthetic --grid 10          # the 10x10 variant",
            "agl-bench build synthetic --track search     # the search track: 8x8, B=14",
            "agl-bench build synthetic --areas 20,5,5 --out /tmp/m --version 2",
            "agl-bench build DATASET --help               # a builder's own flags",
        ],
    )
    # Builders load lazily: listing them (`build --help`, `--help`) imports none of them.
    builders: Any = p.add_subparsers(dest="dataset", metavar="DATASET", action=LazySubParsersAction)
    from agl_bench.data.datasets import DATASETS

    for entry in DATASETS.entries():
        builders.add_lazy(
            entry.name,
            _builder_loader(entry.name),
            help=entry.summary,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    p = _parser(
        sub,
        "verify",
        "recompute a manifest's hashes and name the first file that differs",
        [
            "agl-bench verify synthetic-5x5-v3",
            "agl-bench verify ~/.agl-bench/manifests/synthetic-5x5-v3",
            "agl-bench verify synthetic-5x5-v3 --json",
        ],
    )
    p.add_argument("manifest", metavar="PATH|ID", help="manifest folder or id")
    p.add_argument(
        "--json",
        action="store_true",
        help=JSON_HELP,
    )
    p.set_defaults(func=cmd_verify)

    p = _parser(
        sub,
        "datasets",
        "list dataset builders and built manifests",
        ["agl-bench datasets", "agl-bench datasets --json"],
    )
    p.add_argument(
        "--json",
        action="store_true",
        help=JSON_HELP,
    )
    p.set_defaults(func=cmd_datasets)

    p = _parser(
        sub,
        "run",
        "evaluate an agent on a manifest's fixed episodes and write a results file",
        [
            "agl-bench run --agent random",
            "agl-bench run --agent oracle --distances 4-8 --out oracle.json",
            "agl-bench run --agent random --grid 10 --budget 20 --trials 5",
            "agl-bench run --agent random --modality text --split val",
            "agl-bench run --agent random --track search   # synthetic-search-8x8-v3, B=14",
            "agl-bench run --agent random --force          # overwrite results.json",
            'agl-bench run --agent sb3 --agent-args \'{"path": "my_ppo.zip"}\'',
            "agl-bench run --agent gomaa --backend ray     # sharded by area, same results file",
            "agl-bench run --agent gomaa --backend ray --address 10.0.0.5:6379",
        ],
    )
    p.add_argument("--agent", required=True, help="agent name (see `agl-bench agents`)")
    _add_protocol(p)
    g = p.add_argument_group("run")
    g.add_argument("--trials", type=int, default=None, help="trials (default 5 if stochastic)")
    g.add_argument("--seed", type=int, default=0, help="seed of trial 0 (trial t: seed+t)")
    g.add_argument(
        "--salt",
        default=None,
        help="the run's secret salt (default: a fresh random one, written to the results as "
        "protocol.salt after the run); pass a results file's salt to repeat that run exactly",
    )
    g.add_argument(
        "--isolate",
        nargs="?",
        const="auto",
        default=None,
        choices=["auto", "bwrap", "unshare", "process"],
        help="build and run the agent in a sandboxed child process that sees only its "
        "observations (no data home, manifests, network or evaluator memory): bwrap where it "
        "works, else unshare (auto, the default of a bare --isolate); 'process' is a plain "
        "child process, labelled unsandboxed in the results",
    )
    g.add_argument(
        "--mode",
        default="auto",
        choices=["auto", "batched", "gym"],
        help="evaluator: batched when the agent can (auto), or the plain gym loop",
    )
    g.add_argument("--out", help="results file to write (default results.json)")
    g.add_argument("--force", action="store_true", help="overwrite the results file if it exists")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.add_argument(
        "--checkpoint",
        metavar="DIR",
        help="checkpoint of a learned agent (default: the shipped); passed as checkpoint=DIR",
    )
    _add_agent_args(g)
    from agl_bench.app.distributed_commands import add_backend_arguments

    add_backend_arguments(
        p,
        "shards of areas, run by up to one Ray actor per CPU, each building the agent once "
        "(default: the cluster's CPUs)",
    )
    p.set_defaults(func=cmd_run)

    p = _parser(
        sub,
        "show",
        "print a results or sweep file as a table; several files as one comparison table "
        "(agents as rows), one per setting",
        [
            "agl-bench show results.json",
            "agl-bench show random.json oracle.json ppo.json",
            "agl-bench show sweep.json                      # from `agl-bench sweep --out`",
        ],
    )
    p.add_argument("results", nargs="+", help="results or sweep files")
    p.set_defaults(func=cmd_show)

    p = _parser(
        sub,
        "reproduce",
        "re-run the agent of a results file under its recorded protocol and compare every "
        "per-episode record (exit 0 when all are identical; 3 when they differ but the "
        "file's SR lies inside the re-run's 95%% interval, as learned agents' records may on "
        "another machine; 1 otherwise)",
        [
            "agl-bench reproduce results.json",
            "agl-bench reproduce results.json --manifest ~/manifests/synthetic-5x5-v3",
            "agl-bench reproduce ppo.json --checkpoint downloaded/ppo   # same sha256 required",
            "agl-bench reproduce results.json --out rerun.json --quiet",
        ],
    )
    p.add_argument("results", help="results file written by `agl-bench run`")
    p.add_argument(
        "--manifest",
        metavar="PATH|ID",
        help="manifest the run used (default: the results file's dataset.manifest_id)",
    )
    p.add_argument(
        "--checkpoint",
        metavar="DIR",
        help="learned agents: load this checkpoint folder instead of the recorded path (its "
        "sha256 must match agent.checkpoint_sha256)",
    )
    p.add_argument("--out", metavar="PATH", help="also write the re-run's results file here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)

    p = _parser(
        sub,
        "render",
        "draw one episode: the area, the path, the start and the goal",
        [
            "agl-bench render results.json --episode test/syn5-0350/C6/0 --out path.png",
            "agl-bench render belief.json --episode test/syn8-0400/P0 --posterior --out post.png",
        ],
    )
    p.add_argument("results", help="results file")
    p.add_argument("--episode", required=True, help="episode id (as in the results file)")
    p.add_argument("--trial", type=int, default=0, help="trial (default 0)")
    p.add_argument("--manifest", help="manifest the run used (default: from the results file)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument(
        "--posterior",
        action="store_true",
        help="a belief agent's run: re-run the episode and draw its posterior at every step",
    )
    p.add_argument(
        "--checkpoint", metavar="DIR", help="with --posterior: the checkpoint the run used"
    )
    p.set_defaults(func=cmd_render)

    p = _parser(
        sub,
        "plot",
        "plot SR with 95 %% intervals per distance C (results files) or per budget B (sweep "
        "files), beside the exact random-walk and blind references; one panel per setting",
        [
            "agl-bench plot results.json --out sr.pdf",
            "agl-bench plot random.json oracle.json --out sr.svg",
            "agl-bench plot a.json b.json --out ab.png --dpi 600",
            "agl-bench plot sweep.json --out sweep.pdf      # from `agl-bench sweep --out`",
        ],
    )
    p.add_argument("results", nargs="+", help="results or sweep files (one line each)")
    p.add_argument(
        "--out", required=True, help="figure to write: .png, .pdf or .svg (by extension)"
    )
    p.add_argument("--dpi", type=int, default=300, help="resolution (default 300)")
    p.add_argument(
        "--no-reference", action="store_true", help="omit the random-walk and blind lines"
    )
    p.set_defaults(func=cmd_plot)

    p = _parser(
        sub,
        "reference",
        "print exact reference values: the random walk (dynamic programming) or the blind "
        "optimum (exhaustive search; a proven bound where too large)",
        [
            "agl-bench reference random --grid 5 --budget 10",
            "agl-bench reference random --grid 10",
            "agl-bench reference blind --grid 5 --budget 10",
            "agl-bench reference blind --grid 10 --budget 20 --distances 12-16",
            "agl-bench reference blind --track search        # 8x8, B=14: 14/63 = 0.2222",
            "agl-bench reference random --track search",
            "agl-bench reference blind --json                # one JSON object",
        ],
    )
    p.add_argument(
        "--json",
        action="store_true",
        help=JSON_HELP,
    )
    p.add_argument(
        "agent",
        nargs="?",
        default=None,
        help="random (uniform valid actions) or blind (best agent that never looks)",
    )
    _add_track(
        p,
        "paper",
        "paper (default: C uniform over the distance set, pairs uniform at each C, SR the mean "
        "over C) or search (ordered pairs uniform, SR pooled, per bin of C)",
    )
    p.add_argument(
        "--grid", type=int, default=None, help="cells per side (default: the track's, 5 or 8)"
    )
    p.add_argument(
        "--budget", type=int, default=None, help="step budget (default: the track's for the grid)"
    )
    p.add_argument(
        "--distances", default=None, help="distances (default: the track's set for the grid)"
    )
    p.add_argument(
        "--max-states",
        type=int,
        default=None,
        help="blind: most states one level of the exact search may hold before it settles "
        "for a proven bound (default 2,000,000)",
    )
    p.set_defaults(func=cmd_reference, reference_parser=p)

    p = _parser(
        sub,
        "agents",
        "list the agents (built-in and plug-ins)",
        ["agl-bench agents", "agl-bench agents --json"],
    )
    p.add_argument(
        "--json",
        action="store_true",
        help=JSON_HELP,
    )
    p.set_defaults(func=cmd_agents)

    p = _parser(
        sub,
        "sweep",
        "budget sweep: SR at fixed C for B in C, C+2, ..., C+8",
        [
            "agl-bench sweep --agent random --distance 5",
            "agl-bench sweep --agent random --distance 6",
            "agl-bench sweep --agent random --distance 5 --out-dir sweep5 --backend ray",
        ],
    )
    p.add_argument("--agent", required=True, help="agent name")
    p.add_argument("--distance", type=int, required=True, help="the fixed distance C")
    p.add_argument(
        "--offsets", default="0,2,4,6,8", help="budget offsets over C (default 0,2,4,6,8)"
    )
    _add_protocol(p, with_budget=False)
    p.add_argument("--trials", type=int, default=None, help="trials (default 5 if stochastic)")
    p.add_argument("--seed", type=int, default=0, help="seed of trial 0")
    p.add_argument(
        "--salt", default=None, help="one run salt for every budget (default: a fresh one each)"
    )
    _add_agent_args(p)
    p.add_argument("--out", help="JSON file for the sweep")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument(
        "--out-dir",
        default=None,
        help="also write each budget's results file and an index.json here; a re-run keeps the "
        "budgets already complete and valid",
    )
    add_backend_arguments(p)
    p.set_defaults(func=cmd_sweep)
    # Commands contributed by the leaderboard, dataset and encoder packages.
    for module in PLUGGED_COMMANDS:
        importlib.import_module(module).add_subcommands(sub, _parser)
    return parser


def entry() -> None:
    """The ``agl-bench`` console script: :func:`main`, then a quick exit (:func:`leave`)."""
    leave(main())


def leave(status: int) -> None:
    """Exit with ``status`` without the interpreter's teardown: every ``atexit`` handler runs
    (temporary folders, logging, multiprocessing and Ray shut down as usual) and the output is
    flushed, then the process ends. The teardown it skips, unloading torch, transformers and the
    modules a learned agent imported, is most of the time between `run --agent gomaa` writing its
    results and the shell's prompt (``python benchmarks/bench_exit.py``). A thread still working
    (not a daemon) gets the ordinary exit, which waits for it, and so does every command with
    ``AGL_BENCH_FULL_EXIT=1`` in the environment (a profiler that reports at interpreter exit)."""
    import atexit
    import os
    import threading

    busy = [
        t
        for t in threading.enumerate()
        if t is not threading.main_thread() and not t.daemon and t.is_alive()
    ]
    run_exitfuncs = getattr(atexit, "_run_exitfuncs", None)
    if busy or run_exitfuncs is None or os.environ.get("AGL_BENCH_FULL_EXIT") == "1":
        sys.exit(status)
    run_exitfuncs()
    from contextlib import suppress

    for stream in (sys.stdout, sys.stderr):
        with suppress(OSError, ValueError):  # a reader that left, or a closed stream
            stream.flush()
    os._exit(status)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    wants_help = bool({"-h", "--help"} & set(argv))
    if argv[:1] == ["build"] and (len(argv) == 1 or argv[1].startswith("-")) and not wants_help:
        argv.insert(1, "synthetic")  # `agl-bench build` builds the default dataset
    if argv[:1] == ["build"] and len(argv) > 1 and not argv[1].startswith("-"):
        from agl_bench.core.errors import unknown
        from agl_bench.data.datasets import DATASETS

        if argv[1] not in DATASETS:
            print(
                f"agl-bench build: error: {unknown('dataset', argv[1], DATASETS)}", file=sys.stderr
            )
            return 1
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]  # accepted after the command too
    if debug:  # libraries that log on their own (Ray's core) read it too
        os.environ["AGL_BENCH_DEBUG"] = "1"
    args = parser.parse_args(argv)
    return guarded(args.func, args, f"agl-bench {args.command}", debug)


def guarded(func: Handler, args: argparse.Namespace, prog: str, debug: bool = False) -> int:
    """Run a command; turn every exception into one line on stderr and an exit status.

    :class:`AglError` and usage limits: their message, exit 1. Ctrl-C: exit 130. A reader that
    closes the pipe (``| head``): exit 0, quietly. Out of memory, a full disk, input nested too
    deeply: what to do, exit 1. Anything else: one line naming the error (and the file, when the
    error knows it) that points to ``--debug`` for the traceback, exit 1.
    """
    from agl_bench.core.limits import check_cli_args

    try:
        check_cli_args(args)
        status = int(func(args))
        sys.stdout.flush()  # a closed pipe shows here, not as noise at exit
        return status
    except AglError as exc:
        if debug and exc.__cause__ is not None:  # e.g. an agent's own exception: its traceback
            raise
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; nothing half-written was kept", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `agl-bench run ... | head`: the reader left, not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        if debug:
            raise
        missing = missing_extra(exc)
        message = str(missing) if missing is not None else unexpected_message(exc)
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 1


def unexpected_message(exc: BaseException) -> str:
    """One line for an exception no check turned into an :class:`AglError`."""
    import errno

    where = getattr(exc, "filename", None)
    at = f" ({where})" if where else ""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return (
            f"no space left on the device{at}: the write stopped before replacing anything, so "
            f"the data already there stayed safe (every file is written to a temporary file "
            f"first); free some space and run the same command again"
        )
    if isinstance(exc, MemoryError):
        return (
            "out of memory: the inputs ask for more than this machine has; lower --trials, "
            "--budget or the data size (limits: docs/protocol.md); --debug shows where"
        )
    if isinstance(exc, RecursionError):
        return (
            "an input is nested too deeply to read (JSON of a manifest, results or checkpoint "
            "file?); restore the file from its source; --debug shows which step read it"
        )
    if isinstance(exc, OSError):
        return (
            f"{exc.strerror or exc}{at}; check the path and its permissions; rerun with "
            f"--debug for the full traceback"
        )
    text = str(exc).splitlines()[0][:300] if str(exc) else ""
    return (
        f"unexpected {type(exc).__name__}{at}: {text or 'no message'}; this input is not "
        f"checked yet: rerun with --debug for the full traceback and report it"
    )


if __name__ == "__main__":
    entry()
