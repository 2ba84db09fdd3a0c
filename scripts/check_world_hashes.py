"""Build the default synthetic worlds under several numpy kernel levels; compare their hashes.

Each setting builds the three default manifests (``synthetic-5x5-v3``, ``synthetic-10x10-v3``,
``synthetic-search-8x8-v3``) from scratch in its own process and temporary data home, with
``NPY_DISABLE_CPU_FEATURES`` set (numpy reads it once, at import), and every sha256 must equal
the one the packaged leaderboard knows. A level numpy cannot disable here (the baseline of its
build) is reported and skipped. About 5 minutes a setting on 2 cores.

Usage::

    python scripts/check_world_hashes.py                       # default, X86_V3, X86_V2 off
    python scripts/check_world_hashes.py --disable "" X86_V3   # '' = the machine's default
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

_CHILD = r"""
import json, sys
from numpy._core._multiarray_umath import __cpu_features__ as f
from agl_bench.data.datasets import resolve_manifest
out = {"X86_V3": bool(f.get("X86_V3")), "X86_V4": bool(f.get("X86_V4"))}
for ident in sys.argv[1:]:
    out[ident] = resolve_manifest(ident, quiet=True).sha256
print(json.dumps(out))
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--disable", nargs="*", default=["", "X86_V3", "X86_V2"])
    args = parser.parse_args()
    from agl_bench.data.datasets import reference_hashes
    from agl_bench.leaderboard.defaults import DEFAULT_MANIFESTS

    # The current default worlds (the packaged board also keeps the earlier versions it knows).
    want = {k: v for k, v in reference_hashes().items() if k in DEFAULT_MANIFESTS}
    failed = False
    for level in args.disable:
        env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
        if level:
            env["NPY_DISABLE_CPU_FEATURES"] = level
        with tempfile.TemporaryDirectory() as home:
            env["AGL_BENCH_HOME"] = home
            start = time.perf_counter()
            proc = subprocess.run(
                [sys.executable, "-c", _CHILD, *sorted(want)],
                env=env,
                capture_output=True,
                text=True,
            )
        label = f"{level} disabled" if level else "default kernels"
        if proc.returncode != 0:
            if "cannot disable CPU feature" in proc.stderr:
                print(f"{label}: skipped (numpy's baseline here)")
                continue
            print(f"{label}: failed\n{proc.stderr[-2000:]}")
            failed = True
            continue
        got = json.loads(proc.stdout.strip().splitlines()[-1])
        for ident, sha in sorted(want.items()):
            ok = got[ident] == sha
            failed |= not ok
            print(f"{label:22s} {ident:26s} {got[ident][:12]} {'==' if ok else '!='} {sha[:12]}")
        print(
            f"{label}: X86_V3 {got['X86_V3']}, X86_V4 {got['X86_V4']}, "
            f"{time.perf_counter() - start:.0f} s",
            flush=True,
        )
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
