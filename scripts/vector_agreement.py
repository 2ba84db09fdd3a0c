"""How far the cached vectors, and the records built on them, depend on the machine.

Encodes every cell patch and cell text of one split with the default encoder, as the embedding
cache does (``EmbeddingCache.cells`` and ``texts``, each in a fresh process with a fresh cache),
under several settings of what can change a float: the torch thread count, torch's own CPU kernel
level (``ATEN_CPU_CAPABILITY``), oneDNN's instruction set (``ONEDNN_MAX_CPU_ISA``) and numpy's
(``NPY_DISABLE_CPU_FEATURES``). It compares
the float16 vectors with the first setting's, row by row and element by element, and with
``--agents`` also runs agents on them and compares the records (paths and outcomes).

Usage::

    python scripts/vector_agreement.py --manifest synthetic-5x5-v3 --split test
    python scripts/vector_agreement.py --agents gomaa,belief --out agreement.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

SETTINGS: dict[str, dict[str, str]] = {
    "threads=2": {"AGL_THREADS": "2"},
    "threads=1": {"AGL_THREADS": "1"},
    "ATEN_CPU_CAPABILITY=default": {"AGL_THREADS": "2", "ATEN_CPU_CAPABILITY": "default"},
    "ONEDNN_MAX_CPU_ISA=SSE41": {"AGL_THREADS": "2", "ONEDNN_MAX_CPU_ISA": "SSE41"},
    "NPY_DISABLE_CPU_FEATURES=X86_V3": {"AGL_THREADS": "2", "NPY_DISABLE_CPU_FEATURES": "X86_V3"},
}

_CHILD = r"""
import json, os, sys
import numpy as np
import torch
torch.set_num_threads(int(os.environ["AGL_THREADS"]))
from agl_bench.data.cache import EmbeddingCache
from agl_bench.data.datasets import resolve_manifest
from agl_bench.encoders.base import make_encoder
manifest_spec, split, out, agents = sys.argv[1:5]
manifest = resolve_manifest(manifest_spec, quiet=True)
cache = EmbeddingCache(make_encoder("default"))
cells = cache.cells(manifest, split)
texts = [t for a in manifest.areas(split).values() for t in a.cell_text]
np.save(out + "-cells.npy", np.asarray(cells.vectors))
np.save(out + "-texts.npy", np.asarray(cache.texts(texts)))
records = {}
for name in [a for a in agents.split(",") if a]:
    from agl_bench.agents import make_agent
    from agl_bench.run.evaluate import evaluate
    agent = make_agent(name)
    run = evaluate(agent, manifest, split=split, trials=1, progress=False)
    records[name] = [[r["episode_id"], r["success"], r["path"]] for r in run.records]
json.dump(records, open(out + "-records.json", "w"))
"""


def _run(setting: dict[str, str], args: argparse.Namespace, tmp: Path, tag: str) -> Path:
    overrides = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "NPY_DISABLE_CPU_FEATURES")
    env = {k: v for k, v in os.environ.items() if k not in overrides}
    env.update(setting)
    env["AGL_BENCH_HOME"] = str(tmp / f"home-{tag}")
    # Manifests are read from the caller's data home; vectors go to a fresh one each time.
    src = Path(os.environ.get("AGL_BENCH_HOME", Path.home() / ".agl-bench")) / "manifests"
    (tmp / f"home-{tag}").mkdir()
    (tmp / f"home-{tag}" / "manifests").symlink_to(src)
    out = tmp / tag
    subprocess.run(
        [sys.executable, "-c", _CHILD, args.manifest, args.split, str(out), args.agents],
        env=env,
        check=True,
    )
    return out


def _compare(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    diff = a != b
    return {
        "rows": len(a),
        "rows_differing": int(diff.any(axis=1).sum()),
        "elements_differing": int(diff.sum()),
        "elements": int(diff.size),
        "max_abs_difference": float(np.abs(a.astype(np.float64) - b.astype(np.float64)).max()),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manifest", default="synthetic-5x5-v3")
    parser.add_argument("--split", default="test")
    parser.add_argument("--agents", default="", help="comma-separated agents to run on each")
    parser.add_argument("--out", help="write the comparison here (JSON)")
    args = parser.parse_args()
    report: dict[str, Any] = {"manifest": args.manifest, "split": args.split, "settings": {}}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        outs = {name: _run(s, args, tmp, f"s{i}") for i, (name, s) in enumerate(SETTINGS.items())}
        ref_name = next(iter(outs))
        ref = outs[ref_name]
        ref_records = json.loads(Path(f"{ref}-records.json").read_text())
        for name, out in outs.items():
            row: dict[str, Any] = {}
            for which in ("cells", "texts"):
                row[which] = _compare(np.load(f"{ref}-{which}.npy"), np.load(f"{out}-{which}.npy"))
            recs = json.loads(Path(f"{out}-records.json").read_text())
            for agent, mine in recs.items():
                theirs = ref_records[agent]
                row[agent] = {
                    "episodes": len(mine),
                    "same_path": sum(x[2] == y[2] for x, y in zip(mine, theirs, strict=True)),
                    "same_outcome": sum(x[1] == y[1] for x, y in zip(mine, theirs, strict=True)),
                    "sr": sum(x[1] for x in mine) / len(mine),
                }
            report["settings"][name] = row
            print(f"{name:32s} vs {ref_name}: {json.dumps(row)}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
