"""A real dataset to a trained, scored and submitted agent, end to end, through the CLI alone.

The steps a user takes (docs/datasets.md, "From a real dataset to a leaderboard"), each run as
its own ``agl-bench`` process and timed:

1. ``build DATASET --track search`` (the search track: 8 x 8, B = 14, uniform pairs);
2. ``train-encoder default`` on its train split (``--target aerial``: Masa and xBD have no
   cell texts, so the image tower learns to match each cell's goal view);
3. ``train`` belief, GOMAA-Geo, PPO, AiRLoc and DiT on its train split with that encoder,
   each selected on val;
4. ``run`` each (and random) on the test split, beside the exact random and blind references;
5. ``submit --register-manifest`` then ``submit`` each results file (belief and GOMAA-Geo with
   ``--reproduce``), and ``leaderboard``.

``--source`` takes a dataset folder in its official layout. Without it, the script generates
the Masa fixture the tests use (7 GeoTIFF scenes of 100 x 100 px, official layout) and trains
at fixture size (12 px cells, tiny models, a few hundred steps: minutes on 2 cores, numbers
that measure the pipeline, not the agents). Writes ``pipeline.json`` (every command, its exit
status, wall time and the test SR of each agent) and prints a table.

Usage::

    python scripts/real_pipeline.py --out /tmp/pipe                   # fixture size
    python scripts/real_pipeline.py --out runs/masa --dataset masa --source ~/data/masa --full
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: The console script installed beside this interpreter (as a user runs it), else on PATH.
CLI = str(
    Path(sys.executable).with_name("agl-bench")
    if Path(sys.executable).with_name("agl-bench").exists()
    else shutil.which("agl-bench") or "agl-bench"
)
FIXTURES = ROOT / "tests" / "dataset_builders" / "data"
AGENTS = ("belief", "gomaa", "ppo", "airloc", "dit")
MANIFESTS = {"masa": "masa-search-8x8-v3", "xbd": "xbd_disaster-search-8x8-v2"}

#: Fixture-size training: each agent trains in seconds; the agents' own defaults with --full.
TINY: dict[str, tuple[int, dict[str, Any]]] = {
    "belief": (40, {}),
    "gomaa": (
        256,
        {
            "backbone_config": {"n_embd": 16, "n_layer": 1, "n_head": 2},
            "gasp_steps": 20,
            "gasp_batch": 16,
            "gasp_eval_every": 20,
            "hidden": [16, 16, 16],
            "n_envs": 8,
            "n_steps": 16,
            "batch_size": 64,
            "n_epochs": 2,
        },
    ),
    "ppo": (512, {"hidden": [32, 32], "n_envs": 8, "n_steps": 16, "batch_size": 64, "n_epochs": 2}),
    "airloc": (512, {"embed": 16, "hidden": 16, "episodes_per_update": 16, "pretrain_steps": 20}),
    "dit": (20, {"hidden": 16, "layers": 1, "batch": 16, "target_returns": [9]}),
}


def generate_fixture(dataset: str, out: Path) -> Path:
    """The tests' generated real-format fixture of ``dataset``, in its official layout."""
    path = FIXTURES / dataset / "data.py"
    spec = importlib.util.spec_from_file_location(f"agl_fixture_{dataset}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    made = module.generate(out)
    return Path(made["official"]) if isinstance(made, dict) else Path(made)


class Pipeline:
    """Runs and times each command; stops at the first that fails."""

    def __init__(self, out: Path, env: dict[str, str]) -> None:
        self.out, self.env = out, env
        self.steps: list[dict[str, Any]] = []

    def __call__(self, step: str, *argv: str) -> subprocess.CompletedProcess[str]:
        cmd = [CLI, *argv]
        shown = "agl-bench " + " ".join(shlex.quote(a) for a in argv)
        print(f"== {step}: {shown}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        done = subprocess.run(cmd, env=self.env, text=True, capture_output=True, check=False)
        wall = time.perf_counter() - t0
        self.steps.append(
            {"step": step, "command": shown, "rc": done.returncode, "seconds": round(wall, 1)}
        )
        print(f"   rc {done.returncode}, {wall:.1f} s", file=sys.stderr, flush=True)
        if done.returncode != 0:
            sys.stderr.write(done.stdout[-3000:] + done.stderr[-3000:])
            raise SystemExit(f"step {step!r} failed (exit {done.returncode}): {shown}")
        return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", required=True, help="folder for everything the pipeline writes")
    ap.add_argument("--dataset", choices=sorted(MANIFESTS), default="masa")
    ap.add_argument("--source", help="dataset folder (default: generate the test fixture)")
    ap.add_argument(
        "--cell-px",
        type=int,
        help="cell size (default: the fixture's 12 px; "
        "with --source, the track's default for the dataset)",
    )
    ap.add_argument(
        "--full",
        action="store_true",
        help="train with the agents' default steps and models, not fixture size",
    )
    ap.add_argument("--agents", default=",".join(AGENTS), help="learned agents to train")
    ap.add_argument("--trials", type=int, default=2, help="trials per run (default 2)")
    args = ap.parse_args(argv)
    out = Path(args.out).expanduser().resolve()
    if out.exists() and any(out.iterdir()):
        ap.error(f"--out {out} is not empty; give a new folder")
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "AGL_BENCH_HOME": str(out / "home"), "PYTHONUNBUFFERED": "1"}
    agents = [a for a in args.agents.split(",") if a]
    if args.source:
        source, cell = Path(args.source).expanduser(), args.cell_px
    else:
        source, cell = generate_fixture(args.dataset, out / "source"), args.cell_px or 12
    t_all = time.perf_counter()
    run = Pipeline(out, env)
    build = ["build", args.dataset, "--source", str(source), "--track", "search"]
    build += ["--quiet"] + (["--cell-px", str(cell)] if cell else [])
    run("build", *build)  # into the data home, where every later command finds it by id
    manifest = MANIFESTS[args.dataset]
    encoder = out / "encoder.safetensors"
    epochs = [] if args.full else ["--epochs", "2"]
    run(
        "train-encoder",
        "train-encoder",
        "default",
        "--manifest",
        manifest,
        "--target",
        "aerial",
        "--out",
        str(encoder),
        "--quiet",
        *epochs,
    )
    spec = f"default:{encoder}"
    for agent in agents:
        steps, options = TINY[agent]
        extra = [] if args.full else ["--steps", str(steps), "--options", json.dumps(options)]
        run(
            f"train {agent}",
            "train",
            "--agent",
            agent,
            "--manifest",
            manifest,
            "--encoder",
            spec,
            "--out",
            str(out / "checkpoints" / agent),
            "--quiet",
            *extra,
        )
    results: dict[str, Any] = {}
    for agent in ["random", *agents]:
        target = out / "results" / f"{agent}.json"
        target.parent.mkdir(exist_ok=True)
        ckpt = [] if agent == "random" else ["--checkpoint", str(out / "checkpoints" / agent)]
        run(
            f"run {agent}",
            "run",
            "--agent",
            agent,
            "--manifest",
            manifest,
            "--split",
            "test",
            "--trials",
            str(args.trials),
            *ckpt,
            "--out",
            str(target),
            "--quiet",
        )
        doc = json.loads(target.read_text())
        results[agent] = {
            "sr": doc["metrics"]["sr"],
            "ci": [doc["metrics"]["sr_ci_low"], doc["metrics"]["sr_ci_high"]],
            "blind_exact": doc["reference"]["blind_sr_pooled"],
            "random_exact": doc["reference"]["random_walk_sr_pooled"],
        }
    board = str(out / "leaderboard.json")
    run("register manifest", "submit", "--register-manifest", manifest, "--leaderboard", board)
    for agent in ["random", *agents]:
        how = ["--reproduce"] if agent in ("belief", "gomaa") else []
        run(
            f"submit {agent}",
            "submit",
            str(out / "results" / f"{agent}.json"),
            "--leaderboard",
            board,
            *how,
        )
    shown = run("leaderboard", "leaderboard", "--leaderboard", board)
    summary = {
        "dataset": args.dataset,
        "manifest": MANIFESTS[args.dataset],
        "source": "fixture" if not args.source else "given",
        "cell_px": cell,
        "full": args.full,
        "steps": run.steps,
        "results": results,
        "seconds": round(time.perf_counter() - t_all, 1),
    }
    tmp = out / ".pipeline.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(out / "pipeline.json")
    print(shown.stdout)
    print(f"{'step':<22} {'s':>7}")
    for s in run.steps:
        print(f"{s['step']:<22} {s['seconds']:>7.1f}")
    print(f"{'all':<22} {summary['seconds']:>7.1f}")
    for agent, r in results.items():
        print(
            f"{agent:<8} SR {r['sr']:.3f}  (random exact {r['random_exact']:.3f}, blind exact "
            f"{r['blind_exact']:.4f})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
