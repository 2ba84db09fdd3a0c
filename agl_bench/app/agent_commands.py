"""``agl-bench train``: train a learned baseline into a checkpoint folder; ``agl-bench
check-agent``: run the agent checker on a registered or plug-in agent.

Nothing heavy is imported here: torch, stable-baselines3 and transformers load inside the command.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agl_bench.core.errors import AglError

ParserFactory = Callable[..., argparse.ArgumentParser]


def machine_cores() -> int:
    """The CPU cores this process may run on (the default of ``--threads``)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


#: Default training length per agent (what the shipped checkpoints used).
DEFAULT_STEPS = {"ppo": 344_064, "airloc": 250_000, "dit": 160, "belief": 3000}


def _options(text: str | None) -> dict[str, Any]:
    if not text:
        return {}

    def no_constant(name: str) -> Any:
        raise AglError(f"--options holds {name}, which is not a number JSON allows; give a number")

    try:
        doc = json.loads(text, parse_constant=no_constant)
    except json.JSONDecodeError as exc:
        raise AglError(
            f"--options must be a JSON object such as '{{\"learning_rate\": 1e-4}}', got "
            f"{text!r} ({exc})"
        ) from None
    if not isinstance(doc, dict):
        raise AglError(
            f"--options must be a JSON object such as '{{\"learning_rate\": 1e-4}}', got "
            f"{type(doc).__name__} {doc!r:.80}"
        )
    return doc


def _stage_and_device(args: argparse.Namespace) -> dict[str, Any]:
    """``--options`` with ``--stage`` and ``--device`` folded in (the flags win)."""
    options = _options(args.options)
    if args.stage is not None:
        if not args.agent.startswith(("gomaa", "llm-geo")):
            from agl_bench.core.errors import TrainingError

            raise TrainingError(
                f"--stage applies to GOMAA-Geo agents only (gasp, planner), not to {args.agent!r}"
            )
        options["stage"] = args.stage
    if args.device is not None:
        options["device"] = args.device
    return options


def cmd_train(args: argparse.Namespace) -> int:
    import resource

    from agl_bench.agents.training import TRAINERS, TrainJob, train_agent
    from agl_bench.data.datasets import resolve_manifest

    if args.agent not in TRAINERS:
        from agl_bench.core.errors import unknown

        raise unknown("trainable agent", args.agent, TRAINERS)
    manifest = resolve_manifest(args.manifest, quiet=args.quiet)
    # The manifest's track sets the budget it trains for.
    default = manifest.track.budget_for(manifest.grid)
    budget = args.budget if args.budget is not None else default
    out = Path(args.out) if args.out else Path("checkpoints") / args.agent
    steps = args.steps if args.steps is not None else DEFAULT_STEPS.get(args.agent, 100_000)
    job = TrainJob(
        agent=args.agent,
        manifest=manifest,
        out=out,
        steps=steps,
        seed=args.seed,
        encoder=args.encoder,
        budget=budget,
        eval_every=args.eval_every,
        resume=not args.no_resume,
        progress=not args.quiet,
        options=_stage_and_device(args),
        threads=args.threads if args.threads is not None else machine_cores(),
    )
    t0 = time.perf_counter()
    record = train_agent(job)
    seconds = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"{args.agent}: trained {record['steps']} steps on {manifest.id} (train split): "
        f"{seconds:.0f} s wall this run (setup and embedding included), {record['seconds']:.0f} "
        f"s of training in all (resumed runs included; torch threads {job.threads}); peak "
        f"memory {peak_mb:.0f} MB\n"
        f"  selected on val: step {record['selected_step']}, val SR {record['val_sr']:.4f}\n"
        f"  wrote {out}/model.safetensors and {out}/config.json; log {out}/train_log.csv, "
        f"TensorBoard: tensorboard --logdir {out}/logs\n"
        f"  evaluate: agl-bench run --agent {args.agent} --checkpoint {out}"
    )
    return 0


def cmd_check_agent(args: argparse.Namespace) -> int:
    from agl_bench.app.cli import _manifest_and_protocol, agent_kwargs
    from agl_bench.run.check import agent_for_check, check_agent
    from agl_bench.score.tables import table

    kwargs = agent_kwargs(args)
    manifest, budget, _ = _manifest_and_protocol(args)
    agent, where, note = agent_for_check(args.agent, kwargs, args.isolate, manifest)
    if note:
        print(f"note: {note}", flush=True)
    try:
        report = check_agent(
            agent,
            manifest,
            split=args.split,
            budget=budget,
            modality=args.modality,
            episodes=args.episodes,
            name=args.agent,
        )
    finally:
        close = getattr(agent, "close", None)
        if callable(close) and where.startswith("isolated"):
            close()
    rows = [[r.name, r.status.upper(), r.message] for r in report.results]
    print(f"agent checker: {args.agent} on {manifest.id} ({args.split}), B={budget}, {where}")
    print(table(["check", "result", "detail"], rows, "lll"))
    failed = report.failures()
    if failed:
        print(f"{len(failed)} check(s) failed: {', '.join(r.name for r in failed)}")
        return 1
    print("all checks passed")
    return 0


def add_subcommands(sub: Any, make_parser: ParserFactory) -> None:
    from agl_bench.app.cli import _add_agent_args, _add_protocol

    p = make_parser(
        sub,
        "check-agent",
        "check that an agent keeps the rules: valid actions, determinism, batched = gym, "
        "order and batch independence, no way to the goal but its observations",
        [
            "agl-bench check-agent random",
            "agl-bench check-agent my-agent              # a pip-installed plug-in",
            "agl-bench check-agent ppo --episodes 60",
            "agl-bench check-agent my-agent --isolate none   # in this process (debugging)",
            "agl-bench check-agent my-agent --manifest synthetic-5x5-v3 --modality text",
        ],
    )
    p.add_argument("agent", help="agent name (see `agl-bench agents`)")
    _add_protocol(p)
    p.add_argument("--episodes", type=int, default=120, help="episodes per check (default 120)")
    p.add_argument("--checkpoint", metavar="DIR", help="checkpoint of a learned agent")
    _add_agent_args(p)
    p.add_argument(
        "--isolate",
        default="auto",
        choices=["auto", "bwrap", "unshare", "process", "none"],
        help="where the agent runs: a sandboxed child process (auto, the default: bwrap, else "
        "unshare, else a plain child process), a named one, or 'none' (in this process, "
        "where a hostile agent can see that it is being checked)",
    )
    p.add_argument("--quiet", action="store_true", help="no build progress")
    p.set_defaults(func=cmd_check_agent)

    p = make_parser(
        sub,
        "train",
        "train a learned agent (ppo, airloc, dit, gomaa, belief) on the train split; select on val",
        [
            "agl-bench train --agent ppo                      # default world, default steps",
            "agl-bench train --agent airloc --steps 100000 --seed 0 --out ckpt/airloc",
            "agl-bench train --agent dit --manifest synthetic-5x5-v3 --steps 160",
            "agl-bench train --agent gomaa                    # GASP, then the planner",
            "agl-bench train --agent gomaa --stage gasp --out ckpt/gomaa",
            "agl-bench train --agent gomaa --device cuda      # same commands on a GPU",
            "agl-bench train --agent belief --manifest synthetic-search-8x8-v3 --options "
            "'{\"beam\": 8}'",
            "agl-bench run --agent ppo --checkpoint ckpt/ppo  # evaluate what was trained",
            "agl-bench train --agent ppo --out ckpt/ppo       # again: resumes from ckpt/ppo/last",
            "agl-bench train --agent ppo --threads 1          # one torch thread",
            "tensorboard --logdir ckpt/ppo/logs               # watch a run (also train_log.csv)",
        ],
    )
    p.add_argument(
        "--agent",
        required=True,
        help="ppo, airloc, dit, gomaa, gomaa-goalblind, llm-geo, gomaa-sparse, gomaa-nohistory "
        "or belief",
    )
    p.add_argument(
        "--manifest", metavar="PATH|ID", help="manifest (default: the synthetic world, 5x5)"
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="environment steps (ppo, airloc) or gradient steps (dit, belief); default: "
        + ", ".join(f"{k} {v}" for k, v in DEFAULT_STEPS.items()),
    )
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--out", help="checkpoint folder (default checkpoints/AGENT)")
    p.add_argument("--encoder", default="default", help="encoder spec (default: default)")
    p.add_argument(
        "--budget",
        type=int,
        default=None,
        help="step budget B (default: the track's, 2 x grid on the paper track, 14 on search)",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=0,
        help="steps between val evaluations (default: 10 per run)",
    )
    p.add_argument("--options", help="agent settings as JSON, e.g. '{\"learning_rate\": 1e-4}'")
    p.add_argument(
        "--stage",
        choices=["gasp", "planner"],
        default=None,
        help="GOMAA-Geo: train one stage only (default: GASP, then the planner)",
    )
    p.add_argument("--device", default=None, help="torch device, e.g. cuda (default cpu)")
    p.add_argument("--no-resume", action="store_true", help="start afresh even if OUT/last exists")
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads, set once for the run (default: the machine's cores)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or log lines")
    p.set_defaults(func=cmd_train)
