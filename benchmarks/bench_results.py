"""Writing a results file: the old ``json.dumps(indent=1)`` against :func:`results_json`.

Builds a results document of ``--records`` episode records (records of a real ``random`` run on
a small synthetic manifest, repeated), then times both writers in interleaved rounds on the
same document in one run and reports the medians and their ratio. Both texts are checked to
parse to the same document. Usage::

    python benchmarks/bench_results.py                  # 100,000 records
    python benchmarks/bench_results.py --records 20000 --rounds 5
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from agl_bench.data.manifest import load_manifest
    from agl_bench.dataset_builders.synthetic import SyntheticBuilder
    from agl_bench.run.runner import run_agent
    from agl_bench.score.results import results_json

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--records", type=int, default=100_000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        builder = SyntheticBuilder(grid=5, n_train=1, n_val=1, n_test=8, cell_px=16)
        path, _ = builder.build(Path(tmp), progress=False)
        doc = dict(run_agent("random", load_manifest(path), trials=5))
    base = doc["episodes"]
    doc["episodes"] = [dict(base[i % len(base)]) for i in range(args.records)]

    def old() -> str:
        return json.dumps(doc, indent=1, ensure_ascii=False, allow_nan=False) + "\n"

    def new() -> str:
        return results_json(doc)

    assert json.loads(old()) == json.loads(new()) == doc
    times: dict[str, list[float]] = {"json.dumps(indent=1)": [], "results_json": []}
    for _ in range(args.rounds):
        for name, fn in (("json.dumps(indent=1)", old), ("results_json", new)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{args.records} episode records, median of {args.rounds} interleaved rounds")
    print("| writer | median s |\n|---|---|")
    for name, value in med.items():
        print(f"| {name} | {value:.3f} |")
    print(f"speed-up: {med['json.dumps(indent=1)'] / med['results_json']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
