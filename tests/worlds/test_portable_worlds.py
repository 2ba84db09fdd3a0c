"""The synthetic worlds are the same bytes whichever SIMD kernels numpy dispatches to.

Each setting runs in its own process, since numpy reads ``NPY_DISABLE_CPU_FEATURES`` once at
import: the machine's default kernels, ``X86_V3`` (AVX2, FMA) disabled and ``X86_V2`` disabled
(refused by numpy where it is the build's baseline; then that setting is skipped, and said so).
Each builds a reduced paper world and a reduced search world (40 areas each, the real cell
size) and prints their manifest hashes, which must equal the ones recorded here: any machine,
any kernel level, the same bytes.

Measured on the code before the portable functions: with ``X86_V3`` disabled, 3 of 60 world-v1
areas and 6 of 60 world-v2 areas took other bytes (numpy's SIMD ``sin``/``exp``/``power`` round
differently per instruction set), so 40-area worlds of each kind catch that.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agl_bench.worlds import _portable as P

#: Manifest sha256 of the reduced worlds built by ``_SCRIPT`` (same on every machine), at the
#: default manifest version 3 (balanced val/test episodes; version 2's were d44ec5b0f4f2 and
#: efb4ebc3e813, which ``--version 2`` still builds).
RECORDED = {
    "paper": "afa7fe0da6b566c93a4e744febd648655a7ea83a155c11ca3dbc1be7c8bda02a",
    "search": "863477e62ee3a027881fed3ad0ca0ef0eacb704d110ce8e52326f0c377e20fee",
}

_SCRIPT = """
import json, sys
from numpy._core._multiarray_umath import __cpu_features__ as features
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.data.manifest import load_manifest
out = {"features": {k: bool(v) for k, v in features.items()}}
for track in ("paper", "search"):
    b = SyntheticBuilder(track=track, n_train=20, n_val=10, n_test=10, workers=1)
    path, _ = b.build(sys.argv[1] + "/" + track, progress=False)
    out[track] = load_manifest(path).sha256
print(json.dumps(out))
"""


def _build(tmp: Path, disabled: str | None) -> dict[str, object]:
    env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    if disabled:
        env["NPY_DISABLE_CPU_FEATURES"] = disabled
    tmp.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(tmp)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    if proc.returncode != 0 and disabled and "cannot disable CPU feature" in proc.stderr:
        pytest.skip(f"numpy here cannot disable {disabled}: it is its build's baseline")
    assert proc.returncode == 0, proc.stderr[-2000:]
    result: dict[str, object] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.slow
@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="x86 levels")
@pytest.mark.parametrize("disabled", [None, "X86_V3", "X86_V2"])
def test_worlds_have_the_recorded_bytes_under_every_kernel_level(
    tmp_path: Path, disabled: str | None
) -> None:
    got = _build(tmp_path / "build", disabled)
    features = got["features"]
    assert isinstance(features, dict)
    if disabled:  # the setting took effect: numpy dispatches below that level now
        assert features.get(disabled) is False, f"NPY_DISABLE_CPU_FEATURES={disabled} ignored"
    for track, want in RECORDED.items():
        assert got[track] == want, (
            f"the reduced {track} world built with "
            f"{'default kernels' if not disabled else disabled + ' disabled'} has sha256 "
            f"{got[track]}, recorded {want}: something on a path to a pixel, a layout or an "
            f"episode depends on the CPU (see agl_bench/worlds/_portable.py)"
        )


def test_portable_functions_match_numpy_to_an_ulp_or_two() -> None:
    x = np.linspace(-1500.0, 1500.0, 300_001)
    assert np.max(np.abs(P.sin(x) - np.sin(x))) < 5e-16
    assert np.max(np.abs(P.cos(x) - np.cos(x))) < 5e-16
    e = np.linspace(-40.0, 40.0, 20_001)
    assert np.max(np.abs(P.exp(e) / np.exp(e) - 1)) < 5e-16
    pos = np.exp(e)
    assert np.max(np.abs(P.log(pos) - np.log(pos))) < 5e-16
    assert np.max(np.abs(P.tanh(e) - np.tanh(e))) < 5e-16
    assert np.max(np.abs(P.atan(e) - np.arctan(e))) < 5e-16
    y, z = np.random.default_rng(0).normal(size=(2, 10_000))
    assert np.max(np.abs(P.atan2(y, z) - np.arctan2(y, z))) < 1e-15
    assert (P.atan2(0.0, -1.0), P.atan2(-1.0, 0.0), P.atan2(0.0, 0.0)) == (P.PI, -P.PI / 2, 0.0)
    assert np.max(np.abs(P.pow(pos[:5000], 0.6) - pos[:5000] ** 0.6)) < 1e-13
    assert P.pow(0.0, 0.6) == 0.0
    xp = np.sort(np.random.default_rng(1).random(40))
    fp = np.random.default_rng(2).random(40)
    q = np.linspace(-0.2, 1.2, 777)
    np.testing.assert_allclose(P.interp(q, xp, fp), np.interp(q, xp, fp), atol=1e-15)
    img = np.random.default_rng(3).random((40, 50), dtype=np.float32)
    from scipy import ndimage

    ref = ndimage.gaussian_filter(img, 1.15, truncate=2.5)
    np.testing.assert_allclose(P.gaussian_filter(img, 1.15, truncate=2.5), ref, atol=1e-6)
    assert isinstance(P.sin(1.0), float) and P.sin(np.float32(1.0)) == P.sin(1.0)


def test_portable_functions_refuse_what_they_cannot_reduce() -> None:
    with pytest.raises(ValueError, match="1e5"):
        P.sin(1e6)
    with pytest.raises(ValueError, match="overflow"):
        P.exp(800.0)
    with pytest.raises(ValueError, match="positive"):
        P.log(0.0)
