"""GOMAA-Geo evaluation throughput, its FLOP rate, and the matrix-multiply peak at its shapes.

Runs the shipped ``gomaa`` checkpoint (and, with ``--agents``, any of its ablations) on the test
split of the default synthetic world, one trial per round, in two settings side by side:

* ``first release``: every episode of the trial in one batch, episodes that have ended still
  computed to the budget (``batch_size=65536``, ``drop_finished=False``);
* ``now``: chunks of the agent's ``eval_batch_size`` episodes, ended episodes dropped from the
  transformer's key/value cache and from the planner.

A warm-up trial fills the embedding cache and the page cache. The FLOPs each setting executes
are counted once from the matrix multiplies and attention calls torch dispatches (``2 M K N``
per ``M x K @ K x N``, ``4 B H Lq Lk D`` per attention); the **matrix-multiply peak** is then
measured in the same run with ``torch.matmul`` on exactly the multiply shapes the model ran
(each shape timed alone, weighted by how often it ran), so "% of peak" compares the model with
the best this CPU does at its own shapes. Times are medians over rounds, wall clock and the
process's CPU time (on a shared machine the CPU time is the steadier of the two). Both settings
must give identical records. For scale: the paper reports 890 episodes in 24.6 s on a V100.
Usage::

    python benchmarks/bench_gomaa.py                       # 1 torch thread, 5 rounds
    python benchmarks/bench_gomaa.py --threads 2 --rounds 3 --agents gomaa llm-geo --json o.json
"""

from __future__ import annotations

import argparse
import collections
import json
import platform
import statistics
import time
from typing import Any


def _flop_log() -> Any:
    import torch
    from torch.utils._python_dispatch import TorchDispatchMode

    class FlopLog(TorchDispatchMode):
        """Counts multiply shapes and attention FLOPs of everything torch runs inside it."""

        def __init__(self) -> None:
            super().__init__()
            self.mm: collections.Counter[tuple[int, int, int]] = collections.Counter()
            self.attention = 0.0

        def __torch_dispatch__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None):
            out = func(*args, **(kwargs or {}))
            name = str(func)
            t = [a for a in args if isinstance(a, torch.Tensor)]
            if name.startswith("aten.addmm"):
                (m, k), n = t[1].shape, t[2].shape[1]
                self.mm[(m, k, n)] += 1
            elif name.startswith("aten.mm"):
                (m, k), n = t[0].shape, t[1].shape[1]
                self.mm[(m, k, n)] += 1
            elif name.startswith("aten.bmm"):
                b, m, k = t[0].shape
                self.mm[(b * m, k, t[1].shape[2])] += 1  # same FLOPs as one (b*m) x k x n
            elif "scaled_dot_product" in name:
                q, key = t[0], t[1]  # (B, H, Lq, D), (B, H, Lk, D)
                b, h, lq, d = q.shape
                self.attention += 4.0 * b * h * lq * key.shape[2] * d
            return out

        def flops(self) -> float:
            return sum(2.0 * m * k * n * c for (m, k, n), c in self.mm.items()) + self.attention

    return FlopLog()


def matmul_peak(shapes: dict[tuple[int, int, int], int], min_s: float = 0.02) -> float:
    """FLOP/s of ``torch.matmul`` on ``shapes`` (shape -> count), as the model ran them."""
    import torch

    total_flops, total_s = 0.0, 0.0
    for (m, k, n), count in shapes.items():
        a, b = torch.randn(m, k), torch.randn(k, n)
        torch.matmul(a, b)
        reps, elapsed = 0, 0.0
        t0 = time.process_time()
        while elapsed < min_s:
            torch.matmul(a, b)
            reps += 1
            elapsed = time.process_time() - t0
        total_s += count * elapsed / reps
        total_flops += count * 2.0 * m * k * n
    return total_flops / total_s


def bench(agent_name: str, manifest: Any, rounds: int, device: str) -> list[dict[str, Any]]:
    from agl_bench.agents import make_agent
    from agl_bench.run.evaluate import evaluate

    agent = make_agent(agent_name, device=device)
    settings = {
        "first release": {"batch_size": 1 << 16, "drop": False},
        "now": {"batch_size": None, "drop": True},
    }

    def once(name: str, seed: int) -> tuple[float, float, Any]:
        agent.drop_finished = settings[name]["drop"]
        w0, c0 = time.perf_counter(), time.process_time()
        run = evaluate(
            agent, manifest, trials=1, seed=seed, batch_size=settings[name]["batch_size"]
        )
        return time.perf_counter() - w0, time.process_time() - c0, run

    records = {name: once(name, 0)[2].records for name in settings}  # warm-up: caches
    if records["first release"] != records["now"]:
        raise SystemExit("the two settings gave different records")
    flops: dict[str, Any] = {}
    for name in settings:
        with _flop_log() as log:
            once(name, 0)
        flops[name] = log
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in settings}
    for r in range(rounds):  # interleaved, so both see the same minutes of the machine
        for name in settings:
            wall, cpu, _ = once(name, r)
            times[name].append((wall, cpu))
    rows = []
    for name in settings:
        wall = statistics.median(t[0] for t in times[name])
        cpu = statistics.median(t[1] for t in times[name])
        log = flops[name]
        peak = matmul_peak(dict(log.mm))
        rate = log.flops() / cpu
        rows.append(
            {
                "agent": agent_name,
                "setting": name,
                "episodes": len(records[name]),
                "wall_s": round(wall, 3),
                "cpu_s": round(cpu, 3),
                "episodes_per_cpu_s": round(len(records[name]) / cpu, 1),
                "gflop": round(log.flops() / 1e9, 3),
                "gflop_per_cpu_s": round(rate / 1e9, 2),
                "matmul_peak_gflop_per_cpu_s": round(peak / 1e9, 2),
                "percent_of_peak": round(100 * rate / peak, 1),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    import torch

    from agl_bench.data.datasets import resolve_manifest

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--agents", nargs="+", default=["gomaa"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    manifest = resolve_manifest(None, quiet=True)
    rows = []
    for name in args.agents:
        torch.set_num_threads(args.threads)  # after nothing else sets it
        rows += bench(name, manifest, args.rounds, args.device)
    print(
        f"{manifest.id} test split, 1 trial per round, median of {args.rounds} rounds, "
        f"{args.device}, torch threads {torch.get_num_threads()}, "
        f"{platform.processor() or platform.machine()}"
    )
    print(
        "| agent | setting | episodes | wall s | CPU s | episodes / CPU s | GFLOP | "
        "GFLOP / CPU s | matmul peak at its shapes | % of peak |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['agent']} | {r['setting']} | {r['episodes']} | {r['wall_s']} | {r['cpu_s']} "
            f"| {r['episodes_per_cpu_s']} | {r['gflop']} | {r['gflop_per_cpu_s']} | "
            f"{r['matmul_peak_gflop_per_cpu_s']} | {r['percent_of_peak']} |"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({"manifest": manifest.id, "device": args.device, "rows": rows}, handle)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
