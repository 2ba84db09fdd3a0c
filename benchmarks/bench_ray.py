"""Local vs Ray backend, side by side in one run, on whatever machine runs it.

Three jobs, each timed end to end on the ``local`` backend (this process) and on the ``ray``
backend (a local Ray cluster with every core, started once before the timings; its start is
reported on its own line):

* ``run``: an evaluation (``agl_bench.distributed.run_agent``), for each agent of ``--agents``
  (default: ``gomaa`` on the batched evaluator and ``random`` on the plain gym loop, the slow
  path that gains most from more processes); the Ray time includes starting the actors and
  building the agent in each, as ``agl-bench run --backend ray`` pays it;
* ``embed``: the default encoder over the cells and texts of ``--splits`` into fresh cache folders
  (``agl-bench embed``; the Ray time includes the actor pool's model loads);
* ``matrix``: ``random`` and ``blind`` x two budgets x two seeds, one trial (8 cells).

Every Ray result is checked against the local one (the same records; the same cache bytes). The
median of ``--rounds`` rounds is reported for run and matrix, one round for embed. Usage::

    python benchmarks/bench_ray.py
    python benchmarks/bench_ray.py --manifest synthetic-5x5-v3 --rounds 3 --json ray.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _timed(fn: Callable[[], Any], what: str = "") -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    seconds = time.perf_counter() - t0
    if what:
        print(f"  {what}: {seconds:.2f} s", file=sys.stderr, flush=True)
    return seconds, out


def _strip(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k != "provenance"}


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


def bench_run(
    manifest: Any, agent: str, mode: str, trials: int, rounds: int, workers: int
) -> dict[str, Any]:
    from agl_bench.distributed import run_agent

    def go(backend: str) -> dict[str, Any]:
        extra = {"workers": workers} if backend == "ray" else {}
        return run_agent(agent, manifest, trials=trials, mode=mode, backend=backend, **extra)

    _timed(lambda: go("local"), f"run {agent} warm-up")  # the embedding cache, imports
    local_t, ray_t = [], []
    for _ in range(rounds):  # interleaved, so a busy moment hits both
        t, local = _timed(lambda: go("local"), f"run {agent} local")
        local_t.append(t)
        t, on_ray = _timed(lambda: go("ray"), f"run {agent} ray")
        ray_t.append(t)
        if _strip(local) != _strip(on_ray):
            raise SystemExit(f"run {agent}: the Ray results differ from the local ones")
    return {
        "job": f"run {agent} ({local['protocol']['evaluator']}, {len(local['episodes'])} ep)",
        "local_s": statistics.median(local_t),
        "ray_s": statistics.median(ray_t),
    }


def bench_embed(manifest: Any, splits: list[str], workers: int) -> dict[str, Any]:
    from agl_bench.data.cache import EmbeddingCache, SplitEmbeddings
    from agl_bench.distributed import RayEmbeddingCache
    from agl_bench.encoders.base import make_encoder

    modalities = list(manifest.modalities)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)

        def local() -> int:
            cache = EmbeddingCache(make_encoder("default", "cpu"), root / "local")
            for s in splits:
                for m in modalities:
                    SplitEmbeddings(cache, manifest, s, m)
            return cache.encoded

        def on_ray() -> int:
            cache = RayEmbeddingCache("default", "cpu", root=root / "ray", workers=workers)
            cache.prefetch(manifest, splits, modalities)
            for s in splits:
                for m in modalities:
                    SplitEmbeddings(cache, manifest, s, m)
            return cache.encoded

        local_s, n = _timed(local, "embed local")
        ray_s, _ = _timed(on_ray, "embed ray")
        if _files(root / "local") != _files(root / "ray"):
            raise SystemExit("embed: the Ray cache files differ from the local ones")
    return {"job": f"embed {'+'.join(splits)} ({n} items)", "local_s": local_s, "ray_s": ray_s}


def bench_matrix(manifest: Any, rounds: int) -> dict[str, Any]:
    from agl_bench.distributed import run_matrix
    from agl_bench.distributed.matrix import matrix_cells

    spec = {
        "agents": ["random", "blind"],
        "manifests": [str(manifest.path)],
        "budgets": ["default", 12],
        "seeds": [0, 1],
        "trials": 1,
    }
    cells = matrix_cells(spec)
    local_t, ray_t = [], []
    for _ in range(rounds):
        t, local = _timed(lambda: run_matrix(cells, None, backend="local"), "matrix local")
        local_t.append(t)
        t, on_ray = _timed(lambda: run_matrix(cells, None, backend="ray"), "matrix ray")
        ray_t.append(t)
        if [_strip(r.doc) for r in local] != [_strip(r.doc) for r in on_ray]:
            raise SystemExit("matrix: the Ray cells differ from the local ones")
    return {
        "job": f"matrix ({len(cells)} cells)",
        "local_s": statistics.median(local_t),
        "ray_s": statistics.median(ray_t),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--manifest", default=None, help="manifest (default: synthetic-5x5-v3)")
    parser.add_argument("--agents", nargs="+", default=["gomaa:auto", "random:gym"])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--splits", nargs="+", default=["test"])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)

    import ray

    from agl_bench.data.datasets import resolve_manifest

    manifest = resolve_manifest(args.manifest, quiet=True)
    cpus = os.cpu_count() or 1
    start_s, _ = _timed(
        lambda: ray.init(
            num_cpus=cpus, include_dashboard=False, logging_level="warning", log_to_driver=False
        )
    )
    rows = []
    for item in args.agents:
        agent, _, mode = item.partition(":")
        rows.append(bench_run(manifest, agent, mode or "auto", args.trials, args.rounds, cpus))
    rows.append(bench_embed(manifest, args.splits, cpus))
    rows.append(bench_matrix(manifest, args.rounds))
    for r in rows:
        r["ray_vs_local"] = r["local_s"] / r["ray_s"]
    print(
        f"{manifest.id}, {cpus} CPU cores ({platform.processor() or platform.machine()}), "
        f"ray {ray.__version__}, {cpus} Ray workers; Ray cluster start {start_s:.1f} s (not "
        f"in the rows); every Ray result equal to the local one"
    )
    print("| job | local s | ray s | speed-up (local / ray) |")
    print("|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['job']} | {r['local_s']:.2f} | {r['ray_s']:.2f} | {r['ray_vs_local']:.2f}x |")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(
                {"manifest": manifest.id, "cpus": cpus, "start_s": start_s, "rows": rows}, handle
            )
    ray.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
